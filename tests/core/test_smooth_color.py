"""The smooth albedo prior (core/model/smooth_color.py) for models without a colour model: its
variances, its orthonormal basis, and a conversion that is reproducible bit for bit."""
from __future__ import annotations

import hashlib
import subprocess
import sys

import numpy as np

from momo_prt.core.model.smooth_color import SKIN_ALBEDO, canonical_signs, smooth_color_model

DIGEST = r"""
import hashlib, runpy, sys
runpy.run_path(sys.argv[1] + "/cli.py")["load_package"]()
from momo_prt.core.synthetic import synthesize
from momo_prt.core.model.smooth_color import smooth_color_model
import numpy as np
face = synthesize("low", 0, lambda p, t, n: np.ones(len(p))).face
m = smooth_color_model(face.points, face.triangles, 20)
print(hashlib.sha256(np.ascontiguousarray(m.basis).tobytes() + m.variance.tobytes()).hexdigest())
"""


def _digest(m):
    return hashlib.sha256(np.ascontiguousarray(m.basis).tobytes() + m.variance.tobytes()).hexdigest()


def test_the_prior_is_the_same_model_every_time_in_every_process(repo, tmp_path):
    """The eigensolver's start is fixed and every column's sign canonical: two builds in this
    process and one in a fresh one give the same basis and variances, bit for bit (ARPACK's
    default random start gave bases that differed from the 6th digit and in sign)."""
    from momo_prt.core.synthetic import synthesize
    face = synthesize("low", 0, lambda p, t, n: np.ones(len(p))).face
    a = smooth_color_model(face.points, face.triangles, 20)
    b = smooth_color_model(face.points, face.triangles, 20)
    assert _digest(a) == _digest(b)
    script = tmp_path / "digest.py"
    script.write_text(DIGEST)
    r = subprocess.run([sys.executable, str(script), str(repo)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == _digest(a)
    B = np.asarray(a.basis, np.float64)
    peaks = B[np.argmax(np.abs(B), axis=0), np.arange(B.shape[1])]
    assert (peaks > 0).all()
    np.testing.assert_allclose(B.T @ B, np.eye(B.shape[1]), atol=1e-9)
    np.testing.assert_allclose(a.mean, np.tile(SKIN_ALBEDO, len(face.points)))
    assert (np.diff(a.variance) <= 1e-15).all()


def test_canonical_signs_make_each_columns_largest_entry_positive():
    cols = np.array([[1.0, -3.0, 0.0], [-2.0, 1.0, 0.0]])
    np.testing.assert_array_equal(canonical_signs(cols), [[-1.0, 3.0, 0.0], [2.0, -1.0, 0.0]])
