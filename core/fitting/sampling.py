"""The sampling phase's Markov chain: Metropolis-Hastings with delayed acceptance over a cascade
of log terms, some tempered, with step sizes adapted during the burn-in.

A proposal (``propose(state, rng) -> (state', log q-ratio, name)``) is accepted stage by stage:
term i is evaluated only if the terms before it accepted, each with the MH rule on
``log_term / temperature`` (the proposal's ratio enters the first stage). With temperature 1
for every term this is the fit engine's image chain; the product of the stages' acceptances
leaves the tempered posterior Π exp(termᵢ/Tᵢ) invariant (delayed acceptance, Christen & Fox
2005). During the burn-in, every ``ADAPT_EVERY`` iterations each proposal's step sizes
(:func:`proposals.scale_steps`) grow by ``ADAPT_FACTOR`` if it was accepted more than 45 % of
the time in that window, shrink if less than 20 %; afterwards they stay fixed, so the kept
samples come from a fixed, valid kernel.
"""
from __future__ import annotations

from . import proposals as pr
from .mh import accept

ADAPT_EVERY, ADAPT_FACTOR = 100, 1.25


def tempered_chain(state, values, terms, proposal, total: int, burn_in: int, rng, stats=None):
    """Generator of (iteration from 1, proposal name, accepted, state, values) over ``total``
    iterations. ``terms``: [(log_value(state) → float, temperature)], ``values``: the current
    state's untempered log values (one per term). ``stats`` (name → [accepted, proposed]) is
    updated in place."""
    stats = {} if stats is None else stats
    window = {}
    values = tuple(values)
    for j in range(total):
        if j < burn_in and j and j % ADAPT_EVERY == 0:
            pr.scale_steps(proposal, {n: (ADAPT_FACTOR if a > 0.45 * k else 1 / ADAPT_FACTOR if a < 0.2 * k else 1.0)
                                      for n, (a, k) in window.items() if k >= 5})
            window = {}
        q, ratio, name = proposal.propose(state, rng)
        new = []
        for i, ((log_value, T), v) in enumerate(zip(terms, values)):
            nv = log_value(q)
            if not accept(nv / T, v / T, ratio if i == 0 else 0.0, rng):
                break
            new.append(nv)
        ok = len(new) == len(terms)
        if ok:
            state, values = q, tuple(new)
        for s in (stats, window):
            c = s.setdefault(name, [0, 0])
            c[0] += int(ok)
            c[1] += 1
        yield j + 1, name, ok, state, values


__all__ = ["ADAPT_EVERY", "ADAPT_FACTOR", "tempered_chain"]
