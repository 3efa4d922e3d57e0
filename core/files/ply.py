"""Binary PLY writer for coloured triangle meshes (readable by Blender's PLY importer).

Vertex colours are written as 8-bit ``red green blue`` with byte = ⌊clamp(c, 0, 1)·255⌋
(the reference's PNG quantisation); values are the model's linear RGB, unconverted.
"""
from __future__ import annotations

import numpy as np

from .atomic import atomic_write_bytes


def color_to_bytes(colors: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(colors, np.float64), 0.0, 1.0)
    return np.minimum(np.floor(c * 255.0), 255).astype(np.uint8)


def ply_bytes(points: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None = None) -> bytes:
    p = np.asarray(points, np.float32).reshape(-1, 3)
    t = np.asarray(triangles, np.int32).reshape(-1, 3)
    header = ["ply", "format binary_little_endian 1.0", "comment written by momo_prt",
              f"element vertex {len(p)}", "property float x", "property float y", "property float z"]
    vfields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
        vfields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    header += [f"element face {len(t)}", "property list uchar int vertex_indices", "end_header"]
    v = np.empty(len(p), dtype=vfields)
    v["x"], v["y"], v["z"] = p[:, 0], p[:, 1], p[:, 2]
    if colors is not None:
        b = color_to_bytes(colors).reshape(-1, 3)
        v["red"], v["green"], v["blue"] = b[:, 0], b[:, 1], b[:, 2]
    f = np.empty(len(t), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"] = 3
    f["i"] = t
    return ("\n".join(header) + "\n").encode("ascii") + v.tobytes() + f.tobytes()


def write_ply(path, points, triangles, colors=None) -> None:
    atomic_write_bytes(path, ply_bytes(points, triangles, colors))
