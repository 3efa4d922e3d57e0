"""The mode finder's products (:mod:`core.fitting.mode.products`): JᵀJ on BLAS equal to the
plain sum, symmetric to the bit, and the same bits with one BLAS thread and with two (Blender's
worker runs one, the CLI the machine's)."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from momo_prt.core.fitting.mode.products import gram, normal_equations

SHAPES = [(36741, 158), (5000, 101), (300, 157), (73482, 60), (7, 3), (0, 4)]

SCRIPT = """
import hashlib, runpy, sys
import numpy as np
runpy.run_path(sys.argv[1])["load_package"]()
from momo_prt.core.fitting.mode.products import normal_equations
rng = np.random.default_rng(5)
for m, n in {shapes!r}:
    J, r = rng.normal(size=(m, n)), rng.normal(size=m)
    H, g = normal_equations([(r, J)])
    print(hashlib.sha256(H.tobytes() + g.tobytes()).hexdigest())
"""


def test_gram_is_the_plain_sum_and_symmetric():
    rng = np.random.default_rng(1)
    for m, n in SHAPES:
        J = rng.normal(size=(m, n))
        H = gram(J)
        assert H.shape == (n, n)
        np.testing.assert_array_equal(H, H.T)
        np.testing.assert_allclose(H, np.einsum("ri,rj->ij", J, J), rtol=1e-12, atol=1e-9)
    # a column selection and several parts
    J1, J2, r1, r2 = rng.normal(size=(50, 6)), rng.normal(size=(9, 6)), rng.normal(size=50), rng.normal(size=9)
    H, g = normal_equations([(r1, J1), (r2, J2)], columns=[0, 2, 5])
    A, r = np.vstack([J1, J2])[:, [0, 2, 5]], np.concatenate([r1, r2])
    np.testing.assert_allclose(H, A.T @ A, rtol=1e-12)
    np.testing.assert_allclose(g, A.T @ r, rtol=1e-12)


def test_the_same_bits_whatever_the_blas_thread_count(repo, tmp_path):
    script = tmp_path / "products.py"
    script.write_text(SCRIPT.format(shapes=SHAPES))
    out = []
    for threads in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads, "MKL_NUM_THREADS": threads}
        r = subprocess.run([sys.executable, str(script), str(repo / "cli.py")], capture_output=True, text=True,
                           env=env, timeout=300)
        assert r.returncode == 0, r.stderr
        out.append(r.stdout.split())
    assert len(out[0]) == len(SHAPES) and out[0] == out[1]
