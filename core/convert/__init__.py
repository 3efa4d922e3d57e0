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

from ..errors import ModelFileError, MomoError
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
    if ict.find_folder(s):
        return "ict"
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
            n_expression=None, landmark_mapping=None, parts: bool = True) -> Conversion:
    fmt = format or detect_format(source)
    if fmt not in FORMATS:
        raise ValueError(f"--format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    colour = {} if n_color is None else {"n_color": n_color}
    if fmt == "ict":
        from . import ict
        return ict.convert(source, region, n_shape, n_expression, parts=parts, **colour)
    if fmt == "sfm":
        from . import sfm
        return sfm.convert(source, mapping=landmark_mapping, n_shape=n_shape, **colour)
    if fmt in ("bfm2009", "deep3d"):
        from . import bfm_mat
        found = bfm_mat.detect(bfm_mat.read_mat(os.fspath(source)))
        if format is not None and found != fmt:
            raise ModelFileError(os.fspath(source), "", f"--format {fmt} given, but the file holds "
                                 + (f"a {found} model" if found else "neither a BFM 2009 nor a Deep3D model"))
        return bfm_mat.convert(source, landmark_mapping, n_shape, n_color, n_expression)
    from . import flame
    return flame.convert(source, n_shape, n_expression, landmark_mapping=landmark_mapping, **colour)


def is_model_file(path) -> bool:
    """True for a Morphable Model HDF5 file (nothing to convert)."""
    return os.fspath(path).lower().endswith((".h5", ".hdf5"))


def converted_path(source, format: str, region: str = "face") -> str:
    """Where :func:`ensure_converted` writes a source's model: beside it, ``<name>.h5`` (ICT:
    ``<folder>_<region>.h5`` beside the FaceXModel folder)."""
    s = os.path.abspath(os.fspath(source))
    if format == "ict":
        from . import ict
        folder = ict.find_folder(s)
        return f"{folder.rstrip(os.sep)}_{region}.h5"
    return os.path.splitext(s)[0] + ".h5"


def ensure_converted(source, region: str = "face"):
    """(model path, notes, reused): a Morphable Model file for ``source`` — the file itself when it
    is one; otherwise converted (with the default options and ``region``) and written beside it, or
    an earlier conversion there reused when its provenance records the same source, options and
    source files (SHA-256)."""
    from ..files import model_io
    if is_model_file(source):
        return os.fspath(source), (), False
    fmt = detect_format(source)
    out = converted_path(source, fmt, region)
    if os.path.isfile(out) and _same_conversion(out, fmt, region):
        return out, (), True
    result = convert(source, fmt, region=region)
    model_io.write_model(result.model, out)
    return out, result.notes, False


def _same_conversion(out, fmt, region) -> bool:
    """True when ``out`` records a conversion of the same format (and ICT region) whose source
    files are all unchanged (their SHA-256)."""
    import json
    from ..files import model_io
    from ..files.atomic import sha256_of
    try:
        record = json.loads(model_io.read_model(out).metadata.get("provenance", "{}"))
        source = record["source"]
        folder = source if os.path.isdir(source) else os.path.dirname(source)
        if record["format"] != fmt or (fmt == "ict" and record["options"].get("region") != region):
            return False
        files = record["files"]
        return bool(files) and all(sha256_of(os.path.join(folder, name)) == digest for name, digest in files.items())
    except (MomoError, OSError, ValueError, KeyError, TypeError):
        return False


__all__ = ["FORMATS", "Conversion", "convert", "converted_path", "detect_format", "ensure_converted",
           "is_model_file"]
