"""Several photos' least-squares system for the mode finder (:mod:`.levenberg_marquardt`): one
system over all photos of one person.

Each photo contributes its own system's residuals (:class:`.photo_system.PhotoSystem`: its
pixels with the visibility held, its landmarks and its silhouette wells) over its own layout
(:class:`.jacobian.ParameterBlocks`); the joint layout has the identity's columns (shape,
colour) once and each photo's own (rotation, translation, focal length, expression, SH light).
The photos' normal equations are added into it (the identity's columns summed over the photos),
the prior enters once (identity) and per photo (expressions), coefficients on the box and pushed
outwards are held. A moved state has every photo moved, each photo's SH light re-solved in
closed form (the colour is shared: it stays in the joint step) and the coefficients kept in the
box; the first closed-form appearance solve is each photo's light. At an image temperature T
the objective is J, as for one photo (:mod:`.photo_system`): one T for every photo. The photos are
linearised side by side in forked processes where the machine has the cores (:mod:`core.forked`:
the same sums, the same steps).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ...forked import Ahead, jobs
from .levenberg_marquardt import tempered_objective
from .ridge import prior_best_factors, ridge_log_prior
from .photo_system import PhotoSystem, held_at_bounds, prior_scale, project


#: face pixels × parameters of the smallest photo from which the photos' linearisations are forked:
#: ICT-FaceKit's photos have 2–5 million (a linearisation ≈ 0.35 s), the built-in low face at
#: 128² ≈ 0.2 million (≈ 15 ms: less than a fork and its pickled result)
FORK_WORK = 1_000_000


@dataclass(frozen=True)
class PhotosLinearisation:
    """The system linearised at ``state`` (a tuple, one render parameter per photo): per photo its
    blocks, the joint column of each of its columns and its pixels' and landmarks' linearisation
    with their normal equations (its prior is added once, jointly); the joint size and the
    identity's columns (shape, colour)."""
    state: tuple
    blocks: list
    columns: list
    size: int
    shared: dict
    photos: list            # per photo: (pixels' linearisation without the Jacobian, H, g)


def _photo_equations(system, q, blocks):
    """One photo's part of the joint linearisation: its pixels' linearisation without the
    Jacobian (the silhouette's wells need its geometry only) and the normal equations of its
    pixels and landmarks (its prior is added jointly)."""
    lin, parts = system.parts(q, blocks)
    return (dataclasses.replace(lin, jacobian=None), *system.normal_equations(parts[:-1]))


