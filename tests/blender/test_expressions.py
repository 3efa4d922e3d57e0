"""Expressions in Blender: the fitted expression as shape keys (one per coefficient plus the
fitted mix), the expression sliders driving them, and Neutralise Expression."""
from __future__ import annotations

import json

import bpy
import numpy as np
import pytest

from momo_prt.blender import faces, shape_keys
from momo_prt.blender.images import write_png
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import from_json
from momo_prt.core.render.renderer import MoMoRenderer


def _evaluated_points(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    ev = obj.evaluated_get(dg)
    me = ev.to_mesh()
    buf = np.empty(len(me.vertices) * 3, np.float32)
    me.vertices.foreach_get("co", buf)
    ev.to_mesh_clear()
    return buf.reshape(-1, 3).astype(np.float64)


@pytest.fixture()
def fitted(synthetic_low, tmp_path):
    model = read_model(synthetic_low["face"])
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(128, 128)).with_pose(
        Pose(1.0, (10, -5, -1000), yaw=0.2)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance((0.5,) * 6, (), (2.0, 0.0, 1.5)))
    r = MoMoRenderer(model.truncate(6, 6, 3))
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(tmp_path / "t.png", img)
    write_tlms(tmp_path / "t.tlms", r.render_landmarks(truth))
    bpy.ops.momo_prt.import_model(filepath=synthetic_low["face"])
    obj = bpy.context.active_object
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components, s.fit_expression_components = 6, 6, 3
    assert bpy.ops.momo_prt.fit(image=str(tmp_path / "t.png"), landmarks=str(tmp_path / "t.tlms"),
                                iterations=300) == {"FINISHED"}
    return obj, model


def test_the_fit_leaves_its_expression_as_shape_keys(fitted):
    obj, model = fitted
    p = obj.momo_prt
    params = from_json(json.loads(p.fit_rps))
    assert len(params.momo.expression) == 3 and np.abs(params.momo.expression).max() > 0.1
    assert [round(c.value, 6) for c in p.expression][:3] == pytest.approx(list(params.momo.expression), abs=1e-6)
    names = [k.name for k in obj.data.shape_keys.key_blocks]
    assert names == ["Basis", "expression 01", "expression 02", "expression 03", shape_keys.EXPRESSION_MIX_KEY,
                     shape_keys.NEUTRAL_IDENTITY_KEY]
    np.testing.assert_allclose(np.array([v.co for v in obj.data.shape_keys.key_blocks[shape_keys.NEUTRAL_IDENTITY_KEY].data]),
                               model.shape_points(None, np.zeros(model.expression.rank)), atol=1e-3)
    want = model.shape_points(params.momo.shape, params.momo.expression)
    np.testing.assert_allclose(_evaluated_points(obj), want, atol=1e-3)      # Basis + Σ βₖ·(key − Basis)
    identity = model.shape_points(params.momo.shape, np.zeros(model.expression.rank))
    np.testing.assert_allclose(faces.read_points(obj.data), identity, atol=1e-4)   # the mesh: the identity


def test_sliders_drive_the_keys_and_neutralise_shows_the_identity(fitted):
    obj, model = fitted
    params = from_json(json.loads(obj.momo_prt.fit_rps))
    obj.momo_prt.expression[0].value = -1.0                        # a slider
    keys = obj.data.shape_keys.key_blocks
    assert keys["expression 01"].value == pytest.approx(-1.0)
    e = list(params.momo.expression)
    e[0] = -1.0
    np.testing.assert_allclose(_evaluated_points(obj), model.shape_points(params.momo.shape, e), atol=1e-3)
    assert bpy.ops.momo_prt.neutralise_expression() == {"FINISHED"}
    assert all(c.value == 0.0 for c in obj.momo_prt.expression)
    identity = model.shape_points(params.momo.shape, np.zeros(model.expression.rank))
    np.testing.assert_allclose(_evaluated_points(obj), identity, atol=1e-3)
    keys[shape_keys.EXPRESSION_MIX_KEY].value = 1.0                      # the fitted mix brought back by hand
    np.testing.assert_allclose(_evaluated_points(obj), model.shape_points(params.momo.shape, params.momo.expression),
                               atol=1e-3)


def test_neutralise_needs_an_expression_model(scalismo_data):
    bpy.ops.momo_prt.import_model(filepath=str(scalismo_data / "random-l4.h5"))
    with pytest.raises(RuntimeError, match="no expression model"):
        bpy.ops.momo_prt.neutralise_expression()
