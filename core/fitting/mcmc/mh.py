"""Metropolis-Hastings mechanics (scalismo's Metropolis, MixtureProposal, filters).

A proposal is ``propose(state, rng) -> (new_state, log_transition_ratio, name)`` where the
ratio is log q(current → new) − log q(new → current) (0 for symmetric proposals).
"""
from __future__ import annotations

import math

import numpy as np


#: relative to |logP(current)|: a smaller difference is rounding (a tie)
TIE = 1e-8


def accept(log_new: float, log_current: float, log_transition_ratio: float, rng) -> bool:
    """a = logP(new) − logP(current) − log ratio; accept if a > 0 or u < exp(a). A difference within
    rounding (|a| ≤ :data:`TIE`·|logP(current)|: a move that keeps the rendering, as the
    albedo–light move, changes a sum over thousands of pixels in its last digits) counts as
    a = 0 — accepted after its draw, as an exact 0 always was — so the chain takes the same path
    whichever way the rounding fell (numpy 1 or 2, any BLAS)."""
    if math.isnan(log_transition_ratio):
        raise ValueError("NaN transition ratio")
    if log_new == -math.inf:
        return False
    if log_current == -math.inf:
        return True
    a = log_new - log_current - log_transition_ratio
    if abs(a) <= TIE * abs(log_current):
        a = 0.0
    return a > 0 or rng.random() < math.exp(a)


class Mixture:
    """Select component i with probability wᵢ/Σw (one uniform draw, first cumulative ≥ u)."""

    def __init__(self, components):
        self.components = [c for _, c in components]
        w = np.array([w for w, _ in components], np.float64)
        if (w < 0).any() or w.sum() <= 0:
            raise ValueError("mixture weights must be non-negative and not all zero")
        self.cumulative = np.cumsum(w / w.sum())

    def select(self, rng):
        u = rng.random()
        return self.components[min(int(np.searchsorted(self.cumulative, u, side="left")),
                                   len(self.components) - 1)]

    def propose(self, state, rng):
        return self.select(rng).propose(state, rng)
