"""The textured face as files other tools open: Wavefront OBJ + MTL, and binary glTF 2.0 (.glb).

Geometry: the fitted shape (with expression) in the model frame. OBJ keeps model units (mm
for BFM and the built-in face, like the PLY export); glTF is in metres (× 0.001, glTF's unit).
Both are y-up with the face looking along +z — the model frame, which is glTF's convention and
what Blender's OBJ/glTF importers turn into Blender's z-up. UVs per vertex (the layout has no
seams), v up; the OBJ's ``vt`` index equals its ``v`` index. Triangles wound counter-clockwise
seen from the front (flipped when the model's winding is the other way round).

Materials: the de-lit albedo texture as the diffuse / base colour map (so the face relights),
roughness 0.6, no metal. The glTF embeds its PNG; the OBJ's MTL names it next to the OBJ.
"""
from __future__ import annotations

import json
import os
import struct

import numpy as np

from ..files.atomic import atomic_write_bytes
from ..files.png import png_bytes, write_png
from ..model.mesh import vertex_normals
from .uv import split_at_seams

GLTF_METRES_PER_UNIT = 0.001


def outward_triangles(points, triangles) -> np.ndarray:
    """The triangles, wound counter-clockwise seen from the front: a face mask looks along +z
    (the model frame), so its area-weighted normal must point to +z; otherwise every triangle
    is flipped."""
    T = np.asarray(triangles, np.int64)
    P = np.asarray(points, np.float64)
    a, b, c = P[T[:, 0]], P[T[:, 1]], P[T[:, 2]]
    if np.cross(b - a, c - a)[:, 2].sum() < 0:
        return T[:, [0, 2, 1]]
    return T


def write_obj(path, points, triangles, uv, texture_file: str, material: str = "face") -> str:
    """OBJ + MTL (same name, .mtl) with per-vertex UVs and a material using ``texture_file``
    (a path relative to the OBJ). Returns the MTL path."""
    P = np.asarray(points, np.float64)
    T = outward_triangles(P, triangles) + 1
    UV = np.asarray(uv, np.float64)
    mtl_path = os.path.splitext(os.fspath(path))[0] + ".mtl"
    lines = [f"# momo_prt face: {len(P)} vertices, {len(T)} triangles (model units)",
             f"mtllib {os.path.basename(mtl_path)}", f"usemtl {material}"]
    body = "\n".join(lines) + "\n"
    body += "".join(f"v {x:.6f} {y:.6f} {z:.6f}\n" for x, y, z in P)
    body += "".join(f"vt {u:.6f} {v:.6f}\n" for u, v in UV)
    body += "".join(f"f {a}/{a} {b}/{b} {c}/{c}\n" for a, b, c in T)
    mtl = (f"newmtl {material}\nKa 0 0 0\nKd 1 1 1\nKs 0 0 0\nNs 10\nillum 1\nmap_Kd {texture_file}\n")
    atomic_write_bytes(mtl_path, mtl.encode())
    atomic_write_bytes(path, body.encode())
    return mtl_path


def _pad4(b: bytes, fill: bytes = b"\0") -> bytes:
    return b + fill * (-len(b) % 4)


