"""Tiers 3 and 4: the real ``blender`` binary (Debian's 3.4.1 in CI), headless and under Xvfb."""
from __future__ import annotations

import os
import shutil
import subprocess

import pytest


@pytest.fixture(scope="session")
def blender(require):
    exe = os.environ.get("MOMO_PRT_BLENDER") or shutil.which("blender")
    require(exe is not None, "no 'blender' binary on PATH (.ci/run installs Debian's blender)")
    return exe


@pytest.fixture(scope="session")
def blender_version(blender):
    """(major, minor, patch) of the binary under test, from ``blender --version``."""
    import re
    r = subprocess.run([blender, "--version"], capture_output=True, text=True, timeout=120)
    m = re.search(r"Blender (\d+)\.(\d+)\.(\d+)", r.stdout)
    assert m, r.stdout + r.stderr
    return tuple(int(v) for v in m.groups())


@pytest.fixture(scope="session")
def legacy_scripts(repo, tmp_path_factory):
    """A BLENDER_USER_SCRIPTS folder whose addons/momo_prt is this working tree."""
    scripts = tmp_path_factory.mktemp("blender_scripts")
    (scripts / "addons").mkdir()
    os.symlink(repo, scripts / "addons" / "momo_prt")
    return scripts


def run_blender(blender, args, env_extra=None, timeout=300):
    env = dict(os.environ)
    env.update(env_extra or {})
    return subprocess.run([blender, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout)


@pytest.fixture(scope="session")
def blender_run(blender):
    return lambda args, **kw: run_blender(blender, args, **kw)


@pytest.fixture(scope="session")
def synthetic_model(blender_run, repo, tmp_path_factory):
    """face.h5 (low level) written by the real blender binary's ``cli.py synth``."""
    out = tmp_path_factory.mktemp("synth_real_blender")
    r = blender_run(["-b", "--factory-startup", "-P", repo / "cli.py", "--", "synth", "--out", out, "--level", "low"])
    assert r.returncode == 0, r.stdout + r.stderr
    return out / "face.h5"
