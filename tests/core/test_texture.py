"""UV textures of a fit — the photo projected, and de-lit (local and PRT).

Ground truth: the built-in face rendered with known parameters (local, and PRT with a transfer
model baked by Embree); its true per-vertex albedo rasterised into the layout is the texture
the de-lighting must recover."""
from __future__ import annotations

import numpy as np
import pytest

from momo_prt.core.texture import asset_export as ax
from momo_prt.core.texture import photo_texture as tx
from momo_prt.core.texture import uv as uvm
from momo_prt.core.render.params import ColorTransform, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer, PRTRenderer
from momo_prt.core.synthetic import photo_target, synthesize

SIZE = 256


@pytest.fixture(scope="module")
def face(fake_ao):
    return synthesize("low", 0, fake_ao).deluminated.truncate(10, 10, 0).neutral()


@pytest.fixture(scope="module")
def layout(face):
    return uvm.layout_for(face)


@pytest.fixture(scope="module")
def truth(face):
    _, _, p = photo_target(face, 256, 10)
    L = np.zeros((9, 3))            # light from above-left: shadows under the brows and beside the nose
    L[0], L[1], L[2], L[3] = [1.0, 0.95, 0.9], [0.55, 0.5, 0.45], [0.25, 0.25, 0.25], [-0.35, -0.3, -0.3]
    return p.with_environment_map(SphericalHarmonicsLight(L))


@pytest.fixture(scope="module")
def prt_model(face, require):
    try:
        import embreex  # noqa: F401
        from momo_prt.core.prt.rays import embree_transfer
    except ImportError:
        embree_transfer = None
    require(embree_transfer is not None, "embreex is not installed")
    from momo_prt.core.prt.transfer_model import build
    return build(face, 3, 8, lambda p, t, n: embree_transfer(p, t, n, 400, 3), backend="embree", seed=0)


def true_texture(face, layout, params):
    return tx.vertex_texture(layout, face.triangles, face.colors(params.momo.color), SIZE)


def test_texel_centres_follow_the_documented_convention(face, layout):
    """A linear function of UV (the UV itself) is reproduced exactly at every covered texel."""
    surf = tx.texel_surface(layout, face.triangles, SIZE)
    uv_t = surf.interpolate_rows(np.ascontiguousarray(layout.T))
    j, i = np.divmod(surf.texels, SIZE)
    np.testing.assert_allclose(uv_t[0], (i + 0.5) / SIZE, atol=1e-9)
    np.testing.assert_allclose(uv_t[1], 1 - (j + 0.5) / SIZE, atol=1e-9)
    assert np.unique(surf.texels).size == surf.texels.size
    img = surf.image(np.ones((1, surf.texels.size)))
    assert np.all(img == 1.0)                                      # the gutter is filled too


def test_the_layout_is_stored_next_to_the_model_and_recomputed_for_another_mesh(face, layout, tmp_path):
    path = tmp_path / "face.h5"
    uvm.forget_layouts()
    uv = uvm.layout_for(face, str(path))
    stored = tmp_path / "face.uv.h5"
    assert stored.exists()
    np.testing.assert_array_equal(uvm.read_layout(str(stored)), uv)
    np.testing.assert_array_equal(uv, layout)
    fp_other = uvm.mesh_fingerprint(face.shape_points() * 1.01, face.triangles)
    assert uvm.read_layout(str(stored), fp_other) is None           # made for another mesh: not used
    stats = uvm.layout_statistics(face.shape_points(), face.triangles, uv)
    assert stats["flipped"] == 0
    # upright: the model's +y is the layout's +v, its +x the layout's +u
    P = face.shape_points()
    assert np.corrcoef(P[:, 1], uv[:, 1])[0, 1] > 0.9 and np.corrcoef(P[:, 0], uv[:, 0])[0, 1] > 0.9


def test_colour_transform_is_undone_exactly():
    ct = ColorTransform((1.2, 0.9, 1.1), 0.7, (0.02, -0.01, 0.03))
    rgb = np.random.default_rng(0).uniform(0, 1, (3, 50))
    from momo_prt.core.render.renderer import apply_color_transform
    np.testing.assert_allclose(tx.inverse_color_transform(ct, apply_color_transform(ct, rgb)), rgb, atol=1e-12)


