"""What every source converter shares: the result type, provenance, file checks."""
from __future__ import annotations

import datetime
import json
import os
from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelFileError
from ..files.atomic import sha256_of
from ..model.morphable import Landmark, MorphableModel

CONVERTER_VERSION = 1


@dataclass(frozen=True)
class Conversion:
    """A converted model and what the conversion noticed (one line each)."""

    model: MorphableModel
    notes: tuple = field(default_factory=tuple)


def provenance(fmt: str, source, files, options: dict, units: str, extra: dict | None = None) -> str:
    """The JSON provenance record: format, source path, each file's SHA-256, the options."""
    record = {
        "format": fmt,
        "source": os.path.abspath(os.fspath(source)),
        "files": {os.path.basename(os.fspath(p)): sha256_of(p) for p in files},
        "options": options,
        "source_units": units,
        "converter": f"momo_prt convert v{CONVERTER_VERSION}",
        "converted": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    record.update(extra or {})
    return json.dumps(record, indent=1, sort_keys=True)


def landmarks_at(points: np.ndarray, named_vertices: dict) -> dict:
    """{name: Landmark} at the given vertices of ``points`` (N, 3)."""
    return {name: Landmark(name, tuple(float(c) for c in np.float32(points[v])), int(v))
            for name, v in named_vertices.items()}


def need_file(path, what: str):
    if not os.path.isfile(path):
        raise ModelFileError(path, "", f"missing {what}")
    return path


def check_count(n: int, lo: int, hi: int, name: str):
    if n < lo or n > hi:
        raise ValueError(f"{name} must be in {lo}…{hi}, got {n}")
