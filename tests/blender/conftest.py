"""Tier 2: the bpy wheel, with the add-on registered from the working tree."""
from __future__ import annotations

import pytest

bpy = pytest.importorskip("bpy", reason="tier-2 tests need the bpy wheel (./run test creates its venvs)")

import momo_prt  # noqa: E402,F401  (registered in sys.modules by tests/conftest.py)


@pytest.fixture(scope="session", autouse=True)
def registered_addon():
    momo_prt.register()
    yield momo_prt
    momo_prt.unregister()


@pytest.fixture(autouse=True)
def factory_reset():
    """Every test starts from an empty factory scene (our classes stay registered)."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    from momo_prt.blender import faces
    faces.forget_models()
    yield


@pytest.fixture(scope="session")
def synthetic_low(tmp_path_factory):
    """face.h5 / face_deluminated.h5 of the low level, with real BVH ambient occlusion."""
    from momo_prt.blender.raycast import ambient_occlusion
    from momo_prt.core.synthetic import write_synthetic
    out = tmp_path_factory.mktemp("synth_low")
    return write_synthetic(out, "low", 0, ambient_occlusion)
