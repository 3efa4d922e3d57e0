"""Uncertainty through cli.py fit: posterior samples, --chains, the uncertainty files."""
import json

import numpy as np
import pytest

from momo_prt.blender.images import read_image, write_png
from momo_prt.core.uncertainty import posterior as un
from momo_prt.core.fitting.problem.options import SAMPLE_EFFECTIVE_PIXELS
from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.render.params import ImageSize, MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.files.params_io import read_rps, write_rps
from momo_prt.core.render.renderer import MoMoRenderer

SMALL = ["--iterations", "150", "--landmark-iterations", "50", "--shape-components", "6", "--color-components", "6",
         "--expression-components", "0", "--samples", "12", "--sample-every", "5", "--sample-burn-in", "40",
         "--mode-finder-iterations", "8"]         # the samples are tested here, not the search


@pytest.fixture(scope="module")
def target(synthetic_low, tmp_path_factory):
    d = tmp_path_factory.mktemp("uncertainty_target")
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = RenderParameter.default_square().with_image_size(ImageSize(96, 96)).with_pose(
        Pose(1.0, (10, -5, -1000), yaw=0.4)).with_environment_map(SphericalHarmonicsLight(L)).with_momo(
        MoMoInstance(tuple(np.random.default_rng(0).normal(0, 1, 6)), tuple(np.random.default_rng(1).normal(0, 1, 6))))
    r = MoMoRenderer(read_model(synthetic_low["face"]).truncate(6, 6, 0).neutral())
    img = r.render(truth)
    img[..., 3] = 1.0
    write_png(d / "t.png", img)
    write_tlms(d / "t.tlms", r.render_landmarks(truth))
    write_rps(d / "gt.rps", truth)
    return d


def _fit(cli, synthetic_low, target, out, *extra):
    r = cli("fit", synthetic_low["face"], "--image", target / "t.png", "--landmarks", target / "t.tlms",
            "--out", out, *SMALL, *extra)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_two_chains_equal_two_single_runs_with_the_derived_seeds(cli, synthetic_low, target, tmp_path):
    res = _fit(cli, synthetic_low, target, tmp_path / "two", "--seed", "5", "--chains", "2",
               "--ground-truth", target / "gt.rps")
    _fit(cli, synthetic_low, target, tmp_path / "a", "--seed", "5")
    _fit(cli, synthetic_low, target, tmp_path / "b", "--seed", "6")
    two, a, b = (un.read_samples(tmp_path / d / "samples.h5") for d in ("two", "a", "b"))
    assert list(two["chain"]) == [0] * 12 + [1] * 12
    for key in ("shape", "color", "pose", "light", "logImage"):
        np.testing.assert_array_equal(two[key], np.concatenate([a[key], b[key]]), err_msg=key)
    assert two["params"] == a["params"] + b["params"]
    assert list(two["attrs"]["seeds"]) == [5, 6] and two["attrs"]["chains"] == 2
    # the files
    u = json.loads((tmp_path / "two" / "uncertainty.json").read_text())
    assert u["samples"] == 24 and u["chains"] == 2 and u["seeds"] == [5, 6]
    assert u["temperature"] == pytest.approx(96 * 96 / SAMPLE_EFFECTIVE_PIXELS)
    assert set(u["rhat"]) >= {"yaw", "shape_1", "light_00"} and "calibration" in u
    assert res["uncertainty"]["samples"] == 24
    png = read_image(tmp_path / "two" / "uncertainty.png")
    assert png.shape[1] > 3 * 96 and png.shape[0] > 2 * 96        # two rows: the fitted view, the other side
    assert u["rows"][0] == "at the fitted pose" and u["rows"][1].startswith("turned to yaw")
    mean = read_rps(tmp_path / "two" / "posterior_mean.rps")
    np.testing.assert_allclose(mean.momo.shape, np.mean(two["shape"], 0), atol=1e-9)
    # … rendered beside the best: the same size as fit.png, a face on it, not the best's image
    mean_png, fit_png = read_image(tmp_path / "two" / "posterior_mean.png"), read_image(tmp_path / "two" / "fit.png")
    assert mean_png.shape == fit_png.shape and (mean_png[..., 3] > 0).mean() > 0.1
    assert np.abs(mean_png - fit_png).max() > 0
    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["samples"] == 24 and summary["iterations_done"] == 150
    # the samples are of the whole photo, as fit.rps
    assert two["params"][0].image_size == read_rps(tmp_path / "two" / "fit.rps").image_size


def test_chains_need_samples(cli, synthetic_low, target, tmp_path):
    r = cli("fit", synthetic_low["face"], "--image", target / "t.png", "--landmarks", target / "t.tlms",
            "--out", tmp_path / "o", "--iterations", "10", "--chains", "2")
    assert r.returncode == 1 and "--chains needs --samples" in r.stderr and r.stderr.count("\n") == 1
