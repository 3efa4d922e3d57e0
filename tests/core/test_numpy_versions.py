"""numpy 1.26 (Blender ≤ 5.0) and numpy 2.x (Blender 5.1+, Debian 13's 4.3) give the same renders
and the same fit: tests/core/numerics_probe.py runs here and in a peer interpreter with the other
numpy major version (``MOMO_PRT_PEER_PYTHON``; ./run test sets it to the other tier's venv)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.slow
def test_renders_and_fit_agree_between_numpy_1_and_2(tmp_path, require, numbers_of):
    peer = os.environ.get("MOMO_PRT_PEER_PYTHON", "")
    require(bool(peer) and os.path.exists(peer), "MOMO_PRT_PEER_PYTHON (a venv with the other numpy major) is not set")
    runs = {}
    for name, python in (("here", sys.executable), ("peer", peer)):
        out = tmp_path / f"{name}.npz"
        r = subprocess.run([python, os.path.join(HERE, "numerics_probe.py"), out], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
        runs[name] = np.load(out)
    a, b = runs["here"], runs["peer"]
    majors = {str(a["numpy"]).split(".")[0], str(b["numpy"]).split(".")[0]}
    assert majors == {"1", "2"}, (str(a["numpy"]), str(b["numpy"]))
    for key in ("local", "prt"):          # same pixels covered, same colours to rounding
        assert a[key].dtype == b[key].dtype and ((a[key][..., 3] > 0) == (b[key][..., 3] > 0)).all()
        np.testing.assert_allclose(a[key], b[key], rtol=0, atol=1e-12)
    ta, tb = json.loads(str(a["trace"])), json.loads(str(b["trace"]))
    assert len(ta) == len(tb) > 400
    assert [t[:3] for t in ta] == [t[:3] for t in tb], "the chains took different accept/reject decisions"
    assert float(a["best_log_image"]) == pytest.approx(float(b["best_log_image"]), rel=1e-8)
    best_a, best_b = json.loads(str(a["best"])), json.loads(str(b["best"]))
    # the mode finder's last steps (the polish) move along directions the posterior hardly sees: the
    # two ends lie up to 3e-4 apart relatively (a colour coefficient; the log image 1e-8) — the same
    # fit, not the same bits
    np.testing.assert_allclose(numbers_of(best_a), numbers_of(best_b), rtol=1e-3, atol=1e-5)
