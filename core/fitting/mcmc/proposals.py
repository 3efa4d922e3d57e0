"""Proposals of the standard fitting pipeline (scalismo-faces §7.2), with the reference's
mixture weights and constants.

Each proposal has ``name`` and ``propose(params, rng) -> (params', log_ratio, name)`` with
log_ratio = log q(x → x') − log q(x' → x) and ``name`` the proposal that made the move (a
mixture answers with the name of the component it drew). ``reference_bugs=True`` reproduces the
reference where it deviates from correct MH:

* colour-transform proposal: the reference changes only the offset (gain and contrast
  draws are discarded); correct: gain and contrast move too;
* multiplicative (log-normal) moves — focal length, caricature, SH band energy and
  intensity — the reference treats them as symmetric (no Jacobian; the caricature's
  density is −∞, so the shape mixture is symmetric); correct: the Hastings ratio of a
  scaling x' = s·x of n values is −n·log s.
"""
from __future__ import annotations

import math

import numpy as np

from ...render import projection
from ...render.params import ColorTransform, Pose, RenderParameter, SphericalHarmonicsLight
from .mh import Mixture

AXES = {"yaw": projection.rot_y, "pitch": projection.rot_x, "roll": projection.rot_z}


class Proposal:
    name = "proposal"

    def propose(self, p: RenderParameter, rng):  # pragma: no cover - interface
        raise NotImplementedError


class NamedMixture(Mixture):
    """A mixture whose components report their own names (for acceptance statistics)."""

    def __init__(self, components, name="mixture"):
        super().__init__(components)
        self.name = name

    def propose(self, p, rng):
        comp = self.select(rng)
        out = comp.propose(p, rng)
        return out if len(out) == 3 else (*out, comp.name)


# -- pose -------------------------------------------------------------------------------------

class GaussianRotation(Proposal):
    """Rotate about one axis by N(0, σ²) and add the decomposed Euler angles."""

    def __init__(self, axis, sigma):
        self.axis, self.sigma = axis, sigma
        self.name = f"rotation-{axis}"

    def propose(self, p, rng):
        R = AXES[self.axis](rng.normal(0.0, self.sigma))
        pitch, yaw, roll = projection.decompose_xyz(R)
        q = p.pose
        return p.with_pose(Pose(q.scaling, q.translation, q.roll + roll, q.yaw + yaw, q.pitch + pitch)), 0.0, self.name


class GaussianTranslation(Proposal):
    name = "translation"

    def __init__(self, sigma):
        self.sigma = sigma

    def propose(self, p, rng):
        t = np.asarray(p.pose.translation) + [rng.normal(0, self.sigma), rng.normal(0, self.sigma), 0.0]
        return p.with_pose(p.pose.with_translation(t)), 0.0, self.name


class GaussianDistance(Proposal):
    """Move the face along z; the focal length compensates so its image size stays.

    The move is a translation in (distance d, f/d), not in (d, f): its Jacobian in the parameters
    the posterior is defined over (translation, focal length) is d'/d, so the log transition ratio
    (log q(x'|x) − log q(x|x'), :func:`.mh.accept`) is −log(d'/d). scalismo-faces leaves it out
    (``reference_bugs``); the chain then samples the posterior times 1/d (nearer, wider lens).
    ``compensate=False`` (a fixed focal length) moves only z, a plain translation (ratio 0)."""

    name = "distance"

    def __init__(self, sigma, reference_bugs=False, compensate=True):
        self.sigma, self.reference_bugs, self.compensate = sigma, reference_bugs, compensate

    def propose(self, p, rng):
        d = p.view.translation[2] - p.pose.translation[2]
        shift = min(d - 1.0, rng.normal(0, self.sigma))
        t = list(p.pose.translation)
        t[2] += shift
        q = p.with_pose(p.pose.with_translation(t))
        if not self.compensate:
            return q, 0.0, self.name
        cam = p.camera.copy_with(focal_length=p.camera.focal_length * (d - shift) / d)
        ratio = 0.0 if self.reference_bugs else -math.log((d - shift) / d)
        return q.with_camera(cam), ratio, self.name


