"""The mode finder: Levenberg–Marquardt on the fit's own log posterior, before the chain.

Objective: the fit's natural-log posterior, log image + log landmarks + log prior
(:class:`.fitter.FitTerms`, the pixel likelihood with the histogram background over the
rendered face, landmark σ in pixels, N(0, 1) coefficients). For a fixed visibility (the face
pixels and their triangles) the image term is −½ Σ |c − t|²/σ² + constants, so with the
landmarks (residuals /σ_lm) and the prior (the coefficients) the objective is a least-squares
problem over all blocks of :class:`core.render.jacobian.ParameterBlocks`: pose, translation
(with the distance where it is fitted), log focal length (where fitted), shape, expression,
colour and SH light. Each iteration:

1. re-rasterise at the current state (silhouettes and occlusions move between iterations);
   linearise the pixel colours with the visibility held fixed (analytic Jacobians,
   :func:`core.render.jacobian.linearise_pixels`), the landmarks and the prior, and add the
   silhouette's part of the image term, which a fixed visibility cannot see, as quadratic
   wells on the silhouette's displacement (:meth:`ModeFinder.silhouette_rows`): without them
   the steps trade a few nats inside the face for pixels flipped at its outline, worth about ten
   nats each at 128²;
2. solve the damped normal equations (JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr (Marquardt scaling);
3. at the moved state, solve the SH light and then the colour coefficients in closed form
   (both enter the rendering linearly: one exact least-squares solve each, the colour with its
   prior), which can only raise the objective for the state's own visibility;
4. keep every coefficient within ±3 standard deviations (:func:`project`) and accept the
   state only if the *true* log posterior (re-rendered, new visibility) is higher.
   Otherwise: if the step flipped outline pixels for the worse (more than ``FLIP_COST`` nats
   each), pin those pixels' outline (a stiff well, ``BARRIER`` × the cost) and solve again;
   else raise λ and retry — so every accepted step raises the posterior.

It stops after ``max_iterations``, when no try of an iteration raises the posterior, or after
``STALL_ITERATIONS`` accepted steps in a row that gain less than ``tolerance`` nats each.
Deterministic: the same inputs give the same steps (sums by einsum in one fixed order and a
plain-numpy Cholesky, whatever the BLAS thread count). It draws no random numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .jacobian import (ParameterBlocks, appearance_basis, blocks_for, color_rows_of,
                               landmark_linearisation, linearise_pixels)
from ...render.params import ParameterError, RenderParameter
from ...model.morphable import BLENDSHAPE_BOUNDS, BLENDSHAPE_PRIOR_SDEV

TOLERANCE = 0.05           # nats: an accepted step gaining less ends the search
MAX_TRIES = 12             # damped steps tried per iteration before giving up
INITIAL_DAMPING = 1e-3
FLIP_COST = 1.0            # nats: a flipped outline pixel costing more gets a barrier
BARRIER = 8.0              # stiffness of a barrier per nat of the flip it prevents
COEFFICIENT_BOX = 3.0      # standard deviations: the coefficients' range (:func:`project`)
STALL_ITERATIONS = 3       # iterations in a row gaining less than the tolerance end the search


@dataclass(frozen=True)
class ModeStep:
    """One iteration of the mode finder: ``iteration`` (from 1) of at most ``total``; the state
    after it and its log values (natural logs); whether its step was accepted; the damping λ."""
    iteration: int
    total: int
    accepted: bool
    params: RenderParameter
    log_image: float
    log_landmarks: float
    log_prior: float
    damping: float

    @property
    def log_posterior(self) -> float:
        return self.log_image + self.log_landmarks + self.log_prior


def blocks_of(setup, p: RenderParameter) -> ParameterBlocks:
    """The fitted blocks of a setup's fit at state ``p``: every coefficient the state has, the
    distance and focal length as the options say."""
    return blocks_for(setup.renderer, p, setup.options.adapt_distance, setup.options.with_focal_length)


class ModeFinder:
    """Levenberg–Marquardt over one fit's terms (:class:`.fitter.FitTerms`)."""

    def __init__(self, terms, max_iterations: int, tolerance: float = TOLERANCE):
        self.terms, self.max_iterations, self.tolerance = terms, int(max_iterations), float(tolerance)
        setup = terms.setup
        self.renderer = setup.renderer
        self.target = np.asarray(setup.target, np.float64)[..., :3].reshape(-1, 3)
        self.lm_sigma = terms.options.lm_sdev
        self.renderer_size = setup.size
        self._color_rows = None
        e = setup.work.expression
        self.blendshapes = e is not None and e.is_blendshapes

    # -- objective -------------------------------------------------------------------------
    def values(self, p):
        """(log landmarks, log prior, log image) of ``p`` (−∞ image when nothing is rendered)."""
        t = self.terms
        return t.log_lm(p), t.log_prior(p), t.log_image(p)

    def parts(self, p, blocks, geometry=True):
        """The linearisation at ``p`` and the stacked residual parts [(r, J)]: pixels, (with the
        geometry) landmarks, prior."""
        lin = linearise_pixels(self.renderer, p, blocks, geometry=geometry)
        d = lin.rgb - self.target[lin.pixels].T
        sigma = self.terms.image_evaluator.pixel_sigma((d * d).sum(0))         # IRLS: each pixel's σ
        r_pix = (d / sigma).reshape(-1)
        J_pix = (lin.jacobian / sigma[None, :, None]).reshape(-1, blocks.size)
        parts = [(r_pix, J_pix)]
        if geometry:
            win, J_lm = landmark_linearisation(self.terms.lm_model, p, blocks)
            parts.append((((win - self.terms.target_xy) / self.lm_sigma).reshape(-1),
                          (J_lm / self.lm_sigma).reshape(-1, blocks.size)))
        idx = blocks.coefficients
        scale = prior_scale(blocks, self.blendshapes)
        J_prior = np.zeros((idx.size, blocks.size))
        J_prior[np.arange(idx.size), idx] = scale
        parts.append((blocks.coefficient_values(p) * scale, J_prior))
        return lin, parts

    @staticmethod
    def normal_equations(parts, columns=None):
        """(JᵀJ, Jᵀr) of residual parts, restricted to ``columns`` if given (einsum: one fixed
        summation order)."""
        if columns is not None:
            parts = [(r, J[:, columns]) for r, J in parts]
        H = sum(np.einsum("ri,rj->ij", J, J) for _, J in parts)
        g = sum(np.einsum("ri,r->i", J, r) for r, J in parts)
        return H, g

    def pixel_values(self, p):
        """(face pixels, their fg − bg) of ``p``'s rendering: the image term's per-pixel parts."""
        ev = self.terms.image_evaluator
        pixels, rgb = self.renderer.face_pixels(p)
        d = rgb - self.target[pixels].T
        return pixels, ev.foreground((d * d).sum(0)) - ev.background[pixels]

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
            return ev.foreground((d * d).sum(0)) - ev.background[target_pixels]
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
        g = lin.motion.shape[2]
        J[:, :g] = np.einsum("nd,ndg->ng", u, lin.motion[ki])
        w = np.sqrt(kappa)
        return -w * e_star, w[:, None] * J

    def solve_appearance(self, p, blocks):
        """``p`` with the SH light, then the colour coefficients, each replaced by its exact
        least-squares solution for ``p``'s visibility (the colour's with its N(0, 1) prior)."""
        s = blocks.slices
        if self._color_rows is None or self._color_rows.shape[0] != 3 * blocks.n_color:
            self._color_rows = color_rows_of(self.renderer.model, blocks.n_color)
        basis = appearance_basis(self.renderer, p, self._color_rows)
        if basis.pixels.size == 0:          # nothing rendered: nothing to solve for
            return p
        target = self.target[basis.pixels]
        L = p.environment_map.array
        beta = np.asarray(p.momo.color[:blocks.n_color], np.float64)
        step = np.zeros(blocks.size)
        # the light: no prior; each pixel's σ from its residual before the solve (IRLS)
        d = basis.rgb(basis.albedo, L) - target
        sigma = self.terms.image_evaluator.pixel_sigma((d * d).sum(1))[:, None]
        r = (d / sigma).reshape(-1)
        J = (basis.light_jacobian() / sigma[..., None]).reshape(-1, 3 * len(L))
        d_light = -solve_spd(*self.normal_equations([(r, J)]))
        L = L + d_light.reshape(-1, 3)
        step[s["light"]] = d_light
        if blocks.n_color:
            # then the colour, with its N(0, 1) prior, inside the box: coefficients the solution
            # takes beyond it are held at the bound and the rest solved again
            r = ((basis.rgb(basis.albedo, L) - target) / sigma).reshape(-1)
            J = (basis.color_jacobian(L) / sigma[..., None]).reshape(-1, blocks.n_color)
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

    # -- search ------------------------------------------------------------------------------
    def steps(self, p, blocks: ParameterBlocks):
        """Generator of :class:`ModeStep` from ``p``; returns (the mode, its log values)."""
        vals = self.values(p)
        q = self.candidate(lambda: self.project(self.solve_appearance(p, blocks)))
        if q is not None:
            qv = self.values(q)
            if sum(qv) > sum(vals):
                p, vals = q, qv
        damping, small = INITIAL_DAMPING, 0
        for it in range(1, self.max_iterations + 1):
            if self.renderer.visibility(p).count == 0:      # the face is not in the image
                break
            lin, parts = self.parts(p, blocks)
            H0, g0 = self.normal_equations(parts)
            before = self.pixel_values(p)
            barriers = {}
            accepted, gain = False, 0.0
            for _ in range(MAX_TRIES):
                H, g = self.normal_equations([self.silhouette_rows(lin, blocks, barriers)])
                H, g = _hold_at_bounds(H + H0, g + g0, blocks, p, self.blendshapes)
                scale = np.diag(H).copy()
                scale[scale <= 0] = 1.0
                delta = -solve_spd(H + damping * np.diag(scale), g)
                q = self.candidate(lambda: self.project(self.solve_appearance(self.project(blocks.apply(p, delta)),
                                                                               blocks)))
                qv = self.values(q) if q is not None else None
                if qv is not None and math.isfinite(sum(qv)) and sum(qv) > sum(vals):
                    gain = sum(qv) - sum(vals)
                    p, vals, accepted = q, qv, True
                    damping = max(damping / 3.0, 1e-9)
                    break
                # a step that flipped outline pixels for the worse is tried again with those pinned;
                # otherwise with more damping
                if q is None or not self.bad_flips(before, self.pixel_values(q), barriers):
                    damping *= 4.0
            yield ModeStep(it, self.max_iterations, accepted, p, vals[2], vals[0], vals[1], damping)
            small = small + 1 if gain < self.tolerance else 0
            if not accepted or small == STALL_ITERATIONS:
                break
        return p, vals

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


