"""One photo's least-squares system for the mode finder (:mod:`.levenberg_marquardt`).

Objective: the fit's natural-log posterior of one photo (:class:`core.fitting.problem.terms.PhotoTerms`,
the pixel likelihood with the histogram background over the rendered face, landmark σ in
pixels, N(0, 1) coefficients) over all blocks of :class:`.jacobian.ParameterBlocks`: pose,
translation (with the distance where it is fitted), log focal length (where fitted), shape,
expression, colour and SH light. At a state:

* the pixel colours are linearised with the visibility held fixed (analytic Jacobians,
  :func:`.jacobian.linearise_pixels`; each pixel weighed by the σ its residual selects, IRLS),
  the landmarks and the prior too; the silhouette's part of the image term, which a fixed
  visibility cannot see, enters as quadratic wells on the silhouette's displacement
  (:meth:`PhotoSystem.silhouette_rows`): without them the steps trade a few nats inside the face
  for pixels flipped at its outline, worth about ten nats each at 128²;
* coefficients on the box and pushed outwards are held (:func:`held_at_bounds`);
* a moved state gets the SH light and then the colour coefficients solved in closed form
  (both enter the rendering linearly: one exact least-squares solve each, the colour with its
  prior), which can only raise the objective for the state's own visibility, and every
  coefficient is kept within ±3 standard deviations (:func:`project`);
* a step that flipped outline pixels for the worse (more than ``FLIP_COST`` nats each) pins
  those pixels' outline (a stiff well, ``BARRIER`` × the cost).

At an image temperature T > 1 (:mod:`core.fitting.problem.image_evidence`) the objective also has
the focal length's log-normal prior around the reference state's (the landmark stage's; σ
``mode_finder_focal_sdev`` in log focal length, a residual row like the others): a photo hardly
tells a longer lens from a further camera, and the pixels the model cannot explain beside the face
walk an unheld search along that ridge to a fisheye. And the objective is the image chain's
J = landmarks + geometry prior + (image + appearance prior) / T: the pixels' rows, the silhouette's wells, the colour coefficients' prior rows and the light's exposure rows are
scaled by 1/√T (so the flip costs are J's too). The closed-form appearance solves are unchanged:
every row they see is scaled alike.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ...model.morphable import BLENDSHAPE_BOUNDS, BLENDSHAPE_PRIOR_SDEV
from ...model.priors import focal_z
from .ridge import prior_best_factors, ridge_log_prior
from ...render.exposure import exposure_jacobian, exposure_residuals
from ...render.physical_light import is_physical, physical_minimiser
from ...render.params import ParameterError, RenderParameter
from .jacobian import (ParameterBlocks, appearance_basis, blocks_for, color_rows_of, landmark_linearisation,
                       linearise_pixels)
from .levenberg_marquardt import held_still, solve_spd, tempered_objective
from .products import normal_equations

FLIP_COST = 1.0            # nats: a flipped outline pixel costing more gets a barrier
BARRIER = 8.0              # stiffness of a barrier per nat of the flip it prevents
COEFFICIENT_BOX = 3.0      # standard deviations: the coefficients' range (:func:`project`)


def blocks_of(setup, p: RenderParameter) -> ParameterBlocks:
    """The fitted blocks of a setup's fit at state ``p``: every coefficient the state has, the
    distance and focal length as the options say (held, with ``mode_finder_hold_distance``: the
    chain moves them)."""
    o = setup.options
    hold = o.mode_finder_hold_distance
    return blocks_for(setup.renderer, p, o.adapt_distance and not hold, o.with_focal_length and not hold)


@dataclass(frozen=True)
class Linearisation:
    """A photo's system linearised at ``state``: its blocks, the pixels' linearisation and the
    normal equations (H, g) of its pixels, landmarks and prior."""
    state: RenderParameter
    blocks: ParameterBlocks
    pixels: object
    H: np.ndarray
    g: np.ndarray


class PhotoSystem:
    """One photo's least-squares system over its terms (:class:`core.fitting.problem.terms.PhotoTerms`):
    the interface :class:`.levenberg_marquardt.LevenbergMarquardt` drives (its module docstring),
    and the parts a system of several photos is built of."""

    def __init__(self, terms, temperature: float = 1.0, reference=None):
        self.terms = terms
        self.temperature = float(temperature)
        sdev = terms.options.mode_finder_focal_sdev
        # (reference focal length, σ) of the focal prior where T > 1 (module docstring), else None
        self.focal_prior = None if sdev is None or reference is None or self.temperature == 1.0 else \
            (reference.camera.focal_length, float(sdev))
        setup = terms.setup
        self.renderer = setup.renderer
        self.target = np.asarray(setup.target, np.float64)[..., :3].reshape(-1, 3)
        self.lm_sigma = np.broadcast_to(np.asarray(terms.lm_sdevs, np.float64), (len(terms.names),))[:, None]  # (k, 1) px
        self.renderer_size = setup.size
        self._color_rows = None
        e = setup.work.expression
        self.blendshapes = e is not None and e.is_blendshapes

    # -- objective -------------------------------------------------------------------------
    def values(self, p):
        """(log landmarks, log prior, log image) of ``p`` (−∞ image when nothing is rendered)."""
        t = self.terms
        return t.log_lm(p), t.log_prior(p), t.log_image(p)

    def objective(self, p, vals) -> float:
        """What the search raises: the log posterior at T = 1, else J (module docstring), with
        the focal length's prior where the options ask for one."""
        return tempered_objective(vals, lambda: self.terms.log_appearance_prior(p), self.temperature) + \
            self.log_focal_prior(p)

    def log_focal_prior(self, p) -> float:
        """The search's log-normal prior on ``p``'s focal length (in log focal length: up to a
        constant, −½ z²), 0 without one."""
        if self.focal_prior is None:
            return 0.0
        z = focal_z(p.camera.focal_length, *self.focal_prior)
        return -0.5 * z * z

    def focal_rows(self, p, blocks):
        """The focal prior as a residual row (r (1,), J (1, n)), None without one or where the
        focal length is not fitted."""
        if self.focal_prior is None or not blocks.fit_focal:
            return None
        J = np.zeros((1, blocks.size))
        J[0, blocks.slices["focal"].start] = 1.0 / self.focal_prior[1]       # the step is in log f
        return np.array([focal_z(p.camera.focal_length, *self.focal_prior)]), J

    def parts(self, p, blocks, geometry=True):
        """The linearisation at ``p`` and the stacked residual parts [(r, J)]: pixels, (with the
        geometry) landmarks, prior."""
        lin = linearise_pixels(self.renderer, p, blocks, geometry=geometry)
        d = lin.rgb - self.target[lin.pixels].T
        sigma = self.terms.image_evaluator.pixel_sigma((d * d).sum(0))         # IRLS: each pixel's σ
        if self.temperature != 1.0:
            sigma = sigma * np.sqrt(self.temperature)
        w = self.terms.image_evaluator.pixel_weights(lin.pixels)
        if w is None:
            r_pix = (d / sigma).reshape(-1)
            J_pix = (lin.jacobian / sigma[None, :, None]).reshape(-1, blocks.size)
        else:                               # a segmentation's weight w: the residual × √w
            scale = np.sqrt(w) / sigma
            r_pix = (d * scale).reshape(-1)
            J_pix = (lin.jacobian * scale[None, :, None]).reshape(-1, blocks.size)
        parts = [(r_pix, J_pix)]
        if geometry:
            win, J_lm = landmark_linearisation(self.terms.lm_model, p, blocks)
            parts.append((((win - self.terms.target_xy) / self.lm_sigma).reshape(-1),
                          (J_lm / self.lm_sigma[..., None]).reshape(-1, blocks.size)))
            contour = self.terms.contour
            if len(contour):       # the outline's vertices held where the silhouette is at p
                win, J_c = landmark_linearisation(contour.landmark_model(p), p, blocks)
                n = contour.normals
                parts.append((((win - contour.target_xy) * n).sum(1) / contour.sdev,
                              np.einsum("kc,kcp->kp", n, J_c) / contour.sdev))
        exposure = self.exposure_rows(p, blocks)
        if exposure is not None:
            parts.append(exposure)
        focal = self.focal_rows(p, blocks)
        if focal is not None:
            parts.append(focal)
        idx = blocks.coefficients          # last: a system of several photos adds it once, jointly
        scale = prior_scale(blocks, self.blendshapes, self.temperature)
        J_prior = np.zeros((idx.size, blocks.size))
        J_prior[np.arange(idx.size), idx] = scale
        parts.append((blocks.coefficient_values(p) * scale, J_prior))
        return lin, parts

    def exposure_rows(self, p, blocks, columns=None, tempered=True):
        """The light's exposure prior as residual rows (r (4,), J (4, n)) over the blocks' columns
        (or the light's ``columns`` alone), None when the options leave it out
        (:func:`core.render.exposure.exposure_residuals`); scaled by 1/√T (``tempered``) as J has them."""
        if not self.terms.options.exposure_prior:
            return None
        L = p.environment_map.array
        light = blocks.slices["light"] if columns is None else slice(0, columns)
        rows = exposure_jacobian(len(L))
        J = np.zeros((len(rows), blocks.size if columns is None else columns))
        J[:, light] = rows
        r = exposure_residuals(L)
        if tempered and self.temperature != 1.0:     # an appearance prior: J's / T
            r, J = r / np.sqrt(self.temperature), J / np.sqrt(self.temperature)
        return r, J

    @staticmethod
    def normal_equations(parts, columns=None):
        """(JᵀJ, Jᵀr) of residual parts, restricted to ``columns`` if given
        (:func:`.products.normal_equations`: the same bits whatever the BLAS thread count)."""
        return normal_equations(parts, columns)

    def pixel_values(self, p):
        """(face pixels, their fg − bg) of ``p``'s rendering: the image term's per-pixel parts."""
        ev = self.terms.image_evaluator
        pixels, rgb = self.renderer.face_pixels(p)
        d = rgb - self.target[pixels].T
        v = ev.foreground((d * d).sum(0)) - ev.background[pixels]
        w = ev.pixel_weights(pixels)
        v = v if w is None else w * v
        return pixels, v if self.temperature == 1.0 else v / self.temperature

    def bad_flips(self, before, after, barriers):
        """Add to ``barriers`` (flat pixel → cost) the pixels the step from ``before`` to ``after``
        (``pixel_values``) covered or uncovered at a cost above ``FLIP_COST`` nats; True if any
        new ones."""
        (p0, v0), (p1, v1) = before, after
        new = np.setdiff1d(p1, p0, assume_unique=True)
        gone = np.setdiff1d(p0, p1, assume_unique=True)
        order1 = np.argsort(p1)
        cost_new = -v1[order1][np.searchsorted(p1[order1], new)] if new.size else np.zeros(0)
        order0 = np.argsort(p0)
        cost_gone = v0[order0][np.searchsorted(p0[order0], gone)] if gone.size else np.zeros(0)
        added = False
        for pix, cost in zip(np.concatenate([new, gone]), np.concatenate([cost_new, cost_gone])):
            if cost > FLIP_COST and int(pix) not in barriers:
                barriers[int(pix)] = float(cost)
                added = True
        return added

    def silhouette_rows(self, lin, blocks, barriers=None):
        """Residuals and Jacobian rows (n, P) of the silhouette's part of the image term, which a
        fixed visibility cannot see. For every face pixel i with a background 4-neighbour o (inside
        the image), moving the outline by e pixels towards o changes the objective in steps of
        Δ = fg − bg (of i's colour against the target pixel): +Δₒ when o is covered, −Δᵢ when i is
        uncovered. As a quadratic well −½κ(e − e*)²: where both say stay (Δₒ ≤ 0 ≤ Δᵢ) a spring
        at e* = 0 whose cost at one pixel is the smaller step (κ = 2·min(−Δₒ, Δᵢ)); where covering
        o gains (Δₒ > 0 ≤ Δᵢ), e* = +1 with κ = Δₒ; where i is wrong (Δᵢ < 0, Δₒ ≤ 0), e* = −1 with
        κ = −Δᵢ; where the two disagree, nothing. ``barriers``: flat pixel → cost (nats) of pixels a
        tried step flipped for the worse; their pairs get a stiff spring that keeps the outline on
        the side it is (e* = 0, κ = BARRIER·cost). The outline's normal motion is that of the surface
        point under pixel i (first order, for a smooth surface): e(δ) = u·motionᵢ·δ, u the unit
        step from i to o."""
        ev = self.terms.image_evaluator
        W, H = self.renderer_size
        K = lin.pixels.size
        where = np.full(W * H, -1, np.int64)
        where[lin.pixels] = np.arange(K)
        x, y = lin.pixels % W, lin.pixels // W
        rows_i, rows_o, dirs = [], [], []
        for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ox, oy = x + dx, y + dy
            k = np.flatnonzero((ox >= 0) & (ox < W) & (oy >= 0) & (oy < H))
            o = oy[k] * W + ox[k]
            edge = where[o] < 0
            rows_i.append(k[edge])
            rows_o.append(o[edge])
            dirs.append(np.tile([dx, dy], (int(edge.sum()), 1)))
        ki, po = np.concatenate(rows_i), np.concatenate(rows_o)
        if ki.size == 0:
            return np.zeros(0), np.zeros((0, blocks.size))
        u = np.concatenate(dirs).astype(np.float64)
        c = lin.rgb[:, ki]
        pi = lin.pixels[ki]

        def delta(target_pixels):
            d = c - self.target[target_pixels].T
            v = ev.foreground((d * d).sum(0)) - ev.background[target_pixels]
            w = ev.pixel_weights(target_pixels)
            v = v if w is None else w * v
            return v if self.temperature == 1.0 else v / self.temperature
        d_in, d_out = delta(pi), delta(po)
        out, keep = d_out > 0, d_in >= 0
        e_star = np.where(out & keep, 1.0, np.where(~out & ~keep, -1.0, 0.0))
        kappa = np.select([~out & keep, out & keep, ~out & ~keep], [2 * np.minimum(-d_out, d_in), d_out, -d_in], 0.0)
        if barriers:
            flat = np.array(list(barriers), np.int64)
            cost = np.zeros(W * H)
            cost[flat] = list(barriers.values())
            hit = np.maximum(cost[pi], cost[po])
            stiff = hit > 0
            e_star = np.where(stiff, 0.0, e_star)
            kappa = np.where(stiff, np.maximum(kappa, BARRIER * hit), kappa)
        J = np.zeros((ki.size, blocks.size))
        g = lin.geometry_columns
        J[:, :g] = np.einsum("nd,ndg->ng", u, lin.motion_of(ki))
        w = np.sqrt(kappa)
        return -w * e_star, w[:, None] * J

    def solve_appearance(self, p, blocks):
        """``p`` with the SH light, then the colour coefficients, each replaced by its exact
        least-squares solution for ``p``'s visibility (the colour's with its N(0, 1) prior)."""
        s = blocks.slices
        if self._color_rows is None or self._color_rows.shape[2] != blocks.n_color:
            self._color_rows = color_rows_of(self.renderer.model, blocks.n_color)
        basis = appearance_basis(self.renderer, p, self._color_rows)
        if basis.pixels.size == 0:          # nothing rendered: nothing to solve for
            return p
        target = self.target[basis.pixels]
        L = p.environment_map.array
        beta = np.asarray(p.momo.color[:blocks.n_color], np.float64)
        step = np.zeros(blocks.size)
        # the light with its exposure prior; each pixel's σ from its residual before the solve (IRLS)
        d = basis.rgb(basis.albedo, L) - target
        sigma = self.terms.image_evaluator.pixel_sigma((d * d).sum(1))[:, None]
        w = self.terms.image_evaluator.pixel_weights(basis.pixels)
        if w is not None:                   # √w · residual / σ, written as one σ per pixel (w > 0)
            sigma = sigma / np.sqrt(np.maximum(w, 1e-300))[:, None]
        r = (d / sigma).reshape(-1)
        J = basis.light_jacobian(1.0 / sigma[:, 0]).reshape(-1, 3 * len(L))
        exposure = self.exposure_rows(p, blocks, 3 * len(L), tempered=False)   # with the untempered pixels
        H, g = self.normal_equations([(r, J)] + ([exposure] if exposure is not None else []))
        d_light = -solve_spd(H, g)
        if self.terms.options.physical_light and not is_physical(L + d_light.reshape(-1, 3)):
            # the least squares over physical lights: ½ xᵀHx + (g − H·L)ᵀx for x = L + step
            d_light = (physical_minimiser(H, g - H @ L.ravel(), L) - L).ravel()
        L = L + d_light.reshape(-1, 3)
        step[s["light"]] = d_light
        if blocks.n_color:
            # then the colour, with its N(0, 1) prior, inside the box: coefficients the solution
            # takes beyond it are held at the bound and the rest solved again
            r = ((basis.rgb(basis.albedo, L) - target) / sigma).reshape(-1)
            J = basis.color_jacobian(L, 1.0 / sigma[:, 0]).reshape(-1, blocks.n_color)
            H, g = self.normal_equations([(r, J), (beta, np.eye(blocks.n_color))])
            fixed = np.zeros(blocks.n_color, bool)
            d = np.zeros(blocks.n_color)
            for _ in range(3):
                free = ~fixed
                d[free] = -solve_spd(H[np.ix_(free, free)], g[free] + H[np.ix_(free, fixed)] @ d[fixed])
                out = np.abs(beta + d) > COEFFICIENT_BOX
                if not out.any():
                    break
                d[out] = np.sign(beta + d)[out] * COEFFICIENT_BOX - beta[out]
                fixed |= out
            step[s["color"]] = d
        return blocks.apply(p, step)

    # -- the driver's interface ------------------------------------------------------------
    def blocks(self, p) -> ParameterBlocks:
        """The layout of the steps at ``p``."""
        return blocks_of(self.terms.setup, p)

    def with_appearance(self, p):
        return self.candidate(lambda: self.project(self.solve_appearance(p, self.blocks(p))))

    def settled(self, p):
        """``p`` along the exact albedo–light ridge to where the prior is highest (channel by channel
        where that is exact too, else every channel alike), or None (an inexact ridge or no
        exposure prior: the move would change the image)."""
        ridge = self.exact_ridge
        if ridge is None:
            return None
        albedo_at = ridge.albedo_along(p, self.renderer.model.colors)
        z = prior_best_factors(ridge_log_prior(self.terms.log_prior, lambda z: ridge.moved(p, z), albedo_at),
                               ridge.per_channel)
        return ridge.moved(p, z) if z.any() else None

    @property
    def exact_ridge(self):
        """The colour model's albedo–light ridge where it is exact and the exposure prior on; else None."""
        if not hasattr(self, "_exact_ridge"):
            ridge = self.terms.setup.albedo_ridge if self.terms.options.exposure_prior else None
            self._exact_ridge = ridge if ridge is not None and ridge.exact else None
        return self._exact_ridge

    def visible(self, p) -> bool:
        return self.renderer.visibility(p).count > 0

    def linearise(self, p) -> Linearisation:
        blocks = self.blocks(p)
        lin, parts = self.parts(p, blocks)
        return Linearisation(p, blocks, lin, *self.normal_equations(parts))

    @staticmethod
    def barriers() -> dict:
        return {}

    def equations(self, lin: Linearisation, barriers):
        H, g = self.normal_equations([self.silhouette_rows(lin.pixels, lin.blocks, barriers)])
        return held_at_bounds(H + lin.H, g + lin.g, *self.box(lin.blocks, lin.state))

    def box(self, blocks, p):
        """(indices, values, lower, upper) of the prior coefficients at ``p`` in layout order."""
        return (blocks.coefficients, blocks.coefficient_values(p)) + coefficient_bounds(blocks, self.blendshapes)

    def fallback_holds(self, lin: Linearisation) -> list:
        """What an iteration whose every damped step failed tries again without: the expression's
        coefficients. A blendshape moves what the linearisation, at a fixed visibility, cannot
        see — a lid over the eyeball, the lips over the teeth (on an in-model ICT face a blink's
        step predicted +107 nats and cost 1,822) — and such a step can spoil every damped step
        of an iteration while the others would gain. Only at T = 1 (the model explains the photo:
        a failed iteration is the linearisation's failure); at T > 1 the search has reached what
        the tempered evidence supports (on the astronaut with ICT, going on closed her smile and
        narrowed her eyes: held-out landmarks 1.35 → 1.62 px)."""
        e = lin.blocks.slices["expression"]
        return [np.arange(e.start, e.stop)] if e.stop > e.start and self.temperature == 1.0 else []

    def moved(self, lin: Linearisation, delta):
        blocks = lin.blocks
        return self.candidate(lambda: self.project(self.solve_appearance(self.project(blocks.apply(lin.state, delta)),
                                                                          blocks)))

    def outline(self, p):
        return self.pixel_values(p)

    def pin_flips(self, before, q, barriers) -> bool:
        return self.bad_flips(before, self.pixel_values(q), barriers)

    def project(self, p):
        return project(p, self.blendshapes)

    def candidate(self, make):
        """The state ``make()`` builds, or None where it is not a valid state: NaN, a camera behind
        the face, or light and albedo that are not physical — a non-positive ambient (SH DC) term
        in a channel, or a negative mean albedo over the face pixels in a channel. (Albedo and light
        trade off exactly, s·albedo under L/s, s < 0 included; the chain's small moves never cross
        to negative albedo, a least-squares step can.)"""
        try:
            q = make()
        except (ParameterError, np.linalg.LinAlgError, FloatingPointError):
            return None
        L = q.environment_map.array
        if len(L) and (L[0] <= 0).any():
            return None
        frag = self.renderer.fragments(q)
        if frag.visibility.count and (frag.albedo.mean(1) < 0).any():
            return None
        return q