def test_local_delighting_recovers_the_albedo_of_a_local_rendering(face, layout, truth):
    params = truth.with_color_transform(ColorTransform((1.1, 0.95, 1.05), 0.8, (0.01, 0.0, -0.01)))
    target = MoMoRenderer(face).render(params)
    ft = tx.bake(face, params, target, layout, options=tx.TextureOptions(size=SIZE))
    gt = true_texture(face, layout, params)
    seen = ft.weight > 0.9
    assert seen.sum() > 0.3 * ft.covered.sum()
    err = np.abs(ft.albedo_local - gt).max(2)
    assert np.median(err[seen]) < 2e-3 and np.percentile(err[seen], 99) < 0.03
    # where the photo does not show the face the model albedo is used: exactly the truth here
    unseen = ft.covered & (ft.weight == 0)
    assert unseen.any() and np.abs(ft.albedo_local - gt)[unseen].max() < 1e-9
    # the photo texture, looked up again under the fitted camera, is the target image
    back = tx.render_textured(face, params, layout, ft.photo)
    relit = tx.render_textured(face, params, layout, ft.albedo_local, lit=True)
    m = back[..., 3] > 0
    for img in (back, relit):
        e = np.abs(img[..., :3] - target[..., :3]).mean(2)[m]
        assert np.median(e) < 0.01, np.median(e)


def regions(face, layout):
    """Per texel masks of named regions (3D distance from the built-in face's landmarks)."""
    P = face.shape_points()
    lm = {n: P[face.landmarks[n].vertex] for n in face.landmarks}

    def near(names, radius):
        d = np.min([np.linalg.norm(P - lm[n], axis=1) for n in names], axis=0)
        return tx.vertex_texture(layout, face.triangles, (d < radius)[:, None].astype(float), SIZE)[..., 0] > 0.5
    chin = lm["center.chin.tip"]
    under = ((P[:, 1] < chin[1]) & (np.linalg.norm(P - chin, axis=1) < 30))[:, None].astype(float)
    return {"eye sockets": near(["left.eye.corner_inner", "right.eye.corner_inner", "left.eye.top", "right.eye.top"],
                                10.0),
            "nose sides": near(["left.nose.wing.outer", "right.nose.wing.outer"], 9.0),
            "under the chin": tx.vertex_texture(layout, face.triangles, under, SIZE)[..., 0] > 0.5}


def test_prt_delighting_removes_the_self_shadows_local_delighting_keeps(face, layout, truth, prt_model):
    target = PRTRenderer(face, prt_model).render(truth)
    ft = tx.bake(face, truth, target, layout, prt_model, tx.TextureOptions(size=SIZE))
    gt = true_texture(face, layout, truth)
    seen = ft.weight > 0.9
    e_prt = np.abs(ft.albedo_prt - gt).mean(2)
    e_loc = np.abs(ft.albedo_local - gt).mean(2)
    assert np.median(e_prt[seen]) < 3e-3
    # self-shadowed texels: PRT shading well below local shading
    shadow = tx.vertex_texture(layout, face.triangles, _shadowing(face, truth, prt_model)[:, None], SIZE)[..., 0]
    shadowed = seen & (shadow < 0.85)
    assert shadowed.sum() > 100
    assert e_prt[shadowed].mean() < 0.3 * e_loc[shadowed].mean(), (e_prt[shadowed].mean(), e_loc[shadowed].mean())
    report = {}
    for name, mask in regions(face, layout).items():
        m = mask & seen
        if m.sum() < 20:
            continue
        report[name] = (e_loc[m].mean(), e_prt[m].mean())
        assert e_prt[m].mean() < e_loc[m].mean(), (name, report[name])
    assert len(report) >= 2, report
    # the difference image shows where self-shadowing was divided out
    diff = ft.delighting_difference()
    assert diff[shadowed].mean() > 3 * diff[seen & (shadow > 0.98)].mean()


def _shadowing(face, params, tm):
    from momo_prt.core.render import shading_modes as inspect
    return inspect.vertex_shading(face, params, "SHADOWING", tm).mean(1)


def test_dark_and_unseen_texels_fall_back_to_the_model_albedo(face, layout, truth):
    L = np.zeros((9, 3))
    L[0], L[3] = [0.3, 0.3, 0.3], [0.9, 0.9, 0.9]          # strong light from +x: the far side is black
    params = truth.with_environment_map(SphericalHarmonicsLight(L))
    target = MoMoRenderer(face).render(params)
    ft = tx.bake(face, params, target, layout, options=tx.TextureOptions(size=SIZE))
    assert ft.dark_local.any() and ft.stats["dark_fraction_local"] > 0
    gt = true_texture(face, layout, params)
    assert np.all(np.isfinite(ft.albedo_local)) and ft.albedo_local.min() >= 0 and ft.albedo_local.max() <= 1
    np.testing.assert_allclose(ft.albedo_local[ft.dark_local], gt[ft.dark_local], atol=1e-9)