def prior_scale(blocks, blendshapes: bool) -> np.ndarray:
    """1/σ of each prior coefficient in layout order: 1 (N(0, 1)), blendshape weights 1/σ_b."""
    scale = np.ones(blocks.coefficients.size)
    if blendshapes:
        scale[blocks.n_shape:blocks.n_shape + blocks.n_expression] = 1.0 / BLENDSHAPE_PRIOR_SDEV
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


def _hold_at_bounds(H, g, blocks, p, blendshapes=False):
    """The normal equations with the coefficients that sit on the box and are pushed outwards
    held (their step 0): their rows and columns replaced by the identity, their gradient by 0."""
    idx = blocks.coefficients
    values = blocks.coefficient_values(p)
    lower, upper = coefficient_bounds(blocks, blendshapes)
    pushed = ((values >= upper - 1e-9) & (-g[idx] > 0)) | ((values <= lower + 1e-9) & (-g[idx] < 0))
    if not pushed.any():
        return H, g
    held = idx[pushed]
    H, g = H.copy(), g.copy()
    H[held, :] = 0.0
    H[:, held] = 0.0
    H[held, held] = 1.0
    g[held] = 0.0
    return H, g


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


def solve_spd(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """x with A x = b for a symmetric positive semi-definite A (normal equations), by Cholesky in
    plain numpy — LAPACK's blocked factorisations round differently with the BLAS thread count.
    A relative ridge of 1e-12 of the largest diagonal keeps a semi-definite A (a direction the
    data does not see, e.g. the depth under an orthographic camera) solvable: with b in the range
    of A (normal equations) x is 0 there."""
    A = np.array(A, np.float64)
    n = len(A)
    A[np.diag_indices(n)] += 1e-12 * max(float(np.abs(np.diag(A)).max(initial=0.0)), 1e-300)
    L = np.zeros_like(A)
    for j in range(n):
        d = A[j, j] - np.einsum("i,i->", L[j, :j], L[j, :j])
        L[j, j] = math.sqrt(d) if d > 0 else math.inf
        L[j + 1:, j] = (A[j + 1:, j] - np.einsum("ki,i->k", L[j + 1:, :j], L[j, :j])) / L[j, j]
    y = np.zeros(n)
    for j in range(n):
        y[j] = (b[j] - np.einsum("i,i->", L[j, :j], y[:j])) / L[j, j]
    x = np.zeros(n)
    for j in range(n - 1, -1, -1):
        x[j] = (y[j] - np.einsum("i,i->", L[j + 1:, j], x[j + 1:])) / L[j, j]
    return x
