"""Morphable Model maths, following scalismo-faces (PancakeDLRGP / MoMo).

Conventions
-----------
* Vectors are **vertex-interleaved**: ``x0, y0, z0, x1, ...`` for shape and
  expression (model units, mm for BFM), ``r0, g0, b0, ...`` for colour (linear
  RGB, nominally [0, 1], never clamped).
* ``basis`` columns are orthonormal (U); ``variance`` holds the eigenvalues λ.
  An instance is ``mean + U @ (sqrt(λ) * α)`` with α ~ N(0, I).
* Short coefficient vectors are zero-padded; longer ones are an error.
* Objects are immutable: arrays are read-only and updates return new objects.
* Two kinds of sub-model share one class (:class:`PCAModel`): ``kind = "pca"`` (orthonormal
  basis, coefficients α ~ N(0, 1)) and ``kind = "blendshapes"`` — named full-strength deltas
  (ARKit-style) stored as unit columns ``basis = D / ‖D‖`` with ``variance = ‖D‖²``, so that
  ``basis · sqrt(variance) · w = D w``; the coefficients are the blendshape *weights*, bounded to
  [0, 1], the columns are not orthogonal, and the prior is :data:`BLENDSHAPE_PRIOR_SDEV` (below).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from ..errors import MomoError

PPCA_NOISE_FLOOR = 1e-15
KINDS = ("pca", "blendshapes")
BLENDSHAPE_BOUNDS = (0.0, 1.0)
# The blendshape weights' prior: a half-normal N(0, 0.5²) truncated to [0, 1] — most of a face's
# blendshapes are off in a photo, a full-strength one is 2σ (log density −2 relative to 0), so a
# clear expression costs little but the 53 weights do not drift to explain noise.
BLENDSHAPE_PRIOR_SDEV = 0.5
BOUNDED_DRAWS = 100     # draws of a bounded sample before the last one is shrunk into the bounds


def _readonly(a):
    a = np.asarray(a)
    if a.flags.writeable:
        a.flags.writeable = False
    return a


@dataclass(frozen=True, eq=False)
class PCAModel:
    """One low-rank Gaussian sub-model (shape, colour or expression).

    mean: (3N,) float64; basis: (3N, K) orthonormal columns (float32 as stored in
    files, or float64); variance: (K,) float64; noise_variance: isotropic σ².
    """

    mean: np.ndarray
    basis: np.ndarray
    variance: np.ndarray
    noise_variance: float = 0.0
    kind: str = "pca"
    names: tuple = ()

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        basis = np.asarray(self.basis)
        if basis.dtype not in (np.float32, np.float64):
            basis = basis.astype(np.float64)
        if basis.ndim != 2:
            basis = basis.reshape(mean.size, -1)
        variance = np.asarray(self.variance, dtype=np.float64).reshape(-1)
        if basis.shape != (mean.size, variance.size):
            raise MomoError(
                f"PCA model: basis shape {basis.shape} does not match mean {mean.size} "
                f"and variance {variance.size}")
        object.__setattr__(self, "mean", _readonly(mean))
        object.__setattr__(self, "basis", _readonly(basis))
        object.__setattr__(self, "variance", _readonly(variance))
        object.__setattr__(self, "noise_variance", float(self.noise_variance))
        if self.kind not in KINDS:
            raise MomoError(f"unknown sub-model kind '{self.kind}' (expected one of {', '.join(KINDS)})")
        names = tuple(str(n) for n in self.names)
        if names and len(names) != variance.size:
            raise MomoError(f"{len(names)} component names for {variance.size} components")
        object.__setattr__(self, "names", names)

    @property
    def is_blendshapes(self) -> bool:
        return self.kind == "blendshapes"

    @property
    def bounds(self):
        """(lower, upper) of each coefficient: (−inf, inf) for PCA, [0, 1] for blendshape weights."""
        return BLENDSHAPE_BOUNDS if self.is_blendshapes else (-np.inf, np.inf)

    @property
    def prior_sdev(self) -> float:
        """The coefficients' prior standard deviation (1 for PCA; blendshapes: a truncated half-normal)."""
        return BLENDSHAPE_PRIOR_SDEV if self.is_blendshapes else 1.0

    @property
    def deltas(self) -> np.ndarray:
        """basis · sqrt(variance): (3N, K) float64 — the displacement of one unit of each coefficient."""
        return np.asarray(self.basis, np.float64) * self.std

    @property
    def rank(self) -> int:
        return int(self.variance.size)

    @property
    def dim(self) -> int:
        return int(self.mean.size)

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.variance)

    def padded(self, coefficients) -> np.ndarray:
        """Coefficients zero-padded to the rank (error if longer, or empty with rank > 0)."""
        a = np.asarray(coefficients, dtype=np.float64).reshape(-1)
        if a.size > self.rank:
            raise MomoError(f"{a.size} coefficients given for a model of rank {self.rank}")
        if a.size == 0 and self.rank > 0:
            raise MomoError("an empty coefficient vector was given; use zeros for the mean")
        if a.size < self.rank:
            a = np.concatenate([a, np.zeros(self.rank - a.size)])
        return a

    def instance_vector(self, coefficients) -> np.ndarray:
        """mean + U (sqrt(λ) ⊙ α) as a (3N,) float64 vector.

        Only the columns up to the last non-zero coefficient are touched, so a few
        coefficients on a large model cost O(3N·k), not O(3N·K).
        """
        a = self.padded(coefficients) if self.rank else np.zeros(0)
        nz = np.flatnonzero(a)
        if nz.size == 0:
            return np.array(self.mean)
        k = int(nz[-1]) + 1
        w = (self.std[:k] * a[:k]).astype(self.basis.dtype)
        return self.mean + self.basis[:, :k] @ w

    def coefficients(self, vector) -> np.ndarray:
        """PPCA posterior mean of the coefficients of ``vector`` (3N,).

        α = (S UᵀU S + σ̃² I)⁻¹ S Uᵀ (x − μ), with σ̃² = max(σ², 1e-15), as the
        reference (shrinks towards 0 when the noise is not negligible).
        """
        x = np.asarray(vector, dtype=np.float64).reshape(-1) - self.mean
        U = np.asarray(self.basis, np.float64)
        S = self.std
        # einsum, not BLAS: the sums then run in one fixed order whatever the BLAS thread count,
        # so a projection (the experiments' targets) is the same bit for bit on every machine
        utx = np.einsum("ij,i->j", U, x)
        gram = np.einsum("ij,ik->jk", U, U)
        sig2 = max(self.noise_variance, PPCA_NOISE_FLOOR)
        A = S[:, None] * gram * S[None, :] + sig2 * np.eye(self.rank)
        return np.linalg.solve(A, S * utx)

    def truncate(self, n: int) -> "PCAModel":
        if not 0 <= n <= self.rank:
            raise MomoError(f"cannot truncate a model of rank {self.rank} to {n} components")
        return PCAModel(self.mean, self.basis[:, :n], self.variance[:n], self.noise_variance,
                        self.kind, self.names[:n])

    def select(self, indices) -> "PCAModel":
        """The model with only the components ``indices`` (in that order)."""
        idx = np.asarray(indices, np.int64).reshape(-1)
        return PCAModel(self.mean, self.basis[:, idx], self.variance[idx], self.noise_variance,
                        self.kind, tuple(self.names[i] for i in idx) if self.names else ())

    def sample_coefficients(self, rng: np.random.Generator, bounds=None) -> np.ndarray:
        """Coefficients from the prior: N(0, 1), or blendshape weights from the truncated half-normal.
        ``bounds`` (low, high): the Gaussian restricted to instances whose every entry lies in them
        (an albedo in [0, 1], as the fit's prior holds it), drawn again until one does; after
        :data:`BOUNDED_DRAWS` draws the last one shrunk towards the mean until it does (a model whose
        mean leaves them: the first draw)."""
        if not self.is_blendshapes:
            a = rng.standard_normal(self.rank)
            if bounds is None:
                return a
            low, high = bounds
            inside = lambda c: low <= (v := self.instance_vector(c)).min() and v.max() <= high  # noqa: E731
            first = a
            for _ in range(BOUNDED_DRAWS - 1):
                if inside(a):
                    return a
                a = rng.standard_normal(self.rank)
            for shrink in 0.8 ** np.arange(1, 60):
                if inside(shrink * a):
                    return shrink * a
            return first            # the mean itself leaves the bounds: the unrestricted draw
        w = np.abs(rng.standard_normal(self.rank)) * BLENDSHAPE_PRIOR_SDEV
        while (w > 1).any():
            bad = w > 1
            w[bad] = np.abs(rng.standard_normal(int(bad.sum()))) * BLENDSHAPE_PRIOR_SDEV
        return w


