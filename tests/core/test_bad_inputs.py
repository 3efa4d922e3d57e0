"""Bad input named in one line (issue: outputs as one set, bad input): non-finite options and
numbers, render parameters with bad numbers or deep JSON, landmark names given twice, a landmark
far outside the photo."""
from __future__ import annotations

import json

import numpy as np
import pytest


def test_non_finite_numbers_are_refused_with_their_name():
    import argparse
    from momo_prt.commands.common import floats
    from momo_prt.core.errors import MomoError
    from momo_prt.core.fitting.problem.options import from_values
    with pytest.raises(MomoError, match="fit option pixel_sdev = nan is not a finite number"):
        from_values({"pixel_sdev": float("nan")})
    with pytest.raises(MomoError, match="lm_sdev = inf is not a finite number"):
        from_values({"lm_sdev": float("inf")})
    with pytest.raises(argparse.ArgumentTypeError, match="expected finite numbers, got 'nan,1'"):
        floats("nan,1")


def test_render_parameters_with_bad_numbers_name_the_field(tmp_path):
    import copy
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps, to_json
    from momo_prt.core.render.params import RenderParameter
    good = to_json(RenderParameter.default_square())
    for edit, field in ((lambda d: d["camera"].__setitem__("near", 0), "camera.near: must be > 0"),
                        (lambda d: d["pose"].__setitem__("roll", float("nan")), "pose.roll"),
                        (lambda d: d["camera"].__setitem__("focalLength", float("inf")), "camera.focalLength")):
        d = copy.deepcopy(good)
        edit(d)
        path = tmp_path / "p.rps"
        path.write_text(json.dumps(d))                   # json writes NaN / Infinity tokens, as a hand edit might
        with pytest.raises(MomoError, match=field):
            read_rps(path)
    (tmp_path / "deep.rps").write_text("[" * 100000 + "]" * 100000)
    with pytest.raises(MomoError, match="deep.rps: JSON nested too deeply"):
        read_rps(tmp_path / "deep.rps")


def test_landmarks_duplicates_and_an_outlier_outside_the_photo(fake_ao):
    import numpy as np
    from momo_prt.core.errors import LandmarkFileError, MomoError
    from momo_prt.core.files.landmarks import TLMSLandmark, parse_tlms
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.synthetic import photo_target, synthesize
    with pytest.raises(LandmarkFileError, match=r"a.tlms:3: landmark 'x' is given twice \(first on line 1\)"):
        parse_tlms("x 1 1 2\ny 1 3 4\nx 1 5 6\n", 2, "a.tlms")
    model = synthesize("low", 0, fake_ao).face
    img, lms, truth = photo_target(model, 160, 5)
    big = np.zeros((800, 800, 4))
    big[:160, :160] = img                              # a photo larger than the fitting size: cropped
    bad = [TLMSLandmark(lms[0].name, (-3000.0, 10.0), True)] + list(lms[1:])
    setup = FitSetup(model, big, bad, FitOptions(fit_size=128))
    names, _, notes = setup.landmark_data
    assert lms[0].name not in names and len(names) == len(lms) - 1          # the outlier skipped …
    assert any("outside the image" in n and lms[0].name in n for n in notes)
    assert setup.crop.scale > 0.2                       # … and the crop is still around the face
    few = [TLMSLandmark(l.name, (-3000.0, 5.0), True) for l in lms[:-2]] + list(lms[-2:])
    with pytest.raises(MomoError, match="only 2 usable target landmarks .*; .* outside the image were skipped"):
        FitSetup(model, img, few, FitOptions()).landmark_data


