"""Take MediaPipe's face detector, face mesh and iris models (Apache-2.0) out of the
``mediapipe==0.10.21`` wheel — the last one that ships them — into the package's
``face_models/`` folder, where the landmark detector looks for them.

    .venv/bin/python tools/fetch_face_models.py [--out face_models] [--cache .cache/wheels]

The wheel (35.6 MB, any platform: the model files are the same) is downloaded once with pip
into the cache. Written: the three ``.tflite`` files (checked against their SHA-256),
``face_mesh_edges.txt`` (the mesh's 2,556 edges, from ``face_mesh_connections.py``, used for
surface normals) and MediaPipe's ``LICENSE``. Idempotent: nothing is downloaded when the
folder is complete.
"""
from __future__ import annotations

import argparse
import ast
import glob
import hashlib
import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WHEEL = "mediapipe==0.10.21"
PLATFORM = ("manylinux_2_28_x86_64", "3.11")
MEMBERS = {
    "face_detection_short_range.tflite": "mediapipe/modules/face_detection/face_detection_short_range.tflite",
    "face_landmark.tflite": "mediapipe/modules/face_landmark/face_landmark.tflite",
    "iris_landmark.tflite": "mediapipe/modules/iris_landmark/iris_landmark.tflite",
}
CONNECTIONS = "mediapipe/python/solutions/face_mesh_connections.py"
LICENSE = "mediapipe-0.10.21.dist-info/LICENSE"


def _models_module():
    import importlib
    sys.path.insert(0, ROOT)
    import cli                      # the package loader (no bpy needed)
    return importlib.import_module(cli.load_package().__name__ + ".core.detection.models")


def _wheel(cache):
    hits = glob.glob(os.path.join(cache, "mediapipe-0.10.21-*.whl"))
    if hits:
        return hits[0]
    os.makedirs(cache, exist_ok=True)
    print(f"==> downloading {WHEEL} (35.6 MB) for its model files", file=sys.stderr)
    subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
                    "--platform", PLATFORM[0], "--python-version", PLATFORM[1], "-d", cache, WHEEL], check=True)
    hits = glob.glob(os.path.join(cache, "mediapipe-0.10.21-*.whl"))
    if not hits:
        raise SystemExit(f"error: pip download of {WHEEL} left no wheel in {cache}")
    return hits[0]


def _write(path, data: bytes):
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


def mesh_edges(source: str) -> list:
    """FACEMESH_TESSELATION's (a, b) pairs from the connections module's text (no import)."""
    tree = ast.parse(source)
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "FACEMESH_TESSELATION" for t in node.targets):
            return sorted(ast.literal_eval(node.value.args[0]))
    raise SystemExit("error: FACEMESH_TESSELATION not found in the mediapipe wheel")


def fetch(out, cache) -> str:
    models = _models_module()
    if models.missing_files(out) == []:
        return out
    os.makedirs(out, exist_ok=True)
    with zipfile.ZipFile(_wheel(cache)) as z:
        for name, member in MEMBERS.items():
            data = z.read(member)
            digest = hashlib.sha256(data).hexdigest()
            if digest != models.SHA256[name]:
                raise SystemExit(f"error: {member} in the wheel has SHA-256 {digest}, expected {models.SHA256[name]}")
            _write(os.path.join(out, name), data)
        edges = mesh_edges(z.read(CONNECTIONS).decode("utf-8"))
        _write(os.path.join(out, models.EDGES), "".join(f"{a} {b}\n" for a, b in edges).encode())
        _write(os.path.join(out, "LICENSE"), z.read(LICENSE))
    missing = models.missing_files(out)
    if missing:
        raise SystemExit(f"error: {out}: still missing {', '.join(missing)}")
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(ROOT, "face_models"))
    ap.add_argument("--cache", default=os.path.join(ROOT, ".cache", "wheels"))
    a = ap.parse_args()
    print(fetch(a.out, a.cache))