def test_bad_inputs_are_one_line_errors(face, layout, truth):
    target = MoMoRenderer(face).render(truth)
    with pytest.raises(tx.TextureError, match="photo is 100×100 but the fit is of a 256×256"):
        tx.bake(face, truth, target[:100, :100], layout)
    with pytest.raises(tx.TextureError, match="shape coefficients, the model 10: a fit of another model"):
        tx.bake(face, truth.with_momo(truth.momo.copy_with(shape=(0.0,) * 40)), target, layout)
    with pytest.raises(tx.TextureError, match="texture size must be"):
        tx.TextureOptions(size=0)
    with pytest.raises(tx.TextureError, match="UV layout of 3 vertices"):
        tx.bake(face, truth, target, layout[:3])
    with pytest.raises(tx.TextureError, match="directional light"):
        tx.bake(face, truth.with_environment_map(SphericalHarmonicsLight.empty()), target, layout)
    for e in (tx.TextureError("x"),):
        assert "\n" not in str(e)


def test_obj_and_glb_exports_carry_the_mesh_the_uvs_and_the_texture(face, layout, tmp_path):
    pts = face.shape_points()
    mtl = ax.write_obj(tmp_path / "face.obj", pts, face.triangles, layout, "texture_albedo.png")
    text = (tmp_path / "face.obj").read_text().splitlines()
    assert sum(l.startswith("v ") for l in text) == face.n_vertices
    assert sum(l.startswith("vt ") for l in text) == face.n_vertices
    assert sum(l.startswith("f ") for l in text) == face.n_triangles
    assert "map_Kd texture_albedo.png" in open(mtl).read()
    from momo_prt.core.files.png import png_bytes
    png = png_bytes(np.full((8, 8, 3), 0.5))
    ax.write_glb(tmp_path / "face.glb", pts, face.triangles, layout, png)
    doc = ax.read_glb_json(tmp_path / "face.glb")
    assert doc["accessors"][0]["count"] == face.n_vertices and doc["accessors"][3]["count"] == 3 * face.n_triangles
    assert doc["images"][0]["mimeType"] == "image/png"
    np.testing.assert_allclose(doc["accessors"][0]["max"], pts.max(0) * 0.001, rtol=1e-5)
    # the exported winding faces the front (+z), whatever the model's winding
    for tris in (face.triangles, face.triangles[:, ::-1]):
        T = ax.outward_triangles(pts, tris)
        a, b, c = pts[T[:, 0]], pts[T[:, 1]], pts[T[:, 2]]
        assert np.cross(b - a, c - a)[:, 2].sum() > 0


def test_several_photos_give_the_far_cheek_the_photos_albedo(face, layout, truth):
    """A face whose albedo has detail the model cannot represent (a stripe pattern), seen from
    yaw −0.6, 0 and +0.6 under three lights: from the frontal photo alone the far sides fall back
    to the model's plain albedo; blended from all three, each texel de-lit with its own photo's
    light, they carry the pattern — and where every photo sees the face the result matches the
    single photo's quality. One photo through bake_several is bake exactly."""
    import dataclasses
    P = face.shape_points()
    stripes = 1.0 + 0.25 * np.sign(np.sin(P[:, 1] / 4.0))          # 8 mm stripes the model's modes lack
    painted = dataclasses.replace(face, color=dataclasses.replace(
        face.color, mean=(face.color.mean.reshape(-1, 3) * stripes[:, None]).ravel()))
    gt = tx.vertex_texture(layout, face.triangles, painted.colors(truth.momo.color), SIZE)
    fits, photos = [], []
    for k, yaw in enumerate((-0.6, 0.0, 0.6)):
        L = np.array(truth.environment_map.array)
        L[1:4] *= (-1) ** k                                        # another light per photo
        p = truth.with_pose(truth.pose.with_rotation(yaw=yaw)).with_environment_map(SphericalHarmonicsLight(L))
        fits.append(p)
        photos.append(MoMoRenderer(painted).render(p))
    options = tx.TextureOptions(size=SIZE)
    one = tx.bake(face, fits[1], photos[1], layout, options=options)
    same = tx.bake_several(face, fits[1:2], photos[1:2], layout, options=options)
    np.testing.assert_array_equal(one.albedo_local, same.albedo_local)
    three = tx.bake_several(face, fits, photos, layout, options=options)
    assert three.stats["photos"] == 3 and three.weight.mean() > one.weight.mean() + 0.1
    far = one.covered & (one.weight == 0) & (three.weight > 0.9)     # only the side photos see it
    assert far.sum() > 0.05 * one.covered.sum()
    err_one = np.abs(one.albedo_local - gt).max(2)[far]
    err_three = np.abs(three.albedo_local - gt).max(2)[far]
    print("far side: one photo", np.median(err_one), "three", np.median(err_three))
    assert np.median(err_three) < 0.25 * np.median(err_one)
    seen = one.weight > 0.9
    assert np.median(np.abs(three.albedo_local - gt).max(2)[seen]) < 0.01
    with pytest.raises(tx.TextureError, match="fit 2 has another face than fit 1"):
        tx.bake_several(face, [fits[0], fits[1].with_momo(fits[1].momo.copy_with(shape=(1.0,)))], photos[:2], layout)


