"""The linear transfer model: per-vertex affine map from shape (and expression) coefficients to
PRT transfer.

    t(α, β) = T₀ + Σ_{k<K} α_k T_k + Σ_{j<J} β_j E_j      (per vertex, per SH coefficient)

fitted by least squares (optional ridge) over M sampled faces α ~ N(0, I) of the first K
shape components and β ~ N(0, I) of the first J expression components (blendshape weights:
uniform in [0, 1]; J = 0: identity only), each baked by a ray caster. One shared design matrix [1, α, β] serves every
vertex, so the fit is a single (K+J+1)-column solve.

This module holds the model and its fingerprints; its file is read and written by
:mod:`core.files.transfer_model_io`, it is built by :mod:`core.prt.transfer_model`.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from ..errors import MomoError


class TransferModelError(MomoError):
    pass


def model_fingerprint(model, n_components: int) -> str:
    """SHA-256 over the mesh, the shape mean and the first K shape modes (float32 bytes).

    Truncating a model to more components keeps the fingerprint; another model, mesh or
    component set changes it.
    """
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(model.triangles, np.int32).tobytes())
    h.update(np.ascontiguousarray(model.shape.mean, np.float32).tobytes())
    h.update(np.ascontiguousarray(np.asarray(model.shape.basis)[:, :n_components], np.float32).tobytes())
    h.update(np.ascontiguousarray(model.shape.variance[:n_components], np.float32).tobytes())
    return h.hexdigest()


def expression_fingerprint(model, n_expression: int) -> str:
    """SHA-256 over the expression mean and the first J expression modes ("" for J = 0)."""
    if not n_expression:
        return ""
    e = model.expression
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(e.mean, np.float32).tobytes())
    h.update(np.ascontiguousarray(np.asarray(e.basis)[:, :n_expression], np.float32).tobytes())
    h.update(np.ascontiguousarray(e.variance[:n_expression], np.float32).tobytes())
    return h.hexdigest()


@dataclass(frozen=True, eq=False)
class LinearTransferModel:
    T0: np.ndarray                     # (N, n)
    T: np.ndarray                      # (K, N, n)
    bands: int
    fingerprint: str = ""
    bounces: int = 0
    ray_samples: int = 0                # rays per vertex of its bakes (0: not known)
    backend: str = ""
    shape_samples: int = 0
    seed: int = 0
    ridge: float = 0.0
    model_file: str = ""
    held_out: dict = field(default_factory=dict)
    source: str = ""                   # the transfer-model file it was read from
    E: np.ndarray | None = None        # (J, N, n) expression slopes; None: J = 0
    expression_fingerprint: str = ""

    def __post_init__(self):
        if self.E is None:
            object.__setattr__(self, "E", np.zeros((0,) + tuple(self.T0.shape), np.float32))

    @property
    def n_expression_components(self) -> int:
        return int(self.E.shape[0])

    @property
    def n_components(self) -> int:
        return int(self.T.shape[0])

    @property
    def n_vertices(self) -> int:
        return int(self.T0.shape[0])

    @property
    def n_coefficients(self) -> int:
        return int(self.T0.shape[1])

    def predict(self, shape_coefficients, expression_coefficients=()) -> np.ndarray:
        """Transfer (N, n) for standardised shape (and expression) coefficients (only the first
        K and J are used)."""
        out = np.asarray(self.T0, np.float64)
        for slopes, coefficients in ((self.T, shape_coefficients), (self.E, expression_coefficients)):
            a = np.zeros(slopes.shape[0])
            c = np.asarray(coefficients, np.float64).reshape(-1)[:a.size]
            a[:c.size] = c
            nz = np.flatnonzero(a)
            if nz.size:
                k = int(nz[-1]) + 1
                flat = slopes[:k].reshape(k, -1)
                out = out + (a[:k].astype(flat.dtype) @ flat).reshape(self.T0.shape)
        return out

    def check_model(self, model) -> None:
        """Raise if this transfer model was not built for ``model`` (mesh and shape modes)."""
        if model.n_vertices != self.n_vertices:
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) has {self.n_vertices} "
                                     f"vertices, the model has {model.n_vertices}")
        if model.shape.rank < self.n_components:
            raise TransferModelError(f"transfer model uses {self.n_components} shape components, the model has "
                                     f"{model.shape.rank}")
        J = self.n_expression_components
        # a model without expressions (the neutral face) uses the transfer at β = 0; one truncated
        # below J only uses its first coefficients: the expression modes are checked when all are there
        if J and model.expression is not None and model.expression.rank >= J and self.expression_fingerprint \
                and self.expression_fingerprint != expression_fingerprint(model, J):
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) was built for other "
                                     "expression modes: expression fingerprint mismatch")
        if self.fingerprint and self.fingerprint != model_fingerprint(model, self.n_components):
            raise TransferModelError(f"transfer model ({self.source or 'in memory'}) was built for another "
                                     "model: fingerprint mismatch (mesh or shape modes differ)")


__all__ = ["LinearTransferModel", "TransferModelError", "expression_fingerprint", "model_fingerprint"]