def glb_bytes(points, triangles, uv, png: bytes, name: str = "face") -> bytes:
    """A binary glTF 2.0 with one textured mesh (positions, normals, UVs, uint32 indices)."""
    P = (np.asarray(points, np.float64) * GLTF_METRES_PER_UNIT).astype(np.float32)
    T = outward_triangles(points, triangles).astype(np.uint32)
    N = vertex_normals(np.asarray(points, np.float64), T).astype(np.float32)
    UV = np.asarray(uv, np.float64).copy()
    UV[:, 1] = 1.0 - UV[:, 1]               # glTF's v points down the image
    UV = UV.astype(np.float32)
    chunks, views, offset = [], [], 0
    for data, target in ((P, 34962), (N, 34962), (UV, 34962), (T, 34963), (png, None)):
        raw = data if isinstance(data, bytes) else np.ascontiguousarray(data).tobytes()
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(raw)}
        if target:
            view["target"] = target
        views.append(view)
        raw = _pad4(raw)
        chunks.append(raw)
        offset += len(raw)
    binary = b"".join(chunks)
    doc = {
        "asset": {"version": "2.0", "generator": "momo_prt"},
        "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{"attributes": {"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2},
                                                  "indices": 3, "material": 0}]}],
        "materials": [{"name": name, "pbrMetallicRoughness": {"baseColorTexture": {"index": 0},
                                                             "metallicFactor": 0.0, "roughnessFactor": 0.6}}],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"bufferView": 4, "mimeType": "image/png"}],
        "buffers": [{"byteLength": len(binary)}],
        "bufferViews": views,
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": len(P), "type": "VEC3",
             "min": P.min(0).tolist(), "max": P.max(0).tolist()},
            {"bufferView": 1, "componentType": 5126, "count": len(N), "type": "VEC3"},
            {"bufferView": 2, "componentType": 5126, "count": len(UV), "type": "VEC2"},
            {"bufferView": 3, "componentType": 5125, "count": int(T.size), "type": "SCALAR"},
        ],
    }
    js = _pad4(json.dumps(doc, separators=(",", ":")).encode(), b" ")
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (struct.pack("<4sII", b"glTF", 2, total) + struct.pack("<I4s", len(js), b"JSON") + js
            + struct.pack("<I4s", len(binary), b"BIN\0") + binary)


def write_glb(path, points, triangles, uv, png: bytes, name: str = "face") -> None:
    atomic_write_bytes(path, glb_bytes(points, triangles, uv, png, name))


def estimated_bytes(model, size: int) -> int:
    """A generous bound on what :func:`write_textured_face` writes (bytes): four textures as
    uncompressed RGBA, twice (the glTF embeds the albedo), and 400 bytes per vertex of mesh text."""
    return int(8 * 4 * size * size + 400 * model.n_vertices + (1 << 20))


def write_textured_face(out_dir, model, params, uv, textures) -> dict:
    """The files of a baked texture (``texture.FaceTextures``) in ``out_dir``: texture_photo.png,
    texture_albedo.png (PRT-de-lit when a transfer model was used), with PRT also
    texture_albedo_local.png and texture_delighting_difference.png, and face.obj + face.mtl +
    face.glb of the fitted shape using the albedo texture. Returns {kind: absolute path}."""
    out = os.path.abspath(os.fspath(out_dir))
    os.makedirs(out, exist_ok=True)
    paths = {k: os.path.join(out, f) for k, f in (("photo", "texture_photo.png"), ("albedo", "texture_albedo.png"),
                                                  ("obj", "face.obj"), ("gltf", "face.glb"))}
    write_png(paths["photo"], textures.photo)
    albedo_png = png_bytes(textures.albedo)
    atomic_write_bytes(paths["albedo"], albedo_png)
    if textures.albedo_prt is not None:
        paths["albedo_local"] = os.path.join(out, "texture_albedo_local.png")
        write_png(paths["albedo_local"], textures.albedo_local)
        paths["difference"] = os.path.join(out, "texture_delighting_difference.png")
        write_png(paths["difference"], textures.delighting_difference())
    momo = params.momo
    points = model.shape_points(momo.shape or None, (momo.expression or None) if model.has_expression else None)
    points, triangles, uv = split_at_seams(points, model.triangles, uv)     # one UV per exported vertex
    paths["mtl"] = write_obj(paths["obj"], points, triangles, uv, "texture_albedo.png")
    write_glb(paths["gltf"], points, triangles, uv, albedo_png)
    return paths


def read_glb_json(path) -> dict:
    """The JSON chunk of a .glb (for checks)."""
    with open(path, "rb") as f:
        magic, version, total = struct.unpack("<4sII", f.read(12))
        if magic != b"glTF":
            raise ValueError(f"{path}: not a binary glTF")
        n, kind = struct.unpack("<I4s", f.read(8))
        return json.loads(f.read(n))


__all__ = ["outward_triangles", "write_obj", "write_textured_face", "glb_bytes", "write_glb", "read_glb_json", "GLTF_METRES_PER_UNIT"]
