"""The mode finder's sums over residual rows: JᵀJ on BLAS, Jᵀr in one fixed order.

JᵀJ is a symmetric rank-k update (BLAS ``syrk``, by ``A.T @ A``'s form through scipy's BLAS): it
runs on every BLAS thread and gives the same bits whatever their number — OpenBLAS's ``syrk``
splits the output triangle among its threads, never the sum over rows (``gemm`` and ``gemv`` of
these tall, narrow shapes do split that sum, so their rounding follows the thread count; they are
not used here). ``tests/core/test_products.py`` checks both properties. Jᵀr (rows × 1) is an
einsum: memory-bound, and its summation order fixed.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg.blas import dsyrk


def gram(J: np.ndarray) -> np.ndarray:
    """JᵀJ (n, n) of rows J (m, n), symmetric to the bit."""
    J = np.asarray(J, np.float64)
    n = J.shape[1]
    if J.shape[0] == 0 or n == 0:
        return np.zeros((n, n))
    upper = dsyrk(1.0, J.T, trans=0)          # J.T: a Fortran-ordered (n, m) view of C-ordered rows
    return np.triu(upper) + np.triu(upper, 1).T


def normal_equations(parts, columns=None):
    """(Σ JᵀJ, Σ Jᵀr) over residual parts [(r (m,), J (m, n))], restricted to ``columns`` if given."""
    if columns is not None:
        parts = [(r, J[:, columns]) for r, J in parts]
    H = sum(gram(J) for _, J in parts)
    g = sum(np.einsum("ri,r->i", J, r) for r, J in parts)
    return H, g


__all__ = ["gram", "normal_equations"]
