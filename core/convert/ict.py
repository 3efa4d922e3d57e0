"""ICT-FaceKit "Light" (github.com/ICT-VGL/ICT-FaceKit, MIT) → a Morphable Model.

Source: the folder ``FaceXModel/`` of the repository (or the repository root above it):
``generic_neutral_mesh.obj`` (26,719 vertices, cm, y up, +z out of the face, +x the subject's
left — the Basel frame), ``identityNNN.obj`` (the neutral displaced by one standard deviation of
orthogonal identity mode NNN; any number, numbered from 000 without gaps), the expression
blendshapes ``<ARKit name>.obj`` (full-strength, listed in ``vertex_indices.json``),
``vertex_indices.json`` (``idx_to_landmark_verts``: the 68 iBUG vertices) and ``LICENSE``.

Conversion (units mm):
* The **region** — a prefix of the vertex order (the repository README's tables): ``face``
  (vertices 0–9,408: the skin of the face with eyelids and lips, no mouth or eye sockets),
  ``narrow`` (0–6,705, the inner face), ``head`` (0–11,247: face, head and neck). Eyes, teeth,
  gums, sockets and lashes are not in the fitted mesh, so they cannot pull the fit; they are kept
  as separate **parts** (``PARTS``; ``parts=False``: left out) that move with the shape and
  expression coefficients and follow the face in Blender. Triangles: the source's quads split
  into two (fan), kept where all three corners are in the region.
* **Shape**: the modes D (3n, K) restricted to the region. Over the whole mesh they are
  orthogonal and mode k's variance is ‖D_k‖²; on a region they are not, so the model is the same
  Gaussian re-diagonalised: D = U S Vᵀ, basis U, variances S² (exact: U S² Uᵀ = D Dᵀ).
* **Expression**: the blendshapes kept as named deltas (kind "blendshapes", weights in [0, 1]);
  a blendshape that does not move the region (e.g. the pupils') is left out, with a note.
* **Colour**: ICT has none — :func:`core.model.smooth_color.smooth_color_model`.
* **Landmarks**: the 68 iBUG vertices, named by ``core/convert/ibug68.py``.
* **UVs**: the source's per-corner layout (with its seams) in ``metadata/uv``.
"""
from __future__ import annotations

import json
import os
import re

import numpy as np

from ..errors import ModelFileError
from ..model.morphable import ModelPart, MorphableModel, PCAModel
from ..model.smooth_color import prior_record, smooth_color_model
from .common import Conversion, landmarks_at, need_file, provenance
from .ibug68 import named_vertices_in
from .obj import read_obj, read_obj_points

CM = 10.0                                   # mm per source unit
REGIONS = {"face": 9409, "narrow": 6706, "head": 11248}
# The separate parts (vertex ranges [start, stop) of the repository README's table), carried as
# objects that follow the fitted face; the fit never sees them
PARTS = {
    "mouth_socket": (11248, 13294), "eye_socket_left": (13294, 13678), "eye_socket_right": (13678, 14062),
    "gums_and_tongue": (14062, 17039), "teeth": (17039, 21451),
    "sclera_left": (21451, 22221), "iris_left": (22221, 23021),
    "sclera_right": (23021, 23791), "iris_right": (23791, 24591),
    "eyelashes_left": (25351, 26035), "eyelashes_right": (26035, 26719),
}
SHAPE_NOISE_VARIANCE = 1e-4                 # mm²
NEUTRAL = "generic_neutral_mesh.obj"
INDICES = "vertex_indices.json"
_IDENTITY = re.compile(r"^identity(\d{3})\.obj$")


def find_folder(source) -> str | None:
    """The FaceXModel folder at or under ``source``, or None."""
    s = os.fspath(source)
    if os.path.isfile(s) and os.path.basename(s) in (NEUTRAL, INDICES):     # a file inside the folder
        s = os.path.dirname(os.path.abspath(s))
    for d in (s, os.path.join(s, "FaceXModel")):
        if os.path.isfile(os.path.join(d, NEUTRAL)) and os.path.isfile(os.path.join(d, INDICES)):
            return d
    return None


def identity_files(folder) -> list:
    numbers = sorted(int(m.group(1)) for m in map(_IDENTITY.match, os.listdir(folder)) if m)
    for expected, k in enumerate(numbers):
        if k != expected:
            missing = os.path.join(folder, f"identity{expected:03d}.obj")
            raise ModelFileError(missing, "", f"missing identity mode (found identity{k:03d}.obj after "
                                              f"identity{expected - 1:03d}.obj)" if expected else
                                              "missing identity mode (the modes are numbered from 000)")
    if not numbers:
        raise ModelFileError(os.path.join(folder, "identity000.obj"), "", "missing: no identity modes in the folder")
    return [os.path.join(folder, f"identity{k:03d}.obj") for k in numbers]


def _displacements(files, neutral):
    """(N, 3, K) displacements of every vertex of the whole head, mm."""
    cols = np.empty((len(neutral), 3, len(files)))
    for k, path in enumerate(files):
        p = read_obj_points(path)
        if p.shape != neutral.shape:
            raise ModelFileError(path, "'v' records", f"has {len(p)} vertices, {NEUTRAL} has {len(neutral)}")
        cols[:, :, k] = (p - neutral) * CM
    return cols


