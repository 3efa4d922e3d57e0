"""Which SH lights a real scene can give: the moment conditions of a non-negative radiance.

An SH light L (orthonormal real SH, :mod:`.sh`'s ordering, one column per colour channel) is the
projection of a radiance f(ω) ≥ 0 only if the moments of f it fixes are those of a non-negative
function on the sphere. Bands 0–2 fix m₀ = ∫f, m = ∫f ω and M = ∫f ωωᵀ (tr M = m₀), so

    P(L) = ∫ f [1, ω][1, ω]ᵀ dω = [[m₀, mᵀ], [m, M]]     (4 × 4, linear in L)

must be positive semi-definite. Its first consequence: |L₁| ≤ √3 L₀ — no light falls off across
a face faster than one distant light source does (a directional light has |L₁| = √3 L₀). The
least-squares light of a real photo's face region breaks it by far when the region holds hair,
shadow or background (a DC term near 0 under a first band 5–30× the bound: the light then
"vignettes" the face, and the albedo takes what is left).

``physical_margin(L)``: per channel the least eigenvalue of P / m₀ (≥ 0: physical; a uniform
light has 1/3); ``shrunk_to_physical(L)``: the light with its bands ≥ 1 scaled towards its DC
term, per channel, just as far as P needs (exact: P is linear in the scale);
``physical_minimiser(H, c, start)``: the least squares over physical lights (a log-barrier Newton
method: the set is convex — P is linear in L).
"""
from __future__ import annotations

import numpy as np

from . import sh
#: how far inside the set a shrunk light is put (least eigenvalue of P / m₀)
INSIDE = 1e-6


def moment_matrices(light) -> np.ndarray:
    """(C, 4, 4) the moment matrix P of each channel of ``light`` ((n, C) SH coefficients; bands
    beyond 2 are not used, missing ones are 0)."""
    L = np.zeros((9, np.shape(light)[1]))
    src = np.asarray(light, np.float64)[:9]
    L[:len(src)] = src
    m0 = L[0] / sh.Y00
    mx, my, mz = L[3] / sh.N1, L[1] / sh.N1, L[2] / sh.N1
    zz = (L[6] / sh.N2_0 + m0) / 3.0
    x2_minus_y2 = L[8] / sh.N2_2
    xx = 0.5 * (m0 - zz + x2_minus_y2)
    yy = 0.5 * (m0 - zz - x2_minus_y2)
    xy, yz, zx = L[4] / sh.N2_1, L[5] / sh.N2_1, L[7] / sh.N2_1
    P = np.empty((L.shape[1], 4, 4))
    rows = ((m0, mx, my, mz), (mx, xx, xy, zx), (my, xy, yy, yz), (mz, zx, yz, zz))
    for i, row in enumerate(rows):
        for j, v in enumerate(row):
            P[:, i, j] = v
    return P