class FocalLength(Proposal):
    """The reference's "scaling" proposal: focal length × exp(N·logσ)."""

    name = "focal-length"

    def __init__(self, log_sigma, reference_bugs=False):
        self.log_sigma, self.reference_bugs = log_sigma, reference_bugs

    def propose(self, p, rng):
        z = rng.normal(0, self.log_sigma)
        cam = p.camera.copy_with(focal_length=p.camera.focal_length * math.exp(z))
        return p.with_camera(cam), (0.0 if self.reference_bugs else -z), self.name


class ImageCentered(Proposal):
    """Apply ``inner`` then shift the principal point so that a landmark keeps its pixel."""

    def __init__(self, inner, landmark_window):
        self.inner, self.landmark_window = inner, landmark_window

    @property
    def name(self):
        return getattr(self.inner, "name", "pose")

    def propose(self, p, rng):
        before = self.landmark_window(p)
        q, ratio, name = self.inner.propose(p, rng)
        after = self.landmark_window(q)
        dx, dy = before[0] - after[0], before[1] - after[1]
        W, H = p.image_size.width, p.image_size.height
        px, py = q.camera.principal_point
        cam = q.camera.copy_with(principal_point=(px + 2 * dx / W, py - 2 * dy / H))
        return q.with_camera(cam), ratio, name


def rotation_mixture():
    per_axis = lambda a: NamedMixture([(0.1, GaussianRotation(a, 0.75)), (0.4, GaussianRotation(a, 0.10)),  # noqa
                                       (0.5, GaussianRotation(a, 0.01))], f"rotation-{a}")
    return NamedMixture([(0.5, per_axis("yaw")), (0.3, per_axis("pitch")), (0.2, per_axis("roll"))], "rotation")


def pose_proposal(landmark_window_for, adapt_distance=True, fit_focal_length=True, reference_bugs=False,
                  centre_landmarks=("right.eye.corner_outer", "left.eye.corner_outer", "right.lips.corner",
                                    "left.lips.corner")):
    """totalPose: 4 image-centred wrappers of (rotation | distance | focal length), + translation.

    ``landmark_window_for(name)`` returns a function params → (x, y) window position.
    Components that are switched off are left out (the others keep equal weights); with the focal
    length not fitted, the distance moves leave it alone (scalismo-faces: ``compensateScaling``).
    """
    moving = [(1.0, rotation_mixture())]
    if adapt_distance:
        moving.append((1.0, NamedMixture([(0.2, GaussianDistance(500, reference_bugs, fit_focal_length)),
                                          (0.6, GaussianDistance(50, reference_bugs, fit_focal_length)),
                                          (0.2, GaussianDistance(5, reference_bugs, fit_focal_length))],
                                         "distance")))
    if fit_focal_length:
        moving.append((1.0, NamedMixture([(0.2, FocalLength(0.15, reference_bugs)),
                                          (0.6, FocalLength(0.05, reference_bugs)),
                                          (0.2, FocalLength(0.01, reference_bugs))], "focal-length")))
    inner = NamedMixture(moving, "pose")
    centred = [(1.0, ImageCentered(inner, landmark_window_for(n))) for n in centre_landmarks]
    translation = NamedMixture([(0.2, GaussianTranslation(300)), (0.2, GaussianTranslation(50)),
                                (0.6, GaussianTranslation(10))], "translation")
    return NamedMixture(centred + [(0.2, translation)], "pose")


# -- model coefficients ------------------------------------------------------------------------

class GaussianCoefficients(Proposal):
    def __init__(self, part, sigma):
        self.part, self.sigma = part, sigma
        self.name = part

    def propose(self, p, rng):
        v = np.asarray(getattr(p.momo, self.part), np.float64)
        v = v + rng.normal(0, self.sigma, v.size)
        return p.with_momo(p.momo.copy_with(**{self.part: tuple(v)})), 0.0, self.name


