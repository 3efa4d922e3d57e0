"""The bad-input table through the real command line (issue: outputs as one set): each case
exits with status 1 (2 for a bad argument, with usage), ends in one ``error:`` line naming the
file or field, and writes nothing."""
from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest


@pytest.fixture(scope="module")
def photo_inputs(synthetic_low, tmp_path_factory):
    from momo_prt.blender.images import write_png
    from momo_prt.core.files.landmarks import write_tlms
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.files.params_io import to_json, write_rps
    from momo_prt.core.synthetic import photo_target
    from PIL import Image
    d = tmp_path_factory.mktemp("bad_inputs")
    img, lms, truth = photo_target(read_model(synthetic_low["face"]), 96, 5)
    write_png(d / "photo.png", img)
    write_tlms(d / "photo.tlms", lms)
    write_rps(d / "fit.rps", truth)
    far = to_json(truth)
    far["camera"]["focalLength"] = 1e300
    (d / "far.rps").write_text(json.dumps(far))
    near = to_json(truth)
    near["camera"]["near"] = 0
    (d / "near.rps").write_text(json.dumps(near))
    buf = io.BytesIO()
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (96, 96, 3), np.uint8)).save(buf, "JPEG")
    (d / "cut.jpg").write_bytes(buf.getvalue()[:buf.tell() // 2])
    (d / "cut_eoi.jpg").write_bytes(buf.getvalue()[:buf.tell() // 2] + b"\xff\xd9")    # cut, then an end marker
    write_png(d / "tiny.png", img[40:41, 40:41])
    write_tlms(d / "tiny.tlms", [type(lms[0])(lm.name, (0.5, 0.5), True) for lm in lms[:5]])
    return d


def _cases(face, d):
    fit = ["fit", face, "--landmarks", d / "photo.tlms", "--iterations", "5"]
    return [
        (fit + ["--image", d / "bomb.png"], 1, "bomb.png: image of 20000×20000 = 400,000,000 pixels is above the limit"),
        (fit + ["--image", d / "cut.jpg"], 1, "cut.jpg: JPEG file is truncated"),
        (fit + ["--image", d / "cut_eoi.jpg"], 1, "cut_eoi.jpg: the JPEG's image data ends early"),
        (fit + ["--image", d], 1, "is a folder, not an image file"),
        (["fit", face, "--image", d / "tiny.png", "--landmarks", d / "tiny.tlms", "--iterations", "5"], 1,
         "tiny.png: 1×1 pixels; a fit needs at least 16×16"),
        (fit + ["--image", d / "photo.png", "--pixel-sdev", "nan"], 1, "pixel_sdev = nan is not a finite number"),
        (fit + ["--image", d / "photo.png", "--lm-sdev", "inf"], 1, "lm_sdev = inf is not a finite number"),
        (["render", face, "--params", d / "far.rps", "--size", "64x64"], 1, "far.rps: camera.focalLength"),
        (["render", face, "--params", d / "near.rps"], 1, "near.rps: camera.near: must be > 0"),
        (["render", face, "--params", d / "fit.rps", "--size", "99999x99999"], 2, "above the limit of 100,000,000"),
        (["instance", face, "--shape", "nan,1"], 2, "expected finite numbers, got 'nan,1'"),
        (["landmarks", "detect", d / "photo.png", "--face", "-1"], 1, "--face must be 0 or more"),
        (["texture", face, "--fit", d / "far.rps", "--image", d / "photo.png"], 1, "far.rps: camera.focalLength"),
    ]


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
def test_bad_inputs_end_in_one_line_naming_the_file_or_field_and_write_nothing(cli, synthetic_low, photo_inputs,
                                                                              png_bomb):
    png_bomb(photo_inputs / "bomb.png", 20000, 20000)
    for args, status, message in _cases(synthetic_low["face"], photo_inputs):
        out = photo_inputs / "out"
        r = cli(*args, "--out", out)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == status, (args, r.stderr)
        assert message in lines[-1] and (status == 2 or lines[-1].startswith("error: ")), (args, r.stderr)
        assert status == 2 or len(lines) == 1, (args, r.stderr)
        assert not os.path.exists(out) and not [f for f in os.listdir(photo_inputs) if f.startswith(".out")], args


def test_several_photos_name_the_photo_whose_input_is_bad(cli, synthetic_low, photo_inputs):
    """An empty TLMS for the second of two photos: one line naming photo 2, nothing written."""
    (photo_inputs / "empty.tlms").write_text("")
    out = photo_inputs / "two"
    r = cli("fit", synthetic_low["face"], "--image", photo_inputs / "photo.png", "--landmarks",
            photo_inputs / "photo.tlms", "--image", photo_inputs / "photo.png", "--landmarks",
            photo_inputs / "empty.tlms", "--out", out, "--iterations", "5")
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 1 and lines[-1].startswith("error: photo 2"), r.stderr
    assert not out.exists()