def test_an_occluder_the_segmentation_marks_stays_out_of_the_texture(face, layout, truth):
    """Dark strands painted over the forehead: without a segmentation the de-lit texture takes
    them in; with one that marks them (P(face) 0 there) those texels are the model's albedo and
    the rest of the face is as before."""
    from momo_prt.core.experiments.occluders import hair_strands
    target = MoMoRenderer(face).render(truth)
    lms = {lm.name: lm.point[:2] for lm in MoMoRenderer(face).render_landmarks(truth)}
    painted = hair_strands(target, lms)
    covered = np.abs(painted - target)[..., :3].sum(2) > 1e-3
    options = tx.TextureOptions(size=SIZE)
    plain = tx.bake(face, truth, painted, layout, options=options)
    masked = tx.bake(face, truth, painted, layout, options=options, face_probability=np.where(covered, 0.0, 1.0))
    gt = true_texture(face, layout, truth)
    hair = plain.covered & (np.abs(plain.albedo_local - gt).max(2) > 0.1) & (plain.weight > 0.5)
    assert hair.sum() > 50                      # the strands are in the plain texture
    assert np.abs(masked.albedo_local - gt)[hair].max(1).mean() < 0.25 * np.abs(plain.albedo_local - gt)[hair].max(1).mean()
    clean = masked.covered & (masked.weight > 0.9)
    assert np.median(np.abs(masked.albedo_local - gt).max(2)[clean]) < 2e-3
    assert 0.0 < masked.stats["occluded_fraction"] < 0.2
    with pytest.raises(tx.TextureError, match="segmentation 1"):
        tx.bake(face, truth, painted, layout, options=options, face_probability=np.ones((5, 5)))


def test_a_segmentation_of_a_crop_is_mapped_onto_the_whole_photo():
    """A fitting image's P(face) through the crop's map (photo = x0 + j/s): each photo pixel gets
    the crop's value at its place; outside the crop 1; without a crop the sizes must agree."""
    from momo_prt.core.fitting.problem.segmentation import photo_face_probability
    p = np.zeros((10, 10))
    p[:, 5:] = 1.0
    crop = {"x0": 20.0, "y0": 30.0, "scale": 0.5}
    out = photo_face_probability(p, crop, 80, 70)
    assert out.shape == (70, 80)
    assert out[0, 0] == 1.0 and out[69, 79] == 1.0          # outside the crop
    assert out[35, 22] == 0.0 and out[35, 38] == 1.0        # crop columns 1 and 9
    assert out[35, 29] == pytest.approx(0.5)                # crop column 4.5: halfway
    np.testing.assert_array_equal(photo_face_probability(p, None, 10, 10), p)
    with pytest.raises(ValueError, match="without the fit's crop"):
        photo_face_probability(p, None, 20, 10)


def test_a_specular_highlight_stays_out_of_the_delit_texture(face, layout, truth):
    """A white highlight added on the cheek (up to +0.45 in every channel): with the highlight
    detection on (the default) its texels are the model's albedo — the truth here — instead of a
    white streak; detection off, the streak is in the texture; the rest of the face is untouched."""
    r = MoMoRenderer(face)
    target = r.render(truth)
    lms = {lm.name: lm.point[:2] for lm in r.render_landmarks(truth)}
    cx, cy = (np.asarray(lms["right.eye.corner_outer"]) + np.asarray(lms["right.lips.corner"])) / 2
    y, x = np.mgrid[0:target.shape[0], 0:target.shape[1]]
    spot = 0.45 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * 6.0 ** 2))
    shiny = target.copy()
    shiny[..., :3] = np.clip(target[..., :3] + spot[..., None] * (target[..., 3:] > 0), 0, 1)
    gt = true_texture(face, layout, truth)
    on = tx.bake(face, truth, shiny, layout, options=tx.TextureOptions(size=SIZE))
    off = tx.bake(face, truth, shiny, layout, options=tx.TextureOptions(size=SIZE, highlight=None))
    streak = off.covered & (np.abs(off.albedo_local - gt).max(2) > 0.2)
    assert streak.sum() > 30
    assert np.abs(on.albedo_local - gt)[streak].max(1).mean() < 0.3 * np.abs(off.albedo_local - gt)[streak].max(1).mean()
    assert on.stats["highlight_fraction"] > 0 and off.stats["highlight_fraction"] == 0
    plain = tx.bake(face, truth, target, layout, options=tx.TextureOptions(size=SIZE))
    assert plain.stats["highlight_fraction"] == 0                  # a diffuse photo has none
    np.testing.assert_allclose(plain.albedo_local, tx.bake(face, truth, target, layout, options=tx.TextureOptions(
        size=SIZE, highlight=None)).albedo_local)