class CaricatureCoefficients(Proposal):
    """All coefficients × exp(N·logσ) (moves along the ray from the mean face)."""

    def __init__(self, part, log_sigma, reference_bugs=False):
        self.part, self.log_sigma, self.reference_bugs = part, log_sigma, reference_bugs
        self.name = part

    def propose(self, p, rng):
        v = np.asarray(getattr(p.momo, self.part), np.float64)
        z = rng.normal(0, self.log_sigma)
        ratio = 0.0 if self.reference_bugs else -v.size * z
        return p.with_momo(p.momo.copy_with(**{self.part: tuple(v * math.exp(z))})), ratio, self.name


def reflect_into_unit(v: np.ndarray) -> np.ndarray:
    """Values reflected at 0 and 1 into [0, 1] (a symmetric random walk stays symmetric)."""
    v = np.mod(v, 2.0)
    return np.where(v > 1.0, 2.0 - v, v)


class BlendshapeWeights(Proposal):
    """Blendshape weights: ``count`` of them (all if None) chosen uniformly, moved by N(0, σ²) and
    reflected into [0, 1]. Symmetric (the choice is uniform, the reflected Gaussian symmetric), so
    the proposal ratio is 0. A Gaussian move of all 53 ICT weights at once would put half of them
    below 0, where the prior is 0: almost every such move would be rejected."""

    def __init__(self, sigma, count=1):
        self.sigma, self.count = sigma, count
        self.name = "expression"

    def propose(self, p, rng):
        v = np.array(p.momo.expression, np.float64)
        idx = np.arange(v.size) if self.count is None or self.count >= v.size else \
            rng.choice(v.size, self.count, replace=False)
        v[idx] = reflect_into_unit(v[idx] + rng.normal(0, self.sigma, idx.size))
        return p.with_momo(p.momo.copy_with(expression=tuple(v))), 0.0, self.name


def blendshape_mixture():
    return NamedMixture([(0.4, BlendshapeWeights(0.3, 1)), (0.3, BlendshapeWeights(0.1, 1)),
                         (0.2, BlendshapeWeights(0.1, 3)), (0.1, BlendshapeWeights(0.02, None))], "expression")


def coefficient_mixture(part, reference_bugs=False):
    return NamedMixture([(0.1, GaussianCoefficients(part, 0.2)), (0.5, GaussianCoefficients(part, 0.1)),
                         (0.2, GaussianCoefficients(part, 0.025)),
                         (0.2, CaricatureCoefficients(part, 0.2, reference_bugs))], part)


# -- colour transform ------------------------------------------------------------------------

class GaussianColorTransform(Proposal):
    name = "color-transform"

    def __init__(self, log_sigma_gain, log_sigma_contrast, sigma_offset, reference_bugs=False):
        self.sg, self.sc, self.so, self.reference_bugs = log_sigma_gain, log_sigma_contrast, sigma_offset, reference_bugs

    def propose(self, p, rng):
        ct = p.color_transform
        zg = rng.normal(0, self.sg, 3)
        zc = rng.normal(0, self.sc)
        offset = tuple(np.asarray(ct.offset) + rng.normal(0, self.so, 3))
        if self.reference_bugs:         # the reference discards the gain and contrast draws
            return p.with_color_transform(ColorTransform(ct.gain, ct.color_contrast, offset)), 0.0, self.name
        new = ColorTransform(tuple(np.asarray(ct.gain) * np.exp(zg)), ct.color_contrast * math.exp(zc), offset)
        return p.with_color_transform(new), -(zg.sum() + zc), self.name


def color_transform_mixture(reference_bugs=False):
    return NamedMixture([(0.2, GaussianColorTransform(0.01, 0.01, 1e-4, reference_bugs)),
                         (0.6, GaussianColorTransform(0.001, 0.01, 1e-4, reference_bugs)),
                         (0.2, GaussianColorTransform(0.0005, 0.01, 1e-4, reference_bugs))], "color-transform")