@dataclass(frozen=True)
class Landmark:
    """A named model landmark: its 3D point (model units) and the vertex it sits on."""

    name: str
    point: tuple
    vertex: int
    description: str = ""


@dataclass(frozen=True)
class FaceInstance:
    """A face mesh: points (N, 3) model units, colors (N, 3) linear RGB, triangles (M, 3)."""

    points: np.ndarray
    colors: np.ndarray
    triangles: np.ndarray


@dataclass(frozen=True)
class Coefficients:
    """Standardised model coefficients (each ~ N(0, 1))."""

    shape: np.ndarray
    color: np.ndarray
    expression: np.ndarray = field(default_factory=lambda: np.zeros(0))


@dataclass(frozen=True, eq=False)
class ModelPart:
    """A separate part of a converted head (ICT-FaceKit's eyeballs, teeth, gums and tongue, mouth
    and eye sockets, eyelashes): outside the fitted mesh, it follows the face's coefficients — a
    local fit renders the eyes and mouth with it (:mod:`.rendered_parts`), Blender shows them all. ``points`` (n, 3) mean, ``triangles`` (m, 3); ``shape`` (3n, K) the
    part's displacement per unit of each of the model's shape coefficients, ``expression`` (3n, J)
    per unit of each expression coefficient (vertex-interleaved, model units)."""

    name: str
    points: np.ndarray
    triangles: np.ndarray
    shape: np.ndarray
    expression: np.ndarray

    def __post_init__(self):
        pts = np.asarray(self.points, np.float64).reshape(-1, 3)
        n3 = pts.size
        object.__setattr__(self, "points", _readonly(pts))
        object.__setattr__(self, "triangles", _readonly(np.asarray(self.triangles, np.int64).reshape(-1, 3)))
        for key in ("shape", "expression"):
            a = np.asarray(getattr(self, key), np.float64)
            a = a.reshape(n3, -1) if a.size else np.zeros((n3, 0))
            if a.shape[0] != n3:
                raise MomoError(f"part '{self.name}': {key} deltas have {a.shape[0]} rows, the part needs {n3}")
            object.__setattr__(self, key, _readonly(a))

    def instance(self, shape=None, expression=None) -> np.ndarray:
        """The part's points (n, 3) for the model's coefficients (zero-padded or cut to its columns)."""
        x = np.array(self.points.reshape(-1))
        for D, c in ((self.shape, shape), (self.expression, expression)):
            if c is not None and np.size(c) and D.shape[1]:
                c = np.asarray(c, np.float64).ravel()[:D.shape[1]]
                x += D[:, :c.size] @ c
        return x.reshape(-1, 3)

    def truncate(self, n_shape: int, n_expression: int) -> "ModelPart":
        return ModelPart(self.name, self.points, self.triangles, self.shape[:, :n_shape],
                         self.expression[:, :n_expression])


