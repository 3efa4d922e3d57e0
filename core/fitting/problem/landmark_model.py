"""The fit's landmarks: which target landmarks are used, and their positions for given
coefficients and pose — only the landmark vertices' rows of the shape (and expression) model.

Positions are window pixels (x right, y down, pixel i sampled at coordinate i), as
:func:`core.render.projection.project` gives them.
"""
from __future__ import annotations

import numpy as np

from ...errors import MomoError
from ...render import projection


class LandmarkModel:
    """Fast landmark positions: only the landmark vertices' rows of the shape model."""

    def __init__(self, model, names, vertices=None):
        """The rows of ``model``'s landmarks ``names`` — or, given ``vertices`` (one per name), of
        those vertices (e.g. the outline's sliding points at a state)."""
        self.names = list(names)
        idx = np.array([model.landmarks[n].vertex for n in self.names] if vertices is None else vertices,
                       np.int64).reshape(-1)
        rows = (3 * idx[:, None] + np.arange(3)).ravel()
        self.mean = model.shape.mean[rows].reshape(-1, 3)
        self.basis = np.asarray(model.shape.basis, np.float64)[rows] * model.shape.std      # (3k, K)
        e = model.expression
        if e is not None:       # the expression part: its mean and scaled modes at the same rows
            self.mean = self.mean + e.mean[rows].reshape(-1, 3)
            self.expression_basis = np.asarray(e.basis, np.float64)[rows] * e.std
        else:
            self.expression_basis = np.zeros((len(rows), 0))

    @staticmethod
    def _padded(coefficients, n):
        a = np.zeros(n)
        c = np.asarray(coefficients, np.float64)[:n]
        a[:c.size] = c
        return a

    def points(self, shape, expression=()):
        out = self.mean + (self.basis @ self._padded(shape, self.basis.shape[1])).reshape(-1, 3)
        if self.expression_basis.shape[1] and np.size(expression):
            out = out + (self.expression_basis @ self._padded(expression, self.expression_basis.shape[1])).reshape(-1, 3)
        return out

    def window(self, params):
        return projection.project(params, self.points(params.momo.shape, params.momo.expression))[:, :2]


def prepare_landmarks(model, target_landmarks, size=None, notes=(), minimum: int = 4):
    """Visible target landmarks known to the model (and inside the image, if ``size`` =
    (W, H) is given); returns (names, positions (k, 2), warnings). ``notes``: what was said of the
    landmarks before (e.g. outliers dropped), first among the warnings and in the error raised when
    fewer than ``minimum`` are usable."""
    names, pts, bad, outside = [], [], [], []
    notes = list(notes)
    for lm in target_landmarks:
        if not lm.visible:
            continue
        if lm.name not in model.landmarks:
            bad.append(lm.name)
            continue
        if not np.all(np.isfinite(lm.point)):
            raise MomoError(f"target landmark '{lm.name}' has a non-finite position")
        if size is not None and not (-1 <= lm.point[0] <= size[0] and -1 <= lm.point[1] <= size[1]):
            outside.append(lm.name)
            continue
        names.append(lm.name)
        pts.append(lm.point[:2])
    if bad:
        notes.append(f"{len(bad)} target landmarks unknown to the model were skipped: {', '.join(bad[:6])}"
                     + (" …" if len(bad) > 6 else ""))
    if outside:
        notes.append(f"{len(outside)} target landmarks outside the image were skipped: {', '.join(outside[:6])}"
                     + (" …" if len(outside) > 6 else ""))
    if len(names) < minimum:
        raise MomoError(f"only {len(names)} usable target landmarks (need at least {minimum} the model knows)"
                        + "".join(f"; {n}" for n in notes))       # what was skipped, in the same line
    return names, np.array(pts, np.float64), notes