# -- SH light ---------------------------------------------------------------------------------

def _energy(L):
    return float((L * L).sum())


def _with_light(p, L):
    return p.with_environment_map(SphericalHarmonicsLight(L))


class SHSpatialPerturbation(Proposal):
    name = "light"

    def __init__(self, sigma=0.05):
        self.sigma = sigma

    def propose(self, p, rng):
        L = p.environment_map.array
        return _with_light(p, L + rng.normal(0, self.sigma, (len(L), 1))), 0.0, self.name


class SHBandEnergyMixer(Proposal):
    name = "light"

    def __init__(self, sigma=0.1, reference_bugs=False):
        self.sigma, self.reference_bugs = sigma, reference_bugs

    def propose(self, p, rng):
        L = p.environment_map.array.copy()
        ratio = 0.0
        for l in range(int(math.isqrt(len(L) - 1)) + 1 if len(L) else 0):
            z = rng.normal(0, self.sigma)
            L[l * l:(l + 1) ** 2] *= math.exp(z)
            ratio -= 3 * (2 * l + 1) * z
        return _with_light(p, L), (0.0 if self.reference_bugs else ratio), self.name


class SHIntensity(Proposal):
    name = "light"

    def __init__(self, sigma=0.1, reference_bugs=False):
        self.sigma, self.reference_bugs = sigma, reference_bugs

    def propose(self, p, rng):
        L = p.environment_map.array
        z = rng.normal(0, self.sigma * 0.5)
        return _with_light(p, L * math.exp(z)), (0.0 if self.reference_bugs else -L.size * z), self.name


class SHPerturbationFixedEnergy(Proposal):
    name = "light"

    def __init__(self, sigma=0.001):
        self.sigma = sigma

    def propose(self, p, rng):
        L = p.environment_map.array
        e = _energy(L)
        Q = L + rng.normal(0, self.sigma, L.shape)
        eq = _energy(Q)
        return _with_light(p, Q * math.sqrt(e / eq) if eq > 0 else Q), 0.0, self.name


class SHColorShift(Proposal):
    name = "light"

    def __init__(self, sigma=0.01):
        self.sigma = sigma

    def propose(self, p, rng):
        L = p.environment_map.array
        e = _energy(L)
        Q = L + rng.normal(0, self.sigma, 3)[None, :]
        eq = _energy(Q)
        return _with_light(p, Q * math.sqrt(e / eq) if eq > 0 else Q), 0.0, self.name


class SHSolver(Proposal):
    """Set the light to the least-squares solution from 100 random visible surface samples
    (deterministic given the samples; treated as symmetric, as the reference)."""

    name = "light-solver"

    def __init__(self, solve, n_samples=100):
        self.solve, self.n_samples = solve, n_samples

    def propose(self, p, rng):
        return p.with_environment_map(self.solve(p, self.n_samples, rng)), 0.0, self.name