@dataclass(frozen=True, eq=False)
class MorphableModel:
    """A face model: reference mesh + shape, colour and optional expression models.

    ``points`` (N, 3) and ``triangles`` (M, 3) are the representer; triangles are
    counter-clockwise seen from outside. ``landmarks`` maps names to
    :class:`Landmark`. ``source`` is the file it was read from ('' if none).
    """

    points: np.ndarray
    triangles: np.ndarray
    shape: PCAModel
    color: PCAModel
    expression: PCAModel | None = None
    landmarks: Mapping[str, Landmark] = field(default_factory=dict)
    source: str = ""
    warnings: tuple = ()
    versions: Mapping[str, str] = field(default_factory=dict)
    # text records carried from a converted source: "licence", "provenance" (JSON), … (see
    # core/convert); and the source's own UV layout, (uvs (T, 2), triangle_uvs (M, 3)) or None
    metadata: Mapping[str, str] = field(default_factory=dict)
    uv: tuple | None = None
    parts: tuple = ()          # ModelPart, e.g. ICT's eyeballs and teeth

    def __post_init__(self):
        object.__setattr__(self, "points", _readonly(np.asarray(self.points, np.float64).reshape(-1, 3)))
        object.__setattr__(self, "triangles", _readonly(np.asarray(self.triangles, np.int64).reshape(-1, 3)))
        n3 = self.points.shape[0] * 3
        for name, m in (("shape", self.shape), ("color", self.color), ("expression", self.expression)):
            if m is not None and m.dim != n3:
                raise MomoError(f"{name} model has dimension {m.dim}, the mesh needs {n3}")
        object.__setattr__(self, "landmarks", dict(self.landmarks))
        object.__setattr__(self, "metadata", dict(self.metadata))
        object.__setattr__(self, "parts", tuple(self.parts))

    # -- sizes ---------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return int(self.points.shape[0])

    @property
    def n_triangles(self) -> int:
        return int(self.triangles.shape[0])

    @property
    def has_expression(self) -> bool:
        return self.expression is not None

    def ranks(self) -> dict:
        return {"shape": self.shape.rank, "color": self.color.rank,
                "expression": self.expression.rank if self.expression is not None else 0}

    # -- instances -------------------------------------------------------------
    def identity_vector(self, shape=None) -> np.ndarray:
        """The identity's part of :meth:`shape_points`, (3N,)."""
        return self.shape.instance_vector(_or_zeros(shape, self.shape))

    def expression_vector(self, expression=None) -> np.ndarray:
        """The expression's part of :meth:`shape_points` (incl. its mean), (3N,); needs an expression model."""
        return self.expression.instance_vector(_or_zeros(expression, self.expression))

    def shape_points(self, shape=None, expression=None) -> np.ndarray:
        """Vertex positions (N, 3): shape(α_s) [+ expression(α_e) incl. its mean]."""
        s = self.identity_vector(shape)
        if self.expression is not None:
            s = s + self.expression_vector(expression)
        elif expression is not None and np.size(expression) and np.any(np.asarray(expression) != 0):
            raise MomoError("expression coefficients given for a model without expression model")
        return s.reshape(-1, 3)

    def colors(self, color=None) -> np.ndarray:
        return self.color.instance_vector(_or_zeros(color, self.color)).reshape(-1, 3)

    def instance(self, shape=None, color=None, expression=None) -> FaceInstance:
        return FaceInstance(self.shape_points(shape, expression), self.colors(color), self.triangles)

    def mean(self) -> FaceInstance:
        return self.instance()

    def sample(self, rng: np.random.Generator) -> Coefficients:
        """iid N(0, 1) coefficients for every component (the reference's sampleCoefficients), the
        colour's restricted to albedos in [0, 1] (the fit's prior; a skin-tone mode's Gaussian
        reaches past them)."""
        return Coefficients(
            self.shape.sample_coefficients(rng), self.color.sample_coefficients(rng, (0.0, 1.0)),
            self.expression.sample_coefficients(rng) if self.expression is not None else np.zeros(0))

    def coefficients(self, points, colors) -> Coefficients:
        """PPCA projection of a mesh (points (N,3), colors (N,3)).

        With an expression model, shape and expression are solved jointly:
        [α_s; α_e] = (WᵀW + (σ_s² + σ_e²) I)⁻¹ Wᵀ (x − μ_s − μ_e), W = [U_s S_s | U_e S_e].
        """
        x = np.asarray(points, np.float64).reshape(-1)
        c = self.color.coefficients(np.asarray(colors, np.float64).reshape(-1))
        if self.expression is None:
            return Coefficients(self.shape.coefficients(x), c, np.zeros(0))
        s, e = self.shape, self.expression
        W = np.hstack([np.asarray(s.basis, np.float64) * s.std, np.asarray(e.basis, np.float64) * e.std])
        A = np.einsum("ij,ik->jk", W, W) + (s.noise_variance + e.noise_variance) * np.eye(W.shape[1])
        sol = np.linalg.solve(A, np.einsum("ij,i->j", W, x - s.mean - e.mean))
        return Coefficients(sol[:s.rank], c, sol[s.rank:])

    # -- derived models --------------------------------------------------------
    def truncate(self, n_shape: int, n_color: int, n_expression: int | None = None) -> "MorphableModel":
        expr = self.expression
        if expr is not None:
            expr = expr.truncate(expr.rank if n_expression is None else n_expression)
        elif n_expression:
            raise MomoError("cannot keep expression components: the model has no expression model")
        parts = tuple(p.truncate(n_shape, expr.rank if expr is not None else 0) for p in self.parts)
        return replace(self, shape=self.shape.truncate(n_shape), color=self.color.truncate(n_color),
                       expression=expr, parts=parts)

    def neutral(self) -> "MorphableModel":
        """The model without its expression part (expression mean dropped too)."""
        return replace(self, expression=None)

    def with_color_model(self, color: PCAModel) -> "MorphableModel":
        return replace(self, color=color)

    def landmark_vertex(self, name: str) -> int:
        return self.landmarks[name].vertex

    def landmark_points(self, names=None, shape=None, expression=None) -> np.ndarray:
        """3D positions (k, 3) of landmarks on the instance (model units)."""
        names = list(self.landmarks) if names is None else list(names)
        idx = [self.landmarks[n].vertex for n in names]
        return self.shape_points(shape, expression)[idx]


def _or_zeros(coefficients, model: PCAModel):
    if coefficients is None or np.size(coefficients) == 0:
        return np.zeros(model.rank)
    return coefficients
