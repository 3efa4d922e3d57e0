"""The 68 iBUG / Multi-PIE landmark points and the project's (Basel) landmark names.

Sources that come with the iBUG-68 vertex indices (ICT-FaceKit, the Surrey Face Model, eos's
mappings for BFM 2009/2017, FLAME's embedding) get their landmarks named as the detector writes
them (``core/detection/bfm_names.py``), so a detected photo fits any converted model. Points are
numbered 0–67 as in the iBUG annotation (0-based); sides are the subject's, as the Basel names:
point 36, the outer corner of the eye on the image's left in a frontal photo, is the subject's
right eye. Points without a Basel counterpart — the jaw contour (a silhouette, not a fixed
point on the skin), the brow's outer points, the nose bridge, eyelid points at a third of the
lid — keep the neutral name ``ibug68.NN`` (usable with landmarks clicked or detected under those
names). The table in docs/models.md is kept equal to this dictionary by a test.
"""
from __future__ import annotations

IBUG68_TO_BFM = {
    8: "center.chin.tip",
    19: "right.eyebrow.bend.upper",
    21: "right.eyebrow.inner_upper",
    22: "left.eyebrow.inner_upper",
    24: "left.eyebrow.bend.upper",
    30: "center.nose.tip",
    31: "right.nose.wing.tip",
    33: "center.nose.attachement_to_philtrum",
    35: "left.nose.wing.tip",
    36: "right.eye.corner_outer",
    39: "right.eye.corner_inner",
    42: "left.eye.corner_inner",
    45: "left.eye.corner_outer",
    48: "right.lips.corner",
    50: "right.lips.philtrum_ridge",
    51: "center.lips.upper.outer",
    52: "left.lips.philtrum_ridge",
    54: "left.lips.corner",
    57: "center.lips.lower.outer",
    62: "center.lips.upper.inner",
    66: "center.lips.lower.inner",
}


def ibug68_name(point: int) -> str:
    """The project's name of iBUG point ``point`` (0–67)."""
    if not 0 <= point < 68:
        raise ValueError(f"iBUG point {point} is not in 0…67")
    return IBUG68_TO_BFM.get(point, f"ibug68.{point:02d}")


def named_vertices(vertex_of_point) -> dict:
    """{name: vertex} from a sequence or mapping iBUG point → vertex index (missing points skipped)."""
    items = vertex_of_point.items() if hasattr(vertex_of_point, "items") else enumerate(vertex_of_point)
    return {ibug68_name(int(k)): int(v) for k, v in items if v is not None and 0 <= int(k) < 68}


def named_vertices_in(vertex_of_point, n: int, source, notes: list, usable=None) -> dict:
    """:func:`named_vertices` of the mapping read from ``source``, keeping the vertices of the mesh
    (0 ≤ v < ``n``, and in ``usable`` where given: the kept region's); the others are left out
    with a note naming them (never silently)."""
    named = named_vertices(vertex_of_point)
    kept = {k: v for k, v in named.items() if 0 <= v < n and (usable is None or v in usable)}
    dropped = sorted(set(named) - set(kept))
    if dropped:
        notes.append(f"{source}: {len(dropped)} landmark{'s' if len(dropped) > 1 else ''} "
                     f"({', '.join(dropped[:4])}{', …' if len(dropped) > 4 else ''}) map to vertices outside the "
                     f"mesh (0…{n - 1}){' or its region' if usable is not None else ''}: left out")
    return kept


__all__ = ["IBUG68_TO_BFM", "ibug68_name", "named_vertices", "named_vertices_in"]