def test_photos_are_checked_before_decoding_size_limit_truncation_folders(tmp_path, monkeypatch, png_bomb):
    import io
    import numpy as np
    from PIL import Image
    from momo_prt.core.files.image_header import ImageFileError, check_image_file
    from momo_prt.core.files.png import png_bytes
    bomb = png_bomb(tmp_path / "bomb.png", 20000, 20000)
    assert bomb.stat().st_size < 200                      # 40 bytes that would decode into 1.6 GB
    with pytest.raises(ImageFileError, match=r"bomb.png: image of 20000×20000 = 400,000,000 pixels is above the "
                                             r"limit of 100,000,000 \(MOMO_PRT_MAX_IMAGE_PIXELS\)"):
        check_image_file(bomb)
    png = tmp_path / "ok.png"
    png.write_bytes(png_bytes(np.full((16, 24, 3), 0.5)))
    assert check_image_file(png) == (24, 16)
    (tmp_path / "cut.png").write_bytes(png.read_bytes()[:-12])
    with pytest.raises(ImageFileError, match="cut.png: PNG file is truncated"):
        check_image_file(tmp_path / "cut.png")
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 80, 3), np.uint8)).save(buf, "JPEG")
    jpeg = buf.getvalue()
    (tmp_path / "ok.jpg").write_bytes(jpeg + b"trailing data some cameras append")
    assert check_image_file(tmp_path / "ok.jpg") == (80, 64)
    (tmp_path / "cut.jpg").write_bytes(jpeg[:len(jpeg) * 2 // 3])
    with pytest.raises(ImageFileError, match="cut.jpg: JPEG file is truncated"):
        check_image_file(tmp_path / "cut.jpg")
    with pytest.raises(ImageFileError, match="is a folder, not an image file"):
        check_image_file(tmp_path)
    monkeypatch.setenv("MOMO_PRT_MAX_IMAGE_PIXELS", "100")
    with pytest.raises(ImageFileError, match="ok.png: image of 24×16 = 384 pixels is above the limit of 100"):
        check_image_file(png)
    monkeypatch.setenv("MOMO_PRT_MAX_IMAGE_PIXELS", "lots")
    with pytest.raises(ImageFileError, match="MOMO_PRT_MAX_IMAGE_PIXELS = 'lots': expected a positive whole number"):
        check_image_file(png)


def test_a_field_of_view_beyond_any_camera_is_named(tmp_path):
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps, to_json
    from momo_prt.core.render.params import RenderParameter
    for focal in (1e14, 1e-30):          # (1e300: beyond any render parameter, test below)
        d = to_json(RenderParameter.default_square())
        d["camera"]["focalLength"] = focal
        (tmp_path / "p.rps").write_text(json.dumps(d))
        with pytest.raises(MomoError, match=r"p.rps: camera.focalLength: .* field of view outside"):
            read_rps(tmp_path / "p.rps")


def test_a_model_named_with_a_hash_is_that_file_and_a_symlinked_output_stays_a_link(fake_ao, tmp_path):
    import os
    from momo_prt.core.errors import ModelFileError
    from momo_prt.core.files.atomic import atomic_write_text
    from momo_prt.core.files.model_io import read_model, split_uri, write_model
    from momo_prt.core.synthetic import synthesize
    weird = tmp_path / "we#ird.h5"
    write_model(synthesize("low", 0, fake_ao).face, weird)
    assert read_model(weird).n_vertices > 0 and split_uri(str(weird)) == (str(weird), "/")
    assert split_uri(f"{weird}#/") == (str(weird), "/")
    with pytest.raises(ModelFileError, match=r"no#pe.h5: file not found"):
        read_model(tmp_path / "no#pe.h5")
    (tmp_path / "real.txt").write_text("old")
    os.symlink(tmp_path / "real.txt", tmp_path / "link.txt")
    atomic_write_text(tmp_path / "link.txt", "new")
    assert os.path.islink(tmp_path / "link.txt") and (tmp_path / "real.txt").read_text() == "new"


def test_a_landmark_no_pose_explains_is_dropped_with_a_note_naming_it(fake_ao):
    """A landmark moved onto another feature, inside the photo: no pose of the model explains it;
    it is dropped with a note before the fit, its crop and pose initialisation. Landmarks of
    faces far from the mean (2σ shapes, 2σ expressions, yaw up to ±0.8) are all kept."""
    import numpy as np
    from momo_prt.core.files.landmarks import TLMSLandmark
    from momo_prt.core.fitting.problem.landmark_outliers import drop_inconsistent
    from momo_prt.core.fitting.problem.options import FitOptions
    from momo_prt.core.fitting.problem.setup import FitSetup
    from momo_prt.core.synthetic import photo_target, synthesize
    from momo_prt.core.render.renderer import MoMoRenderer
    model = synthesize("low", 0, fake_ao).face
    img, lms, truth = photo_target(model, 160, 5)
    renderer = MoMoRenderer(model)
    for seed in range(12):
        rng = np.random.default_rng(seed)
        p = truth.with_pose(truth.pose.with_rotation(yaw=rng.uniform(-0.8, 0.8), pitch=rng.normal(0, 0.2))).with_momo(
            truth.momo.copy_with(shape=tuple(rng.normal(0, 2, 20)),
                                 expression=tuple(rng.normal(0, 2, model.expression.rank))))
        visible = [lm for lm in renderer.render_landmarks(p, occlusion=True) if lm.visible]
        assert drop_inconsistent(model, visible)[1] is None, seed
    nose = next(i for i, lm in enumerate(lms) if lm.name == "center.nose.tip")
    eye = next(lm for lm in lms if "eye" in lm.name)
    moved = list(lms)
    moved[nose] = TLMSLandmark("center.nose.tip", eye.point, True)
    setup = FitSetup(model, img, moved, FitOptions())
    names, _, notes = setup.landmark_data
    assert "center.nose.tip" not in names and len(names) == len(lms) - 1
    assert notes[0].startswith("1 target landmark inconsistent with the others under any pose was skipped: "
                               "center.nose.tip (")


def test_an_rps_number_of_thousands_of_digits_is_one_line_naming_the_file(tmp_path):
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps
    path = tmp_path / "long.rps"
    path.write_text('{"version": "V4.0", "pose": {"scaling": ' + "9" * 5000 + "}}")
    with pytest.raises(MomoError, match=r"long.rps: a number cannot be read \(Exceeds the limit \(4300 digits\)"):
        read_rps(path)


def test_a_mat_file_without_triangles_is_one_line_naming_the_field(tmp_path):
    from scipy.io import savemat
    from momo_prt.core.convert import convert
    from momo_prt.core.errors import MomoError
    rng = np.random.default_rng(0)
    n3 = 30
    path = tmp_path / "notri.mat"
    savemat(path, {"shapeMU": rng.normal(size=(n3, 1)), "shapePC": np.linalg.qr(rng.normal(size=(n3, 2)))[0],
                   "shapeEV": np.ones((2, 1)), "texMU": np.full((n3, 1), 100.0),
                   "texPC": np.linalg.qr(rng.normal(size=(n3, 2)))[0], "texEV": np.ones((2, 1)),
                   "tl": np.zeros((0, 3))})
    with pytest.raises(MomoError, match=r"notri.mat: tl: holds no triangles"):
        convert(path)


@pytest.mark.parametrize("field, where", [("scaling", "pose.scaling"), ("translation", "pose.translation"),
                                          ("shape", "momo.shape")])
def test_rps_numbers_beyond_any_render_parameter_are_named(tmp_path, field, where):
    """1e308 as the pose's scaling, a translation or a shape coefficient: one line naming the field
    (was: a least-squares error about residuals, or a blank render with numpy's overflow note)."""
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps, to_json
    from momo_prt.core.render.params import MoMoInstance, RenderParameter
    doc = to_json(RenderParameter.default_square().with_momo(MoMoInstance((0.5, 0.1), (0.0,))))
    if field == "scaling":
        doc["pose"]["scaling"] = 1e308
    elif field == "translation":
        doc["pose"]["translation"] = [0.0, 1e308, -1000.0]
    else:
        doc["momo"]["shape"] = [1e308, 0.0]
    path = tmp_path / "big.rps"
    path.write_text(json.dumps(doc))
    with pytest.raises(MomoError, match=rf"big.rps: {where}.*beyond any render parameter"):
        read_rps(path)


@pytest.mark.parametrize("value", [-1e308, float("nan"), 1e16])
def test_an_rps_light_coefficient_beyond_any_light_is_refused_naming_it(tmp_path, value):
    """A light's SH coefficient of 1e308 (the CLI fuzz found it: the texture's weights came out
    NaN after the earlier result had been moved aside), NaN or 1e16: one error naming the field
    and the coefficient's index."""
    import json
    from momo_prt.core.errors import MomoError
    from momo_prt.core.files.params_io import read_rps, to_json
    from momo_prt.core.render.params import RenderParameter
    doc = to_json(RenderParameter.default_square())
    doc["environmentMap"]["coefficients"][1][0] = value
    path = tmp_path / "light.rps"
    path.write_text(json.dumps(doc))
    with pytest.raises(MomoError, match=r"light.rps: environmentMap.coefficients\[1\]: expected finite numbers"):
        read_rps(path)
