"""Face models from other sources → this project's Morphable Model (the scalismo-faces layout).

``convert(source, format=None, **options)`` detects the source's format (or takes ``format``)
and returns a :class:`Conversion`; ``write_model`` then writes it. Formats (docs/models.md):

========== ============================================== ===========================
format     source                                          module
========== ============================================== ===========================
ict        ICT-FaceKit ``FaceXModel/`` folder (MIT)        ict.py
sfm        eos / Surrey Face Model ``.bin``               sfm.py
bfm2009    Basel 2009 ``01_MorphableModel.mat``            bfm_mat.py
deep3d     Deep3DFaceRecon ``BFM_model_front.mat``         bfm_mat.py
flame      FLAME ``generic_model.pkl`` / ``flame2023*.pkl``  flame.py (allow-list unpickler)
========== ============================================== ===========================
"""
from __future__ import annotations

import os

from ..errors import ModelFileError
from .common import Conversion

FORMATS = ("ict", "sfm", "bfm2009", "deep3d", "flame")


def detect_format(source) -> str:
    """The format of ``source`` from its name and first bytes; ModelFileError if none fits."""
    from . import bfm_mat, ict
    s = os.fspath(source)
    if not os.path.exists(s):
        raise ModelFileError(s, "", "file not found")
    if os.path.isdir(s):
        if ict.find_folder(s):
            return "ict"
        raise ModelFileError(s, "", "a folder that is not an ICT-FaceKit model (no generic_neutral_mesh.obj "
                                    "and vertex_indices.json)")
    low = s.lower()
    if low.endswith(".pkl"):
        return "flame"
    if low.endswith(".bin"):
        return "sfm"
    if low.endswith(".mat"):
        kind = bfm_mat.detect(bfm_mat.read_mat(s))
        if kind is None:
            raise ModelFileError(s, "shapeMU", "missing field (neither BFM 2009 nor Deep3DFaceRecon's BFM_model_front)")
        return kind
    if low.endswith((".h5", ".hdf5")):
        raise ModelFileError(s, "", "already a Morphable Model HDF5 file: nothing to convert")
    raise ModelFileError(s, "", "unknown source format (give --format: " + ", ".join(FORMATS) + ")")


def convert(source, format: str | None = None, *, region: str = "face", n_shape=None, n_color=None,
            n_expression=None, landmark_mapping=None) -> Conversion:
    fmt = format or detect_format(source)
    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    colour = {} if n_color is None else {"n_color": n_color}
    if fmt == "ict":
        from . import ict
        return ict.convert(source, region, n_shape, n_expression, **colour)
    if fmt == "sfm":
        from . import sfm
        return sfm.convert(source, mapping=landmark_mapping, n_shape=n_shape, **colour)
    if fmt in ("bfm2009", "deep3d"):
        from . import bfm_mat
        return bfm_mat.convert(source, landmark_mapping, n_shape, n_color, n_expression)
    from . import flame
    return flame.convert(source, n_shape, n_expression, **colour)


__all__ = ["FORMATS", "Conversion", "convert", "detect_format"]
