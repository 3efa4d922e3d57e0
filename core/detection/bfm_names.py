"""Which MediaPipe face-mesh point stands for which Basel (BFM 2017) landmark.

Names use the subject's left and right, as the Basel models do (the subject's right eye is on
the image's left in a frontal photo). "pupil" points come from the iris model, the others are
indices into MediaPipe's 468-point mesh. Only names whose anatomical point the mesh has are
listed: the mesh has no nostril interior (``nose.hole.center``), no hairline
(``center.front.trichion``) and no reliable fold points (``nasolabial_fold.*``), so those are
left to the user. The table in docs/method.md is kept equal to this dictionary by a test.
"""
from __future__ import annotations

PUPIL = "pupil"

MESH_TO_BFM = {
    "center.nose.tip": 4,
    "center.nose.attachement_to_philtrum": 2,
    "center.lips.upper.outer": 0,
    "center.lips.upper.inner": 13,
    "center.lips.lower.inner": 14,
    "center.lips.lower.outer": 17,
    "center.chin.tip": 152,
    "right.eye.corner_outer": 33,
    "right.eye.corner_inner": 133,
    "right.eye.top": 159,
    "right.eye.bottom": 145,
    "right.eye.pupil.center": PUPIL,
    "left.eye.corner_outer": 263,
    "left.eye.corner_inner": 362,
    "left.eye.top": 386,
    "left.eye.bottom": 374,
    "left.eye.pupil.center": PUPIL,
    "right.eyebrow.bend.upper": 105,
    "right.eyebrow.bend.lower": 52,
    "right.eyebrow.inner_upper": 107,
    "right.eyebrow.inner_lower": 55,
    "left.eyebrow.bend.upper": 334,
    "left.eyebrow.bend.lower": 282,
    "left.eyebrow.inner_upper": 336,
    "left.eyebrow.inner_lower": 285,
    "right.lips.corner": 61,
    "left.lips.corner": 291,
    "right.lips.philtrum_ridge": 37,
    "left.lips.philtrum_ridge": 267,
    "right.nose.wing.outer": 129,
    "left.nose.wing.outer": 358,
    "right.nose.wing.tip": 64,
    "left.nose.wing.tip": 294,
}


def mirrored(name: str) -> str:
    """The same landmark on the other side of the face (names without a side are unchanged)."""
    if name.startswith("left."):
        return "right." + name[5:]
    if name.startswith("right."):
        return "left." + name[6:]
    return name


__all__ = ["MESH_TO_BFM", "PUPIL", "mirrored"]
