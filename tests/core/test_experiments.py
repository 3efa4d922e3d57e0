"""The experiments: metrics, Wilcoxon, target selection, a tiny end-to-end run and resume."""
import json
import os
import math

import numpy as np
import pytest

from momo_prt.core.prt import transfer as tr
from momo_prt.core.experiments import quantitative as q
from momo_prt.core.experiments.report import write_report
from momo_prt.core.fitting.problem.metrics import avg_image_error, ground_truth_errors, illumination_error
from momo_prt.core.render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight
from momo_prt.core.render.renderer import MoMoRenderer
from momo_prt.core.synthetic import synthesize
from momo_prt.core.prt.transfer_model import build


@pytest.fixture(scope="module")
def pair(fake_ao):
    s = synthesize("low", 0, fake_ao)
    tm = build(s.deluminated, 3, 6, lambda p, t, n: tr.unoccluded_transfer(n, 3) * 0.9, backend="analytic")
    return s.face, s.deluminated, tm


def test_metric_functions_on_known_perturbations(pair):
    face = pair[0]
    a = np.zeros((4, 4, 4))
    a[1:3, 1:3] = [0.5, 0.5, 0.5, 1.0]
    b = a.copy()
    b[..., :3] += [0.3, 0.0, 0.4]                     # a distance of exactly 0.5 on every face pixel
    assert avg_image_error(a, b) == pytest.approx(0.5)
    assert illumination_error([[1, 2, 3]], [[1, 2, 3], [0, 0, 2]]) == pytest.approx(2.0)
    r = MoMoRenderer(face.truncate(5, 5))
    p = RenderParameter.default_square().with_momo(MoMoInstance((0.0,) * 5, (0.0,) * 5))
    moved = p.with_pose(Pose(1.0, (3.0, 4.0, -1000.0)))
    e = ground_truth_errors(r, moved, p, r.render(p))
    assert e["PositionError"] == pytest.approx(5.0) and e["avgShapeError"] == 0.0 and e["IlluminationError"] == 0.0
    c = np.zeros(5)
    c[0] = 1.0
    e = ground_truth_errors(r, p.with_momo(MoMoInstance(tuple(c))), p, r.render(p))
    d = np.linalg.norm(face.shape_points(c) - face.shape_points(), axis=1).mean()
    assert e["avgShapeError"] == pytest.approx(d)


def test_wilcoxon_against_known_exact_values():
    p, method = q.wilcoxon([1.0, 2, 3, 4, 5], [0.0, 0, 0, 0, 0])
    assert method == "exact" and p == pytest.approx(2 / 32)
    p, _ = q.wilcoxon(np.arange(8) + 1.5, np.zeros(8))
    assert p == pytest.approx(2 / 256)
    p, method = q.wilcoxon([1.0, 2, 2, 4], [0.0, 0, 0, 0])     # ties → normal approximation
    assert method == "approx" and 0 < p < 1
    assert q.wilcoxon([1.0, 2], [1.0, 2])[0] == 1.0


def test_target_selection_picks_the_maximum(pair):
    face, delum, tm = pair
    setup = q.Setup(face, delum, tm, q.QuantitativeSettings(n_shape=5, n_color=5))
    d_face, d_light, params, im, idl = q.select_target(setup, np.random.default_rng(3), 6)
    rng = np.random.default_rng(3)
    init = q.default_init(128)
    ambient = init.with_environment_map(SphericalHarmonicsLight.ambient_white())
    diffs = [setup.difference(ambient, *q._instances(setup, rng)) for _ in range(6)]
    assert d_face == pytest.approx(max(diffs))
    lights = [setup.difference(init.with_environment_map(SphericalHarmonicsLight(np.repeat(rng.standard_normal(9)[:, None], 3, 1))), im, idl)
              for _ in range(6)]
    assert d_light == pytest.approx(max(lights))
    L = params.environment_map.array
    np.testing.assert_array_equal(L[:, 0], L[:, 1])      # grey light


