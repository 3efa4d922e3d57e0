"""The fit's one Metropolis-Hastings chain: delayed acceptance over a cascade of log terms, some
tempered, with step sizes adapted during a burn-in. The landmark chain (one term, the
landmarks), the image chain (landmarks → prior → image, untempered, no burn-in) and the
sampling chain (landmarks + prior, then the tempered image, with burn-in) are its configurations.

A proposal (``propose(state, rng) -> (state', log q-ratio, name)``) is accepted stage by stage:
a stage (one or more terms) is evaluated only if the stages before it accepted, each with the MH
rule on the sum of its ``log_term / temperature`` (the proposal's ratio enters the first stage). The product of the stages' acceptances
leaves the tempered posterior Π exp(termᵢ/Tᵢ) invariant (delayed acceptance, Christen & Fox
2005). During the burn-in, every ``ADAPT_EVERY`` iterations each proposal's step sizes
(:func:`proposals.scale_steps`) grow by ``ADAPT_FACTOR`` if it was accepted more than 45 % of
the time in that window, shrink if less than 20 %. ``adaptive`` block proposals
(:mod:`.adaptive`, part of ``proposal``) see every burn-in state, adapt their scale in the same
windows and refit their covariance at a quarter, half and three quarters of the burn-in.
Afterwards everything stays fixed, so the kept samples come from a fixed, valid kernel.
"""
from __future__ import annotations

from . import proposals
from .mh import accept

ADAPT_EVERY, ADAPT_FACTOR = 100, 1.25


def mh_chain(state, values, terms, proposal, total: int, burn_in: int, rng, stats=None, adaptive=(),
             stages=None, stat_prefix=""):
    """Generator of (iteration from 1, proposal name, accepted, state, values) over ``total``
    iterations. ``terms``: [(log_value(state) → float, temperature)] — a temperature is a number
    or a function of the proposal's name (a move's block: e.g. the image term tempered for the
    geometry's moves only, :mod:`core.fitting.problem.image_evidence`) —, ``values``: the current
    state's untempered log values (one per term). ``stats`` (name → [accepted, proposed]) is
    updated in place. ``adaptive``: the adaptive proposals inside ``proposal`` (:mod:`.adaptive`).
    ``stages``: term indices accepted together, in order (default: one stage per term) — e.g. the
    landmarks and the prior together, whose sum a conditional move's transition ratio cancels.
    ``stat_prefix`` goes before the proposal's name in ``stats`` (e.g. "lm:" for the landmark chain)."""
    stages = [[k] for k in range(len(terms))] if stages is None else [list(st) for st in stages]
    if [k for st in stages for k in st] != list(range(len(terms))):
        raise ValueError("stages must list every term once, in order")
    stats = {} if stats is None else stats
    window = {}
    values = tuple(values)
    refits = {burn_in * k // 4 for k in (1, 2, 3)}
    for j in range(total):
        if j < burn_in:
            for a in adaptive:
                a.observe(state)
            if j and j % ADAPT_EVERY == 0:
                proposals.scale_steps(proposal, {n: (ADAPT_FACTOR if a > 0.45 * k else 1 / ADAPT_FACTOR if a < 0.2 * k
                                                     else 1.0) for n, (a, k) in window.items() if k >= 5})
                for a in adaptive:
                    a.adapt(*window.get(a.name, (0, 0)))
                window = {}
            if j in refits:
                for a in adaptive:
                    a.refit()
        elif j == burn_in:
            for a in adaptive:
                a.freeze()
        q, ratio, name = proposal.propose(state, rng)
        new = []
        for i, stage in enumerate(stages):
            nv = [terms[k][0](q) for k in stage]
            temps = [_temperature(terms[k][1], name) for k in stage]
            if not accept(sum(v / t for v, t in zip(nv, temps)),
                          sum(values[k] / t for k, t in zip(stage, temps)), ratio if i == 0 else 0.0, rng):
                break
            new += nv
        ok = len(new) == len(terms)
        if ok:
            state, values = q, tuple(new)
        for s, key in ((stats, stat_prefix + name), (window, name)):
            c = s.setdefault(key, [0, 0])
            c[0] += int(ok)
            c[1] += 1
        yield j + 1, name, ok, state, values


def _temperature(t, name) -> float:
    return t(name) if callable(t) else t


__all__ = ["ADAPT_EVERY", "ADAPT_FACTOR", "mh_chain"]