class AlbedoRidge:
    """The albedo–light ridge of a colour model: a state's albedo × s_c in channel c and its SH
    light's channel c ÷ s_c render the same. The colour coefficients c (standardised, basis U with
    standard deviations σ, mean μ) are moved to the least-squares nearest the model comes to the
    scaled albedo: c' = σ⁻¹Uᵀ(S(μ + Uσc) − μ) = Σ_c s_c (K_c + σ⁻¹G_cσ c) − Σ_c K_c, with K_c =
    σ⁻¹Uᵀμ_c and G_c = U_cᵀU_c over channel c's rows; exact where the scaled albedo lies in the
    model's span (a colour model holding constant fields per channel, as the smooth skin model)."""

    def __init__(self, color_model):
        U = np.asarray(color_model.basis, np.float64)
        mu = np.asarray(color_model.mean, np.float64)
        self.sdev = np.sqrt(np.asarray(color_model.variance, np.float64))
        # einsum, not BLAS: one summation order whatever the thread count (fits equal bit for bit in
        # Blender's UI, in the background and in a worker)
        self.K = np.stack([np.einsum("ir,i->r", U[c::3], mu[c::3]) for c in range(3)], axis=1) / self.sdev[:, None]
        self.G = np.stack([np.einsum("ir,is->rs", U[c::3], U[c::3]) for c in range(3)])            # (3, r, r)
        # exact: the mean albedo lies in the span, so a scaled albedo is the model's own (the smooth
        # skin model); a PCA model of scans (the built-in face, BFM) only nearly
        k = self.K.sum(1)
        residual = mu - np.einsum("ir,r->i", U, self.sdev * k)
        self.exact = bool(np.linalg.norm(residual) <= 1e-6 * max(np.linalg.norm(mu), 1e-12))
        # channel by channel too where every mode's one channel's part stays in the span (G_c a
        # projection: trace = squared norm), as in the smooth skin model; the built-in face's
        # skin-tone modes span every channel's mean, its other modes are not one channel's
        self.per_channel = self.exact and all(
            abs(np.trace(g) - (g * g).sum()) <= 1e-6 * max(np.trace(g), 1.0) for g in self.G)

    def moved(self, p, z):
        """``p`` moved by the factors s = e^z (a scalar: every channel alike; or (3,) per channel)."""
        s = np.exp(np.broadcast_to(np.asarray(z, np.float64), (3,)))
        c = np.asarray(p.momo.color, np.float64)
        K = self.K[:c.size]
        c2 = sum(s[k] * v for k, v in enumerate(self._directions(c))) - K.sum(1)
        return _with_light(p.with_momo(p.momo.copy_with(color=tuple(c2))), p.environment_map.array / s)

    def _directions(self, c):
        """The moved coefficients' part per channel factor s_k: K_k + σ⁻¹G_kσc (:meth:`moved`)."""
        n = c.size
        K, G, sd = self.K[:n], self.G[:, :n, :n], self.sdev[:n]
        return [K[:, k] + np.einsum("rs,s->r", G[k], sd * c) / sd for k in range(3)]

    def albedo_along(self, p, colors):
        """z ↦ the albedo (N, 3) of :meth:`moved` (``p``, z) without instancing the colour model
        for each z: the moved coefficients are affine in the factors s = e^z and the albedo affine in
        them, so it is B₀ + Σ_k s_k B_k from four instances (``colors``: coefficients → (N, 3), the
        model's), equal up to rounding — also where the ridge is not exact or some vertices'
        colours are fixed (rendered parts the colour model does not hold)."""
        c = np.asarray(p.momo.color, np.float64)
        if c.size == 0:
            a = np.asarray(colors(()), np.float64)
            return lambda z: a
        mean = np.asarray(colors(tuple(np.zeros(c.size))), np.float64)
        base = np.asarray(colors(tuple(-self.K[:c.size].sum(1))), np.float64)
        parts = [np.asarray(colors(tuple(v)), np.float64) - mean for v in self._directions(c)]

        def albedo(z):
            s = np.exp(np.broadcast_to(np.asarray(z, np.float64), (3,)))
            return base + s[0] * parts[0] + s[1] * parts[1] + s[2] * parts[2]
        return albedo


class AlbedoLightRidge(Proposal):
    """A darker albedo under a brighter light or the reverse (:meth:`AlbedoRidge.moved`, every
    channel by e^z, z ~ N(0, σ²)): the one move that keeps the rendering while the priors (colour,
    exposure) decide where along the ridge the face is. The colour coefficients move by
    c → e^z·(c + k) − k: Hastings ratio of the scaling −(n_colour − n_light)·z."""

    name = "albedo-light"

    def __init__(self, ridge: AlbedoRidge, log_sigma=0.2):
        self.ridge, self.log_sigma = ridge, log_sigma

    def propose(self, p, rng):
        z = rng.normal(0, self.log_sigma)
        ratio = -(len(p.momo.color) - p.environment_map.array.size) * z
        return self.ridge.moved(p, z), ratio, self.name