def _parts(mesh, D_full, V, E_full, names):
    """The parts of ``names`` (PARTS) as ModelPart: mean, triangles, shape deltas D_p V (the
    model's shape coefficients α move the raw modes by c = V α, since D V = U S), blendshapes."""
    out = []
    for name in names:
        a, b = PARTS[name]
        keep = np.all((mesh.triangles >= a) & (mesh.triangles < b), axis=1)
        shape = D_full[a:b].reshape(-1, D_full.shape[2]) @ V
        expression = E_full[a:b].reshape(-1, E_full.shape[2]) if E_full is not None else np.zeros((3 * (b - a), 0))
        out.append(ModelPart(name, mesh.points[a:b] * CM, mesh.triangles[keep] - a, shape, expression))
    return tuple(out)


def convert(source, region: str = "face", n_shape: int | None = None, n_expression: int | None = None,
            n_color: int = 40, parts: bool = True) -> Conversion:
    """ICT-FaceKit's folder (``source``: it or a file in it) as a Conversion: the ``region``'s
    neutral mesh, ``n_shape`` identity modes (default all), ``n_expression`` of its ARKit
    blendshapes (default all), a colour model of ``n_color`` modes, its landmarks and (``parts``)
    the eyeballs, teeth and the rest as parts. One function, read top to bottom as the folder's
    files are: each step checks one file and names it in its error."""
    folder = find_folder(source)
    if folder is None:
        raise ModelFileError(source, "", f"not an ICT-FaceKit folder (no {NEUTRAL} and {INDICES})")
    if region not in REGIONS:
        raise ValueError(f"region must be one of {', '.join(REGIONS)}, got '{region}'")
    n = REGIONS[region]
    notes = []
    mesh = read_obj(os.path.join(folder, NEUTRAL))
    neutral = mesh.points
    if len(neutral) < n:
        raise ModelFileError(os.path.join(folder, NEUTRAL), "'v' records",
                             f"has {len(neutral)} vertices, the {region} region needs {n}")
    try:
        with open(os.path.join(folder, INDICES)) as f:
            indices = json.load(f)
        lm = [int(v) for v in indices["idx_to_landmark_verts"]]
        expression_names = [str(e) for e in indices["expressions"]]
    except (OSError, ValueError, KeyError, TypeError) as e:
        field = e.args[0] if isinstance(e, KeyError) else ""
        raise ModelFileError(os.path.join(folder, INDICES), field,
                             "missing field" if field else f"not the ICT index file ({e})") from None
    if len(lm) != 68:
        raise ModelFileError(os.path.join(folder, INDICES), "idx_to_landmark_verts", f"has {len(lm)} indices, expected 68")

    files = identity_files(folder)
    if n_shape is not None:
        if not 1 <= n_shape <= len(files):
            raise ValueError(f"--shape-components must be in 1…{len(files)} (identity files found), got {n_shape}")
        files = files[:n_shape]
    keep = np.all(mesh.triangles < n, axis=1)
    triangles = mesh.triangles[keep]
    points = neutral[:n] * CM

    D_full = _displacements(files, neutral)
    D = D_full[:n].reshape(3 * n, -1)
    U, s, Vt = np.linalg.svd(D, full_matrices=False)
    shape = PCAModel(points.reshape(-1), U, s ** 2, SHAPE_NOISE_VARIANCE)

    expr_files = [need_file(os.path.join(folder, f"{name}.obj"), f"expression blendshape '{name}'")
                  for name in expression_names]
    if n_expression is not None:
        expr_files, expression_names = expr_files[:n_expression], expression_names[:n_expression]
    expression = None
    E_full = None
    if expr_files:
        E_full = _displacements(expr_files, neutral)
        E = E_full[:n].reshape(3 * n, -1)
        norms = np.linalg.norm(E, axis=0)
        moving = norms > 1e-6 * max(float(norms.max()), 1e-300)
        for name in np.array(expression_names)[~moving]:
            notes.append(f"blendshape '{name}' does not move the {region} region; left out")
        if moving.any():
            E, norms, E_full = E[:, moving], norms[moving], E_full[:, :, moving]
            names = tuple(np.array(expression_names)[moving])
            expression = PCAModel(np.zeros(3 * n), E / norms, norms ** 2, 0.0, "blendshapes", names)

    color = smooth_color_model(points, triangles, n_color, source=os.path.join(folder, NEUTRAL))
    used = set(np.unique(triangles).tolist())
    named = named_vertices_in(lm, n, os.path.join(folder, INDICES), notes, used)
    licence_path = os.path.join(folder, "LICENSE")
    licence = open(licence_path, encoding="utf-8", errors="replace").read() if os.path.isfile(licence_path) else ""
    if not licence:
        notes.append("no LICENSE file beside the model: the ICT-FaceKit licence is MIT (ICT-VGL/ICT-FaceKit)")
    options = {"region": region, "shape_components": len(files), "parts": bool(parts),
               "expressions": len(expression.names) if expression is not None else 0, "color_components": color.rank}
    record = provenance("ict", folder, [os.path.join(folder, NEUTRAL), os.path.join(folder, INDICES)] + files
                        + expr_files, options, "cm",
                        {**prior_record(),
                         "licence_name": "MIT", "copyright": "2020 USC Institute for Creative Technologies"})
    uv = None
    if len(mesh.uvs) and (mesh.triangle_uvs[keep] >= 0).all():
        uv = (mesh.uvs, mesh.triangle_uvs[keep])
    head_parts = _parts(mesh, D_full, Vt.T, E_full if expression is not None else None, PARTS) if parts else ()
    model = MorphableModel(points, triangles, shape, color, expression, landmarks_at(points, named),
                           versions={"shape": "0.9", "color": "0.9", "expression": "0.9"},
                           metadata={"licence": licence, "provenance": record}, uv=uv, parts=head_parts)
    return Conversion(model, tuple(notes))