class PhotosSystem:
    """The least-squares system of several photos (module docstring) over the problem's terms
    (``values`` from :class:`core.fitting.problem.photos.SeveralPhotos`)."""

    def __init__(self, problem, temperature: float = 1.0, reference=None):
        self.problem = problem
        self.temperature = float(temperature)
        refs = [None] * len(problem.photos) if reference is None else list(reference)
        self.systems = [PhotoSystem(photo.terms, temperature, ref) for photo, ref in zip(problem.photos, refs)]

    def values(self, state):
        p = self.problem
        return p.log_lm(state), p.log_prior(state), p.log_image(state)

    def objective(self, state, vals) -> float:
        """The log posterior at T = 1, else J (:meth:`.photo_system.PhotoSystem.objective`)."""
        return tempered_objective(vals, lambda: self.problem.log_appearance_prior(state), self.temperature) + \
            sum(f.log_focal_prior(q) for f, q in zip(self.systems, state))

    def with_appearance(self, state):
        return self._each(state, lambda f, q, b: f.project(q), [f.blocks(q) for f, q in zip(self.systems, state)])

    def settled(self, state):
        """Every photo along the exact albedo–light ridge alike (one colour) to where the prior is
        highest, or None (:meth:`.photo_system.PhotoSystem.settled`)."""
        ridge = self.systems[0].exact_ridge
        if ridge is None:
            return None

        def moved(z):
            return tuple(ridge.moved(q, z) for q in state)
        albedo_at = ridge.albedo_along(state[0], self.systems[0].renderer.model.colors)
        z = prior_best_factors(ridge_log_prior(self.problem.log_prior, moved, albedo_at), ridge.per_channel)
        return moved(z) if z.any() else None

    def visible(self, state) -> bool:
        return all(f.visible(q) for f, q in zip(self.systems, state))

    def linearise(self, state) -> PhotosLinearisation:
        blocks = [f.blocks(q) for f, q in zip(self.systems, state)]
        b0 = blocks[0]
        shared = {"shape": np.arange(b0.n_shape), "color": b0.n_shape + np.arange(b0.n_color)}
        size = b0.n_shape + b0.n_color
        columns = []
        for b in blocks:
            c = np.empty(b.size, np.int64)
            for name, sl in b.slices.items():
                n = sl.stop - sl.start
                if name in shared:
                    c[sl] = shared[name]
                else:
                    c[sl] = size + np.arange(n)
                    size += n
            columns.append(c)
        # the photos linearised side by side where the machine has the cores and a photo's part is
        # worth a fork (:mod:`core.forked`; a fork and the pickled part cost ≈ 5–60 ms)
        calls = [lambda f=f, q=q, b=b: _photo_equations(f, q, b) for f, q, b in zip(self.systems, state, blocks)]
        work = min(f.renderer.visibility(q).count * b.size for f, q, b in zip(self.systems, state, blocks))
        ahead, photos = Ahead(calls, min(jobs(), len(calls)) if work >= FORK_WORK else 1), []
        try:
            for k, call in enumerate(calls):
                ahead.fill(k)
                photos.append(ahead.take(k) if ahead.running(k) else call())
        finally:
            ahead.close()
        return PhotosLinearisation(tuple(state), blocks, columns, size, shared, photos)

    def barriers(self) -> list:
        return [{} for _ in self.systems]

    def fallback_holds(self, lin: PhotosLinearisation) -> list:
        """Every photo's expression coefficients, at T = 1 (:meth:`.photo_system.PhotoSystem.fallback_holds`)."""
        if self.temperature != 1.0:
            return []
        held = [c[b.slices["expression"]] for b, c in zip(lin.blocks, lin.columns)]
        held = np.concatenate(held) if held else np.zeros(0, np.int64)
        return [held] if held.size else []

    def equations(self, lin: PhotosLinearisation, barriers):
        """The joint normal equations (H, g): each photo's pixels, landmarks and silhouette wells
        (with its ``barriers``), the expressions' and the identity's priors; coefficients held at
        the box."""
        H, g = np.zeros((lin.size, lin.size)), np.zeros(lin.size)
        boxes = []
        for f, q, b, c, (pixels, Hp, gp), bar in zip(self.systems, lin.state, lin.blocks, lin.columns, lin.photos,
                                                     barriers):
            Hs, gs = f.normal_equations([f.silhouette_rows(pixels, b, bar)])
            H[np.ix_(c, c)] += Hp + Hs
            g[c] += gp + gs
            e = b.slices["expression"]
            if e.stop > e.start:                                     # each photo's expression prior
                scale = prior_scale(b, f.blendshapes)[b.n_shape:b.n_shape + b.n_expression]
                v = np.asarray(q.momo.expression, np.float64)[:b.n_expression]
                idx = c[e]
                H[idx, idx] += scale * scale
                g[idx] += v * scale * scale
            idx, values, lower, upper = f.box(b, q)
            boxes.append((c[idx], values, lower, upper))
        identity = np.concatenate([lin.shared["shape"], lin.shared["color"]])
        v = np.concatenate([np.asarray(lin.state[0].momo.shape, np.float64)[:len(lin.shared["shape"])],
                            np.asarray(lin.state[0].momo.color, np.float64)[:len(lin.shared["color"])]])
        w = np.ones(identity.size)          # the colour's prior an appearance prior: J's / T
        w[len(lin.shared["shape"]):] = 1.0 / self.temperature
        H[identity, identity] += w
        g[identity] += v * w
        idx, values, lower, upper = (np.concatenate(parts) for parts in zip(*boxes))
        idx, first = np.unique(idx, return_index=True)          # the identity's columns: once
        return held_at_bounds(H, g, idx, values[first], lower[first], upper[first])

    def moved(self, lin: PhotosLinearisation, delta):
        return self._each(lin.state, lambda f, q, b, c: project(b.apply(q, delta[c]), f.blendshapes), lin.blocks,
                          lin.columns)

    def _each(self, state, move, blocks, columns=None):
        """Every photo moved by ``move``, its light re-solved; the identity taken from photo 1
        (equal in all: shared columns); None if a photo's state is not valid."""
        out = []
        for k, (f, q, b) in enumerate(zip(self.systems, state, blocks)):
            light_only = dataclasses.replace(b, n_color=0)      # the colour is the identity's: in the joint step
            args = (f, q, b) if columns is None else (f, q, b, columns[k])
            moved = f.candidate(lambda: f.project(f.solve_appearance(move(*args), light_only)))
            if moved is None:
                return None
            out.append(moved)
        shape, color = out[0].momo.shape, out[0].momo.color
        return tuple(q.with_momo(q.momo.copy_with(shape=shape, color=color)) for q in out)

    def outline(self, state):
        return [f.outline(q) for f, q in zip(self.systems, state)]

    def pin_flips(self, before, state, barriers) -> bool:
        return any([f.pin_flips(b0, q, bar) for f, b0, q, bar in zip(self.systems, before, state, barriers)])


__all__ = ["FORK_WORK", "PhotosLinearisation", "PhotosSystem"]