def test_tiny_quantitative_run_report_and_resume(pair, tmp_path, monkeypatch):
    face, delum, tm = pair
    settings = q.QuantitativeSettings(targets=2, candidates=3, iterations=20, n_shape=5, n_color=5)
    results = q.run(face, delum, tm, settings, tmp_path)
    summary = q.summarize(results)
    setup = q.Setup(face, delum, tm, settings)
    from dataclasses import asdict
    write_report(setup, results, summary, asdict(settings), 1.0, tmp_path)
    for f in ("report.md", "report.html", "metrics.csv", "summary.json", "images/boxplots.png",
              "images/target_000.png", "images/target_001.png"):
        assert (tmp_path / f).exists(), f
    lines = (tmp_path / "metrics.csv").read_text().splitlines()
    assert lines[0] == "target,method,IlluminationError,avgShapeError,avgTextureError,avgImageError,PositionError"
    assert len(lines) == 5
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert set(doc["summary"]) == set(q.METRICS) and doc["summary"]["avgImageError"]["n"] == 2
    md = (tmp_path / "report.md").read_text()
    assert "| avgTextureError |" in md and "metric / P value" in md and "<table>" in (tmp_path / "report.html").read_text()
    # resume: nothing is fitted again
    calls = []
    monkeypatch.setattr(q, "run_target", lambda *a, **k: calls.append(1))
    again = q.run(face, delum, tm, settings, tmp_path)
    assert calls == [] and [r["metrics_prt"] for r in again] == [r["metrics_prt"] for r in results]
    # other settings: the cache is not reused
    with pytest.raises(TypeError):
        q.run(face, delum, tm, q.QuantitativeSettings(targets=1, candidates=3, iterations=21, n_shape=5,
                                                      n_color=5), tmp_path)
    assert calls == [1]
    assert math.isfinite(summary["avgShapeError"]["prt_mean"])
    # the other settings' run removed the cached targets of these (its folder holds its own run only)
    monkeypatch.setattr(q, "run_target", lambda setup, i, out: calls.append(i) or dict(results[i]))
    q.run(face, delum, tm, settings, tmp_path)
    assert calls == [1, 0, 1]
    # a damaged cache entry is run again; what does not belong to this run is removed
    targets = tmp_path / "targets"
    (targets / "target_001.json").write_text('{"trunc')
    (targets / ".target_000.json.ab12.tmp").write_text("half")
    (targets / "target_007.json").write_text("{}")
    (targets / "target_007").mkdir()
    q.run(face, delum, tm, settings, tmp_path)
    assert calls == [1, 0, 1, 1] and sorted(os.listdir(targets)) == ["target_000.json", "target_001.json"]


def test_qualitative_report(pair, tmp_path):
    from momo_prt.core.experiments import qualitative
    face, delum, tm = pair
    r = MoMoRenderer(face.truncate(5, 5))
    p = RenderParameter.default_square().with_image_size(__import__("momo_prt.core.render.params", fromlist=["x"]).ImageSize(96, 96))
    target = r.render(p)
    target[..., 3] = 1.0
    summary = qualitative.run(face, delum, tm, target, r.render_landmarks(p), tmp_path, iterations=10)
    assert set(summary["fits"]) == {"prt", "local"}
    for f in ("report.md", "report.html", "summary.json", "images/comparison.png"):
        assert (tmp_path / f).exists()
    from PIL import Image
    assert Image.open(tmp_path / "images/comparison.png").size == (7 * 96, 96)


def test_qualitative_compares_a_second_model_side_by_side(pair, tmp_path):
    """--compare-model: a second model's two fits, its panels, both errors in one table and both
    shapes (clay, two views, one row per model) — here the same face under another name, whose
    fits must then equal the first's."""
    from momo_prt.core.experiments import qualitative
    from momo_prt.core.render.params import ImageSize
    face, delum, tm = pair
    r = MoMoRenderer(face.truncate(5, 5))
    p = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    target = r.render(p)
    target[..., 3] = 1.0
    summary = qualitative.run(face, delum, tm, target, r.render_landmarks(p), tmp_path, iterations=10,
                              compare=qualitative.ModelSet("second face", face, delum, tm))
    c = summary["compare"]
    assert c["name"] == "second face" and set(c["fits"]) == {"prt", "local"}
    for k in ("prt", "local"):
        assert c["fits"][k]["avgImageError"] == summary["fits"][k]["avgImageError"]
        assert (tmp_path / "compare" / "second_face" / "fits" / k / "fit.rps").is_file()
    md = (tmp_path / "report.md").read_text()
    assert "## The same photo with second face" in md and "images/comparison_second_face.png" in md
    from PIL import Image
    assert Image.open(tmp_path / "images/shapes.png").size == (2 * 64, 2 * 64)
    assert Image.open(tmp_path / "images/comparison_second_face.png").size == (7 * 64, 64)


@pytest.mark.slow
def test_qualitative_with_samples_writes_each_fits_uncertainty(pair, tmp_path):
    from momo_prt.core.experiments import qualitative
    from momo_prt.core.render.params import ImageSize
    face, delum, tm = pair
    r = MoMoRenderer(face.truncate(5, 5))
    p = RenderParameter.default_square().with_image_size(ImageSize(64, 64))
    target = r.render(p)
    target[..., 3] = 1.0
    summary = qualitative.run(face, delum, tm, target, r.render_landmarks(p), tmp_path, iterations=10, samples=4)
    md = (tmp_path / "report.md").read_text()
    for name in ("prt", "local"):
        u = json.loads((tmp_path / "fits" / name / "uncertainty.json").read_text())
        assert u["samples"] == 4 and summary["uncertainty"][name]["position_std"] == u["position_std"]
        assert (tmp_path / "fits" / name / "uncertainty.png").exists()
        assert f"fits/{name}/uncertainty.png" in md


