"""Transfer-model files (HDF5, written atomically; see README):

    /transfer/T0                 float32 (N, n)      n = bands²
    /transfer/T                  float32 (K, N, n)
    /transfer/E                  float32 (J, N, n)   (absent in version-1 files: J = 0)
    /transfer/version            int32 scalar (2; version-1 files still read)
    /metadata  attributes: modelFingerprint (mesh, shape mean, K modes), expressionFingerprint
               (expression mean and J modes; "" for J = 0), modelFile, components (K), expressionComponents (J),
               bands, bounces, raySamples, backend, shapeSamples (M), seed, ridge, vertices (N)
    /metadata/heldOut attributes: samples, transferRelRMS, shadingRelRMS
"""
from __future__ import annotations

import math
import os

import h5py
import numpy as np

from ..model.transfer_model import LinearTransferModel, TransferModelError
from .atomic import atomic_path

SCHEMA_VERSION = 2

def write_transfer_model(tm: LinearTransferModel, path) -> None:
    """Write ``tm`` atomically; refused (nothing written) if any array holds NaN or Inf."""
    for name, a in (("T0", tm.T0), ("T", tm.T), ("E", tm.E)):
        if not np.isfinite(a).all():
            raise TransferModelError(f"{path}: transfer/{name}: NaN or Inf in the model to be written (not written)")
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("transfer")
            g.create_dataset("version", data=np.int32(SCHEMA_VERSION))
            g.create_dataset("T0", data=np.asarray(tm.T0, np.float32))
            g.create_dataset("T", data=np.asarray(tm.T, np.float32))
            g.create_dataset("E", data=np.asarray(tm.E, np.float32))
            m = f.create_group("metadata")
            attrs = {"modelFingerprint": tm.fingerprint, "modelFile": tm.model_file, "components": tm.n_components,
                     "expressionComponents": tm.n_expression_components,
                     "expressionFingerprint": tm.expression_fingerprint,
                     "bands": tm.bands, "bounces": tm.bounces, "raySamples": tm.ray_samples, "backend": tm.backend,
                     "shapeSamples": tm.shape_samples, "seed": tm.seed, "ridge": tm.ridge, "vertices": tm.n_vertices}
            for k, v in attrs.items():
                m.attrs[k] = v
            h = m.create_group("heldOut")
            for k, v in tm.held_out.items():
                h.attrs[k] = v


def read_transfer_model(path) -> LinearTransferModel:
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise TransferModelError(f"{path}: transfer model file not found")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise TransferModelError(f"{path}: not an HDF5 file") from None
    with f:
        for key in ("transfer/T0", "transfer/T", "metadata"):
            if key not in f:
                raise TransferModelError(f"{path}: {key}: missing (is this a momo_prt transfer model?)")
        T0, T = f["transfer/T0"][()], f["transfer/T"][()]
        E = f["transfer/E"][()] if "transfer/E" in f else None      # version 1: no expression inputs
        a = dict(f["metadata"].attrs)
        held = dict(f["metadata/heldOut"].attrs) if "metadata/heldOut" in f else {}
    if T0.ndim != 2 or T.ndim != 3 or T.shape[1:] != T0.shape:
        raise TransferModelError(f"{path}: transfer/T: shape {T.shape} does not match T0 {T0.shape}")
    if E is not None and (E.ndim != 3 or E.shape[1:] != T0.shape):
        raise TransferModelError(f"{path}: transfer/E: shape {E.shape} does not match T0 {T0.shape}")
    if not (np.isfinite(T0).all() and np.isfinite(T).all() and (E is None or np.isfinite(E).all())):
        raise TransferModelError(f"{path}: transfer: contains NaN or Inf")
    bands = int(a.get("bands", round(math.sqrt(T0.shape[1]))))
    if bands * bands != T0.shape[1]:
        raise TransferModelError(f"{path}: metadata.bands = {bands} does not match {T0.shape[1]} coefficients")

    def s(v):
        return v.decode() if isinstance(v, bytes) else str(v)
    return LinearTransferModel(T0, T, bands, s(a.get("modelFingerprint", "")), int(a.get("bounces", 0)),
                               int(a.get("raySamples", 0)), s(a.get("backend", "")), int(a.get("shapeSamples", 0)),
                               int(a.get("seed", 0)), float(a.get("ridge", 0.0)), s(a.get("modelFile", "")),
                               {k: (float(v) if k != "samples" else int(v)) for k, v in held.items()},
                               os.path.abspath(path), E, s(a.get("expressionFingerprint", "")))


__all__ = ["SCHEMA_VERSION", "read_transfer_model", "write_transfer_model"]
