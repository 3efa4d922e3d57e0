"""The mode finder of a joint fit: one Levenberg–Marquardt system over all photos.

Each photo contributes the single mode finder's residuals (:class:`.mode_finder.ModeFinder`:
its pixels with the visibility held, its landmarks and its silhouette wells) over its own
layout (:class:`core.render.jacobian.ParameterBlocks`); the joint layout has the identity's
columns (shape, colour) once and each photo's own (rotation, translation, focal length,
expression, SH light). The photos' normal equations are added into it (the identity's columns
summed over the photos), the prior enters once (identity) and per photo (expressions); the
damped system (JᵀJ + λ·diag(JᵀJ)) δ = −Jᵀr is solved, every photo moved, each photo's SH light
re-solved in closed form (the colour is shared: it stays in the joint step), the coefficients
kept in the box, and the step accepted only if the true joint log posterior (every photo
re-rendered) rises; else λ grows. Deterministic, as the single mode finder.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from .mode_finder import (INITIAL_DAMPING, MAX_TRIES, STALL_ITERATIONS, TOLERANCE, ModeFinder, ModeStep,
                          blocks_of, prior_scale, project, solve_spd)


class JointModeFinder:
    """Levenberg–Marquardt over a joint fit's terms (:class:`.joint.JointTerms`)."""

    def __init__(self, terms, max_iterations: int, tolerance: float = TOLERANCE):
        self.terms, self.max_iterations, self.tolerance = terms, int(max_iterations), float(tolerance)
        self.finders = [ModeFinder(t, max_iterations, tolerance) for t in terms.photos]

    def values(self, state):
        t = self.terms
        return t.log_lm(state), t.log_prior(state), t.log_image(state)

    def _layout(self, state):
        """Per photo its blocks and the joint column of each of its columns; the joint size and the
        identity's columns (shape, colour)."""
        blocks = [blocks_of(f.terms.setup, q) for f, q in zip(self.finders, state)]
        b0 = blocks[0]
        shared = {"shape": np.arange(b0.n_shape), "color": b0.n_shape + np.arange(b0.n_color)}
        size = b0.n_shape + b0.n_color
        cols = []
        for b in blocks:
            c = np.empty(b.size, np.int64)
            for name, sl in b.slices.items():
                n = sl.stop - sl.start
                if name in shared:
                    c[sl] = shared[name]
                else:
                    c[sl] = size + np.arange(n)
                    size += n
            cols.append(c)
        return blocks, cols, size, shared

    def _linearised(self, state, blocks):
        """Per photo: its linearisation and the normal equations of its pixels and landmarks (its
        prior is added once, jointly, in :meth:`_system`)."""
        out = []
        for f, q, b in zip(self.finders, state, blocks):
            lin, parts = f.parts(q, b)
            out.append((lin, f.normal_equations(parts[:-1])))
        return out

    def _system(self, state, blocks, cols, size, shared, linearised, barriers):
        """The joint normal equations (H, g) at ``state``: each photo's pixels, landmarks and
        silhouette wells (with its ``barriers``), the expressions' and the identity's priors."""
        H, g = np.zeros((size, size)), np.zeros(size)
        for f, q, b, c, (lin, (Hp, gp)), bar in zip(self.finders, state, blocks, cols, linearised, barriers):
            Hs, gs = f.normal_equations([f.silhouette_rows(lin, b, bar)])
            H[np.ix_(c, c)] += Hp + Hs
            g[c] += gp + gs
            e = b.slices["expression"]
            if e.stop > e.start:                                     # each photo's expression prior
                scale = prior_scale(b, f.blendshapes)[b.n_shape:b.n_shape + b.n_expression]
                v = np.asarray(q.momo.expression, np.float64)[:b.n_expression]
                idx = c[e]
                H[idx, idx] += scale * scale
                g[idx] += v * scale * scale
        identity = np.concatenate([shared["shape"], shared["color"]])
        v = np.concatenate([np.asarray(state[0].momo.shape, np.float64)[:len(shared["shape"])],
                            np.asarray(state[0].momo.color, np.float64)[:len(shared["color"])]])
        H[identity, identity] += 1.0
        g[identity] += v
        return H, g

    def _moved(self, state, delta, blocks, cols):
        """Every photo moved by its part of ``delta``, its light re-solved; None if not valid."""
        out = []
        for f, q, b, c in zip(self.finders, state, blocks, cols):
            light_only = dataclasses.replace(b, n_color=0)      # the colour is the identity's: in the joint step
            moved = f.candidate(lambda: f.project(f.solve_appearance(project(b.apply(q, delta[c]), f.blendshapes),
                                                                      light_only)))
            if moved is None:
                return None
            out.append(moved)
        shape, color = out[0].momo.shape, out[0].momo.color          # equal in every photo (shared columns)
        return tuple(q.with_momo(q.momo.copy_with(shape=shape, color=color)) for q in out)

    def steps(self, state):
        """Generator of :class:`.mode_finder.ModeStep` (``params``: the state tuple) from
        ``state``; returns (the mode, its log values)."""
        vals = self.values(state)
        damping, small = INITIAL_DAMPING, 0
        for it in range(1, self.max_iterations + 1):
            if any(f.renderer.visibility(q).count == 0 for f, q in zip(self.finders, state)):
                break
            blocks, cols, size, shared = self._layout(state)
            linearised = self._linearised(state, blocks)
            before = [f.pixel_values(q) for f, q in zip(self.finders, state)]
            barriers = [{} for _ in state]
            accepted, gain = False, 0.0
            for _ in range(MAX_TRIES):
                H, g = self._system(state, blocks, cols, size, shared, linearised, barriers)
                scale = np.diag(H).copy()
                scale[scale <= 0] = 1.0
                delta = -solve_spd(H + damping * np.diag(scale), g)
                q = self._moved(state, delta, blocks, cols)
                qv = self.values(q) if q is not None else None
                if qv is not None and math.isfinite(sum(qv)) and sum(qv) > sum(vals):
                    gain = sum(qv) - sum(vals)
                    state, vals, accepted = q, qv, True
                    damping = max(damping / 3.0, 1e-9)
                    break
                # outline pixels a step flipped for the worse are pinned and the step solved again
                # (as the single mode finder does, per photo); otherwise more damping
                flipped = q is not None and any([f.bad_flips(b0, f.pixel_values(q1), bar) for f, b0, q1, bar
                                                 in zip(self.finders, before, q, barriers)])
                if not flipped:
                    damping *= 4.0
            yield ModeStep(it, self.max_iterations, accepted, state, vals[2], vals[0], vals[1], damping)
            small = small + 1 if gain < self.tolerance else 0
            if not accepted or small == STALL_ITERATIONS:
                break
        return state, vals


__all__ = ["JointModeFinder"]