def prior_scale(blocks, blendshapes: bool, temperature: float = 1.0) -> np.ndarray:
    """1/σ of each prior coefficient in layout order: 1 (N(0, 1)), blendshape weights 1/σ_b; the
    colour's (an appearance prior) 1/√T at the image temperature T (module docstring)."""
    scale = np.ones(blocks.coefficients.size)
    if blendshapes:
        scale[blocks.n_shape:blocks.n_shape + blocks.n_expression] = 1.0 / BLENDSHAPE_PRIOR_SDEV
    if temperature != 1.0:
        scale[blocks.n_shape + blocks.n_expression:] = 1.0 / np.sqrt(temperature)
    return scale


def coefficient_bounds(blocks, blendshapes: bool):
    """(lower, upper) of each prior coefficient in layout order: ±``COEFFICIENT_BOX``, and
    blendshape weights [0, 1]."""
    lower = np.full(blocks.coefficients.size, -COEFFICIENT_BOX)
    upper = np.full(blocks.coefficients.size, COEFFICIENT_BOX)
    if blendshapes:
        e = slice(blocks.n_shape, blocks.n_shape + blocks.n_expression)
        lower[e], upper[e] = BLENDSHAPE_BOUNDS
    return lower, upper


def held_at_bounds(H, g, idx, values, lower, upper):
    """The normal equations (H, g) with the coefficients (columns ``idx``, at ``values``) that sit
    on their bound (``lower``, ``upper``) and are pushed outwards held (their step 0): their rows
    and columns replaced by the identity, their gradient by 0."""
    pushed = ((values >= upper - 1e-9) & (-g[idx] > 0)) | ((values <= lower + 1e-9) & (-g[idx] < 0))
    return held_still(H, g, idx[pushed])


def project(p: RenderParameter, blendshapes: bool = False) -> RenderParameter:
    """``p`` with every shape, expression and colour coefficient clipped to ±``COEFFICIENT_BOX``
    standard deviations (blendshape weights, with ``blendshapes``, to [0, 1]). The posterior has no such bound, but where the model cannot match the
    photo its mode can lie far outside the model's range: along the albedo–light ambiguity (a
    darker albedo under a brighter light renders the same) to a black albedo under a light
    hundreds of times too bright, or in shapes no face has. The chain's small moves never get
    there; the box keeps the mode finder where the model is a face."""
    m = p.momo
    b = COEFFICIENT_BOX
    clip = lambda v: tuple(np.clip(np.asarray(v, np.float64), -b, b))     # noqa: E731
    expression = tuple(np.clip(np.asarray(m.expression, np.float64), *BLENDSHAPE_BOUNDS)) if blendshapes \
        else clip(m.expression)
    return p.with_momo(m.copy_with(shape=clip(m.shape), color=clip(m.color), expression=expression))


__all__ = ["BARRIER", "COEFFICIENT_BOX", "FLIP_COST", "Linearisation", "PhotoSystem", "blocks_of", "coefficient_bounds",
           "held_at_bounds", "prior_scale", "project"]