def light_mixture(solver=None, reference_bugs=False):
    perturb = NamedMixture([(1.0, SHSpatialPerturbation(0.05)), (1.0, SHBandEnergyMixer(0.1, reference_bugs)),
                            (1.0, SHIntensity(0.1, reference_bugs)), (1.0, SHPerturbationFixedEnergy(0.001)),
                            (1.0, SHColorShift(0.01))], "light")
    if solver is None:
        return perturb
    return NamedMixture([(5 / 6, perturb), (1 / 6, solver)], "light")


# The standard proposal's moves that change the appearance alone (albedo, colour transform, light);
# every other move changes the geometry (pose, camera, shape, expression).
APPEARANCE_MOVES = frozenset({"color", "color-transform", "light", "light-solver", "albedo-light"})


def moves_geometry(name: str) -> bool:
    """Whether the standard proposal's move ``name`` changes the geometry (a joint fit's moves of
    the shared identity are named "identity:…", :class:`core.fitting.problem.photos.PhotosProposal`)."""
    return name.rpartition(":")[2] not in APPEARANCE_MOVES


def standard_proposal(landmark_window_for, solver=None, adapt_distance=True, fit_focal_length=True,
                      with_expression=False, reference_bugs=False, albedo_ridge=None):
    """Top level: mixture(pose 1, colour transform 1, 3·model, 2·light); model = mixture(shape
    1, colour 1), with expressions mixture(mixture(shape 1, expression 1) 1, colour 1): the
    expression shares the geometry proposals' half, so colour is proposed as often as without
    expressions and an iteration costs the same on average (a geometry proposal re-rasterises,
    a colour one only re-shades). ``with_expression`` "blendshapes": the expression's moves are
    :func:`blendshape_mixture`'s (bounded weights). ``albedo_ridge`` (the colour model's
    :class:`AlbedoRidge`, with the exposure prior): the colour's half also moves along the
    albedo–light ridge (:class:`AlbedoLightRidge`, a quarter as often as the colour alone)."""
    geometry = coefficient_mixture("shape", reference_bugs)
    if with_expression:
        expression = blendshape_mixture() if with_expression == "blendshapes" else \
            coefficient_mixture("expression", reference_bugs)
        geometry = NamedMixture([(1.0, geometry), (1.0, expression)], "geometry")
    color = coefficient_mixture("color", reference_bugs)
    if albedo_ridge is not None:
        color = NamedMixture([(1.0, color), (0.25, AlbedoLightRidge(albedo_ridge))], "color")
    momo = NamedMixture([(1.0, geometry), (1.0, color)], "momo")
    return NamedMixture([(1.0, pose_proposal(landmark_window_for, adapt_distance, fit_focal_length, reference_bugs)),
                         (1.0, color_transform_mixture(reference_bugs)), (3.0, momo),
                         (2.0, light_mixture(solver, reference_bugs))], "top")




# -- step sizes for sampling ---------------------------------------------------------------------
STEP_ATTRIBUTES = ("sigma", "log_sigma", "sg", "sc", "so")


def leaves(proposal):
    """The proposal's leaf proposals (through mixtures and image-centred wrappers)."""
    if isinstance(proposal, Mixture):
        for c in proposal.components:
            yield from leaves(c)
    elif isinstance(proposal, ImageCentered):
        yield from leaves(proposal.inner)
    else:
        yield proposal


def scale_steps(proposal, factors: dict) -> None:
    """Multiply the step sizes of the leaves whose name is in ``factors`` (name → factor), in place;
    a step never grows beyond 4× its start (the larger moves of the mixtures stay larger)."""
    for leaf in leaves(proposal):
        f = factors.get(leaf.name)
        if f is None or f == 1.0:
            continue
        start = leaf.__dict__.setdefault("_start_steps", {a: getattr(leaf, a) for a in STEP_ATTRIBUTES
                                                         if isinstance(getattr(leaf, a, None), (int, float))})
        for a, v0 in start.items():
            setattr(leaf, a, float(np.clip(getattr(leaf, a) * f, v0 / 64.0, v0 * 4.0)))
