"""Same seed, same fit, across the code's history: a short fit's fit.rps and trace, bit for bit,
against earlier commits' trees (taken from git, run by this interpreter: the same numpy, the same
BLAS threads; ``fit_digest.py`` runs the fit in each tree).

* f6b3d62, the last commit before the mode finder: with the mode finder off the fit is the
  reference's chain.
* 137c83b, the last commit before one pipeline served one photo and several: one photo's fit
  without the mode finder is what it was.
* 6646984, the mode finder's sums on BLAS (``syrk``), its stall rule, its coarse stage and its
  faster light and colour solve: one photo's fit with the mode finder (and its sharpening) is
  what it was since. (Before it the sums
  ran in another order: the same fits to rounding, and where rounding decides a step, another
  path to the same quality — bench/mode_finder.py, docs/results.md.)

Since the SH shading is an einsum (BLAS's product rounds with its thread count) this tree is run
with the shading summed as those commits did (``blas-shading``): everything else the same bits.
"""
from __future__ import annotations

import io
import pathlib
import subprocess
import sys
import tarfile

import pytest

SCRIPT = pathlib.Path(__file__).with_name("fit_digest.py")


@pytest.fixture(scope="module")
def trees(repo, tmp_path_factory):
    """commit → the path of its tree (extracted once per module)."""
    made = {}

    def tree(commit):
        if commit not in made:
            archive = subprocess.run(["git", "-C", str(repo), "archive", "--format=tar", commit], capture_output=True)
            if archive.returncode != 0:     # a shallow clone or an unpacked zip: named in the run's summary
                pytest.skip(f"needs the checkout's git history (commit {commit}): "
                            + archive.stderr.decode(errors="replace").strip())
            out = tmp_path_factory.mktemp(commit)
            with tarfile.open(fileobj=io.BytesIO(archive.stdout)) as tar:
                tar.extractall(out, filter="data") if hasattr(tarfile, "data_filter") else tar.extractall(out)
            made[commit] = out
        return made[commit]
    return tree


def digest(tree, flag, *more):
    r = subprocess.run([sys.executable, str(SCRIPT), str(tree), flag, *more], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    out = r.stdout.strip()
    assert len(out) == 64, out
    return out


@pytest.mark.slow
@pytest.mark.lane_b      # CI's lanes evened out (testing.md)
@pytest.mark.parametrize("commit, theirs, ours", [("f6b3d62", "reference", "off"), ("137c83b", "off", "off"),
                                                  ("6646984", "on", "on")],
                         ids=["before-the-mode-finder", "one-pipeline-mode-finder-off", "mode-finder-on-blas"])
def test_one_photo_gives_the_same_fit_as_before(repo, trees, commit, theirs, ours):
    assert digest(repo, ours, "blas-shading") == digest(trees(commit), theirs)
