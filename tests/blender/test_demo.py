"""./run demo's script end to end on tiny sizes (the real sizes are the demo's defaults)."""
import subprocess
import sys

import pytest


@pytest.mark.slow
@pytest.mark.lane_b          # long beside the other lane: CI runs it in lane B (./run)
def test_demo_runs_the_whole_pipeline(repo, tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, str(repo / "tools" / "demo.py"), "--out", str(out), "--level", "low",
                        "--tm-components", "2", "--tm-shapes", "4", "--tm-expression-components", "1", "--tm-spp", "8", "--targets", "2",
                        "--candidates", "2", "--iterations", "20", "--photo-iterations", "20", "--jobs", "1",
                        "--samples", "4"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    for f in ("face.h5", "face_deluminated.h5", "demo.blend", "face_workbench.png", "face_cycles.png",
              "transfer_model.h5", "face_deluminated_learnt.h5", "experiment_quantitative/report.md",
              "experiment_quantitative/report.html", "experiment_quantitative/metrics.csv",
              "experiment_qualitative/detected/report.md", "experiment_qualitative/detected/images/comparison.png",
              "experiment_qualitative/hand-placed/report.md", "experiment_qualitative/landmark_sets.md"):
        assert (out / f).exists(), f
    import json
    table = json.loads((out / "experiment_qualitative" / "landmark_sets.json").read_text())
    assert table["detected"]["landmarks"] > 6 and table["hand-placed"]["landmarks"] == 6
    assert set(table["detected"]["prt_landmark_error_photo_px"]) == {"detected", "hand-placed"}
    assert "quantitative report:" in r.stdout and "qualitative report:" in r.stdout
    # a second run reuses the transfer model and the finished targets
    r2 = subprocess.run([sys.executable, str(repo / "tools" / "demo.py"), "--out", str(out), "--level", "low",
                         "--tm-components", "2", "--tm-shapes", "4", "--tm-expression-components", "1", "--tm-spp", "8", "--targets", "2",
                         "--candidates", "2", "--iterations", "20", "--photo-iterations", "20", "--jobs", "1",
                         "--samples", "4"], capture_output=True, text=True, timeout=900)
    assert r2.returncode == 0 and "baking the transfer model" not in r2.stderr