def test_p_values_below_a_thousandth_are_not_printed_as_zero():
    from momo_prt.core.experiments.quantitative import format_p
    assert format_p(0.0004) == "< 0.001" and format_p(0.0) == "< 0.001"
    assert format_p(0.001) == "0.001" and format_p(0.0312) == "0.031" and format_p(float("nan")) == "n/a"


def test_core_png_writer_round_trips_through_pillow(tmp_path):
    """core.files.png (no Pillow at run time) writes what Pillow reads back byte for byte."""
    from PIL import Image
    from momo_prt.core.files.png import write_png
    rng = np.random.default_rng(0)
    for c in (3, 4):
        img = rng.uniform(-0.2, 1.2, (7, 11, c))
        write_png(tmp_path / f"x{c}.png", img)
        back = np.asarray(Image.open(tmp_path / f"x{c}.png"))
        assert back.shape == (7, 11, c)
        np.testing.assert_array_equal(back, np.minimum(np.floor(np.clip(img, 0, 1) * 255), 255).astype(np.uint8))


def test_quantitative_with_expressions_reports_the_expression_error(fake_ao, tmp_path):
    """Targets sampled with 2 expression components, fitted with them: every target has the
    expression error, the summary and the report list it."""
    from momo_prt.core.synthetic import synthesize
    from momo_prt.core.prt.transfer_model import build
    from dataclasses import asdict
    from momo_prt.core.files.params_io import from_json
    s = synthesize("low", 0, fake_ao)
    tm = build(s.deluminated, 2, 6, lambda p, t, n: tr.unoccluded_transfer(n, 3), backend="analytic", n_expression=2)
    settings = q.QuantitativeSettings(targets=2, candidates=2, iterations=20, n_expression=2, n_shape=4, n_color=4)
    results = q.run(s.face, s.deluminated, tm, settings, tmp_path)
    for r in results:
        assert len(from_json(r["truth_global"]).momo.expression) == 2
        assert r["metrics_prt"]["avgExpressionError"] >= 0 and r["metrics_local"]["avgExpressionError"] >= 0
    summary = q.summarize(results)
    assert "avgExpressionError" in summary and "avgExpressionError" in q.tutorial_printout(summary)
    report = write_report(q.Setup(s.face, s.deluminated, tm, settings), results, summary, asdict(settings), 1.0,
                          tmp_path)
    assert "| avgExpressionError |" in open(report).read()


@pytest.mark.slow
def test_quantitative_with_samples_reports_the_posterior_calibration(pair, tmp_path):
    """With samples: per target and method the 2σ coverage and the std/error rank correlation, raw and
    calibrated; the tempered posterior is wider than the raw one (on average: these chains are short)."""
    face, delum, tm = pair
    settings = q.QuantitativeSettings(targets=2, candidates=3, iterations=60, n_shape=5, n_color=5, samples=15,
                                      sample_every=4, sample_burn_in=100)
    results = q.run(face, delum, tm, settings, str(tmp_path))
    spread = {"raw": [], "calibrated": []}
    for r in results:
        for method in ("prt", "local"):
            c = r["calibration"][method]
            assert 0 <= c["raw"]["coverage"] <= 1 and 0 <= c["calibrated"]["coverage"] <= 1
            for k in spread:
                spread[k].append(c[k]["median_std"])
    assert np.mean(spread["calibrated"]) > np.mean(spread["raw"]), spread
    from dataclasses import asdict
    path = write_report(q.Setup(face, delum, tm, settings), results, q.summarize(results), asdict(settings), 1.0,
                        str(tmp_path))
    md = open(path).read()
    assert "## Posterior calibration" in md and "| PRT | calibrated |" in md and "| local | raw |" in md
    rows = (tmp_path / "calibration.csv").read_text().splitlines()
    assert rows[0].startswith("target,method,setting,coverage") and len(rows) == 1 + 2 * 2 * 2
    doc = json.loads((tmp_path / "summary.json").read_text())
    assert set(doc["calibration"]) == {"prt/raw", "prt/calibrated", "local/raw", "local/calibrated"}
    # and beside each fit's files, its posterior's: samples.h5, uncertainty.png/.json (the same
    # calibration as the report's "calibrated")
    from PIL import Image
    for r in results:
        for method in ("prt", "local"):
            d = tmp_path / "targets" / f"target_{r['index']:03d}" / method
            u = json.loads((d / "uncertainty.json").read_text())
            assert u["samples"] == 15 and u["frame"] == "placed"
            assert u["calibration"]["coverage"] == pytest.approx(r["calibration"][method]["calibrated"]["coverage"])
            assert Image.open(d / "uncertainty.png").size[0] > 3 * 128 and (d / "samples.h5").exists()