def physical_margin(light) -> np.ndarray:
    """(C,) per channel the least eigenvalue of the moment matrix over m₀ (−inf where m₀ ≤ 0)."""
    P = moment_matrices(light)
    m0 = P[:, 0, 0]
    lam = np.linalg.eigvalsh(P)[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(m0 > 0, lam / np.where(m0 > 0, m0, 1.0), -np.inf)


def is_physical(light, tolerance: float = 1e-9) -> bool:
    return bool((physical_margin(light) >= -tolerance).all())


def shrunk_to_physical(light, floor: float = 1e-3):
    """``light`` ((n, C)) with each channel that is not physical moved inside: its DC term raised
    to ``floor`` × the channels' largest if it is below that, then every other coefficient scaled
    by the largest s in [0, 1] that leaves P(L) ⪰ 0 (less ``INSIDE``·m₀): P(s) = P₀ + s·P₁ with
    P₀ = m₀·diag(1, ⅓, ⅓, ⅓) the DC term's, so s = (1 − ε)/(−λ_min(P₀^-½ P₁ P₀^-½)). Physical
    channels are returned as they are."""
    L = np.array(light, np.float64)
    top = max(float(L[0].max()), 1.0) if len(L) else 1.0
    for c in np.flatnonzero(physical_margin(L) < 0):
        L[0, c] = max(L[0, c], floor * top)
        m0 = L[0, c] / sh.Y00
        rest = L[:, c:c + 1].copy()
        rest[0] = 0.0
        d = 1.0 / np.sqrt(m0 * np.array([1.0, 1 / 3, 1 / 3, 1 / 3]))
        lam = np.linalg.eigvalsh(d[:, None] * moment_matrices(rest)[0] * d[None, :])[0]
        # P₀^-½ P(s) P₀^-½ = I + s·B ⪰ 3·INSIDE·I keeps the least eigenvalue of P(s)/m₀ ≥ INSIDE
        if lam < 0:
            L[1:, c] *= min(1.0, (1.0 - 3.0 * INSIDE) / -lam)
    return L


def _constraint_matrices() -> np.ndarray:
    """(9, 4, 4) A_i with P = Σᵢ Lᵢ A_i for one channel."""
    return moment_matrices(np.eye(9)).copy()


_A = _constraint_matrices()
#: the interior-point stages end when the duality gap is this fraction of the start's excess
GAP = 1e-6
NEWTON_STEPS = 50
GROWTH = 50.0           # t's factor from stage to stage
PULL = 0.05             # the start's bands 1–2 scaled by 1 − PULL towards its DC term


def physical_minimiser(H, c, start):
    """argmin ½xᵀHx + cᵀx over physical lights x (the light raveled row-major as (n, 3): x[3i + ch]
    is coefficient i of channel ch; H (3n, 3n) positive definite): the unconstrained minimiser where
    that is physical (then exactly it), else the constrained one from ``start`` ((n, 3), moved inside
    by :func:`shrunk_to_physical` and ``PULL`` first), by Newton's method on t·q(x) − Σ_ch log det P_ch(x) for
    growing t, to a duality gap of ``GAP`` × what the start had to gain. Coefficients beyond the
    ninth are free (the moment conditions do not reach them). Its products are einsums (one fixed
    order of the sums): the same bits whatever the BLAS thread count."""
    H = np.asarray(H, np.float64)
    c = np.asarray(c, np.float64)
    free = np.linalg.lstsq(H, -c, rcond=None)[0]
    n = free.size // 3
    if is_physical(free.reshape(n, 3)):
        return free.reshape(n, 3)
    k = min(n, 9)
    A = _A[:k]
    # x[3i + ch], i < k: the constrained coefficients as (k, 3); their block of the Hessian
    rows = (3 * np.arange(k)[:, None] + np.arange(3)[None, :]).T          # (3, k): channel ch's indices
    block = (rows[:, :, None] * (3 * n) + rows[:, None, :]).ravel()      # flat indices of the 3 (k, k) blocks

    def moments(v):
        return np.einsum("ic,ijk->cjk", v[:3 * k].reshape(k, 3), A)     # (3, 4, 4)

    def barrier(v):
        try:
            C = np.linalg.cholesky(moments(v))
        except np.linalg.LinAlgError:
            return np.inf
        return -2.0 * float(np.log(np.einsum("cjj->cj", C)).sum())

    def q(v):
        return 0.5 * np.einsum("i,ij,j->", v, H, v) + np.einsum("i,i->", c, v)

    x = shrunk_to_physical(np.asarray(start, np.float64).reshape(n, 3), floor=1e-2)
    x[1:k] *= 1.0 - PULL          # off the boundary (a physical start often lies on it): still physical
    x = x.ravel()
    m = 12.0                              # the barrier's degree (3 matrices of 4): the gap is m/t
    gap0 = max(q(x) - q(free), 1e-12)     # at most this much to gain
    t = m / gap0
    tolerance = GAP * gap0
    while True:
        last = m / t <= tolerance * (1 + 1e-12)   # the last stage: centred tightly, the others loosely
        fx = t * q(x) + barrier(x)
        for _ in range(NEWTON_STEPS):
            try:
                P_inv = np.linalg.inv(moments(x))
            except np.linalg.LinAlgError:
                break                     # x on the boundary to rounding: the best this stage reaches
            G = np.einsum("cjl,ilm->cijm", P_inv, A)         # (3, k, 4, 4): P⁻¹ A_i
            grad = t * (np.einsum("ij,j->i", H, x) + c)
            grad[rows.ravel()] -= np.einsum("cijj->ci", G).ravel()
            hess = t * H
            # tr(P⁻¹A_i P⁻¹A_l) = Σ_jk G_i[j, k] G_l[k, j]
            hess.flat[block] += np.einsum("cijk,clkj->cil", G, G).ravel()
            if not (np.isfinite(hess).all() and np.isfinite(grad).all()):
                break                     # P nearly singular at x: x is the best this stage reaches
            try:                          # (lstsq: LAPACK's gesv at 27² depends on the thread count)
                step = -np.linalg.lstsq(hess, grad, rcond=None)[0]
            except np.linalg.LinAlgError:
                break
            decrement = -np.einsum("i,i->", grad, step)
            if decrement < (1e-5 if last else 1e-1):
                break
            s = 1.0
            while s > 1e-12:
                trial = x + s * step
                ft = t * q(trial) + barrier(trial)
                if ft <= fx - 0.25 * s * decrement:
                    break
                s *= 0.5
            else:
                break
            x, fx = trial, ft
        if last:
            break
        t = min(t * GROWTH, m / tolerance)
    return x.reshape(n, 3)


__all__ = ["INSIDE", "moment_matrices", "physical_margin", "is_physical", "shrunk_to_physical",
           "physical_minimiser"]
