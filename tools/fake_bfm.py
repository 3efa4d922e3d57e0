"""Write a file with the sizes of BFM 2017 (model2017-1_bfm_nomouth.h5) for load tests.

53,149 vertices, 105,694 triangles, 199 shape / 199 colour / 100 expression
components, in the scalismo-faces writer layout. The data are random (the real
model is licensed and cannot be shipped); only sizes and layout matter here.
"""
from __future__ import annotations

import numpy as np

N_VERTICES, N_TRIANGLES = 53149, 105694
RANKS = {"shape": 199, "color": 199, "expression": 100}


def array_bytes() -> int:
    """Bytes of the arrays as stored (float32 bases/means/points, int32 cells)."""
    n3 = 3 * N_VERTICES
    per_sub = lambda k: 4 * (n3 * k + n3 + k + 1 + 3 * N_VERTICES + 3 * N_TRIANGLES)  # noqa: E731
    return sum(per_sub(k) for k in RANKS.values())


def write_bfm_sized(path, seed=0):
    import h5py
    rng = np.random.default_rng(seed)
    pts = (rng.standard_normal((3, N_VERTICES)) * 50).astype(np.float32)
    cells = rng.integers(0, N_VERTICES, (3, N_TRIANGLES), dtype=np.int32)
    with h5py.File(path, "w") as f:
        for sub, k in RANKS.items():
            g = f.create_group(sub)
            g["version/majorVersion"] = np.int32(0)
            g["version/minorVersion"] = np.int32(9)
            g["model/mean"] = rng.standard_normal(3 * N_VERTICES, dtype=np.float32)
            g["model/pcaBasis"] = rng.standard_normal((3 * N_VERTICES, k), dtype=np.float32) / np.float32(np.sqrt(3 * N_VERTICES))  # (numpy 2: a float64 scalar would promote)
            g["model/pcaVariance"] = np.linspace(100, 1, k).astype(np.float32)
            g["model/noiseVariance"] = np.array([0.01], np.float32)
            rep = g.create_group("representer")
            rep.attrs["name"] = np.bytes_({"shape": "gravis::MeshShapeRepresenter",
                                           "color": "gravis::MeshColorRepresenter",
                                           "expression": "gravis::MeshExpressionRepresenter"}[sub])
            rep["points"] = pts
            rep["cells"] = cells
        lm = '[{"id":"center.nose.tip","coordinates":[%r,%r,%r]}]' % tuple(float(c) for c in pts[:, 7])
        f["metadata/landmarks/json"] = np.bytes_(lm.encode())
