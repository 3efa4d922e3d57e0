"""A named landmark of an image or a model: a point and whether it is visible (TLMS files'
records, :mod:`core.files.landmarks`; the renderer's projected landmarks)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TLMSLandmark:
    name: str
    point: tuple  # (x, y) or (x, y, z)
    visible: bool = True
