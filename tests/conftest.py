"""Import the repository root as the package ``momo_prt``, whatever the checkout is called.

Tier 1 (``tests/core``) needs only numpy/scipy/h5py; tier 2 (``tests/blender``) needs
the ``bpy`` wheel and registers the add-on from the working tree; tier 3
(``tests/real_blender``) drives the real ``blender`` binary.
"""
from __future__ import annotations

import pathlib
import runpy
import sys

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
import os  # noqa: E402

# Files written by the reference implementation (scalismo-faces' test resources, Apache-2.0:
# random-l4.h5, random-momo.h5, renderParametersV1..V4.rps). The repository does not carry
# them; CI has them in ../shared.
SCALISMO_DATA = pathlib.Path(os.environ.get("MOMO_PRT_REFERENCE_DATA") or
                             REPO.parent / "shared" / "data" / "scalismo-faces")

# Real face models for the converter tests (ICT-FaceKit subset, MIT; the Surrey Face Model from eos,
# non-commercial): never in the repository; CI has them in ../shared/data (READMEs there).
FACE_MODEL_DATA = pathlib.Path(os.environ.get("MOMO_PRT_FACE_MODEL_DATA") or REPO.parent / "shared" / "data")

sys.path.insert(0, str(REPO / "tools"))   # helper scripts (fake_bfm, ...) importable by tests


# the checkout as the package ``momo_prt``, by cli.py's bootstrap (one copy for every entry point)
momo_prt = runpy.run_path(str(REPO / "cli.py"))["load_package"]()


@pytest.fixture(scope="session")
def scalismo_data():
    """The reference implementation's test files. Absent: skipped outside CI (one summary line
    at the end says which and where they come from); a failure with CI=true."""
    if not (SCALISMO_DATA / "random-l4.h5").is_file():
        where = (f"reference data not found at {SCALISMO_DATA} (scalismo-faces' test resources "
                 "src/test/resources, Apache-2.0; set MOMO_PRT_REFERENCE_DATA)")
        if os.environ.get("CI") == "true":
            pytest.fail(f"{where} — required in CI")
        pytest.skip(where)
    return SCALISMO_DATA


def _shared_or_skip(path, what):
    if not path.exists():
        where = f"reference data not found at {path} ({what}; set MOMO_PRT_FACE_MODEL_DATA)"
        if os.environ.get("CI") == "true":
            pytest.fail(f"{where} — required in CI")
        pytest.skip(where)
    return path


@pytest.fixture(scope="session")
def ict_facekit(tmp_path_factory):
    """The ICT-FaceKit subset unpacked (FaceXModel/: neutral, 40 identity modes, 53 expressions)."""
    import tarfile
    archive = _shared_or_skip(FACE_MODEL_DATA / "ict-facekit" / "FaceXModel-subset.tar.xz",
                              "ICT-FaceKit subset, github.com/ICT-VGL/ICT-FaceKit, MIT")
    out = tmp_path_factory.mktemp("ict")
    with tarfile.open(archive) as t:
        t.extractall(out, filter="data") if hasattr(tarfile, "data_filter") else t.extractall(out)
    return out / "FaceXModel"


@pytest.fixture(scope="session")
def eos_sfm():
    """eos's share/ files: sfm_shape_3448.bin, expression_blendshapes_3448.bin, ibug_to_*.txt."""
    return _shared_or_skip(FACE_MODEL_DATA / "eos-sfm" / "sfm_shape_3448.bin",
                           "the Surrey Face Model from github.com/patrikhuber/eos, share/").parent


def pytest_terminal_summary(terminalreporter):
    """Skips, in the summary: the reference-data ones as one line, every other one by name
    (pytest.ini reports failures and errors itself; no skip goes unmentioned)."""
    reference, other = 0, []
    for r in terminalreporter.stats.get("skipped", []):
        if "reference data not found" in str(r.longrepr):
            reference += 1
        else:
            reason = r.longrepr[2] if isinstance(r.longrepr, tuple) else str(r.longrepr)
            other.append(f"SKIPPED {r.nodeid}: {reason}")
    for line in other:
        terminalreporter.write_line(line, yellow=True)
    if reference:
        terminalreporter.write_line(
            f"momo_prt: {reference} tests skipped: they compare with files written by scalismo-faces "
            f"(its test resources src/test/resources, Apache-2.0), not found at {SCALISMO_DATA}, or read "
            f"real face models not found under {FACE_MODEL_DATA}; set MOMO_PRT_REFERENCE_DATA / "
            "MOMO_PRT_FACE_MODEL_DATA to their folders", yellow=True)


def fake_ambient_occlusion(points, triangles, normals):
    """A deterministic stand-in occlusion for core tests (real ray casting needs mathutils):
    darker where the normal turns away from +z, in [0.5, 1]."""
    import numpy as np
    return 0.75 + 0.25 * np.tanh(normals[:, 2])


def in_two_processes_of_one_thread(work, items):
    """``[work(item) for item in items]``, the items split over two forked processes that run at
    once, each limited to one BLAS thread (threadpoolctl, when installed: ./run installs it) and one
    process (``MOMO_PRT_JOBS=1``) —
    BLAS threads do not make a fit faster, two of them beside each other only spin. The limit
    changes the speed, not the numbers (measured: the same coverages as in this process; unlike
    ``OPENBLAS_NUM_THREADS=1`` at start-up, whose chains take other paths)."""
    import contextlib
    import multiprocessing as mp
    import traceback
    try:
        from threadpoolctl import threadpool_limits

        def one_thread():
            return threadpool_limits(limits=1)
    except ImportError:
        one_thread = contextlib.nullcontext
    ctx = mp.get_context("fork")
    halves = [list(range(len(items)))[k::2] for k in range(2)]

    def child(indices, conn):
        os.environ["MOMO_PRT_JOBS"] = "1"       # the two already fill two cores (core/forked.py)
        try:
            with one_thread():
                conn.send(("ok", [work(items[i]) for i in indices]))
        except BaseException:
            conn.send(("error", traceback.format_exc()))
        finally:
            conn.close()
    running = []
    for indices in halves:
        receive, send = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=child, args=(indices, send))
        proc.start()
        send.close()
        running.append((indices, proc, receive))
    out = [None] * len(items)
    for indices, proc, receive in running:
        status, value = receive.recv()
        proc.join()
        assert status == "ok", value
        for i, v in zip(indices, value):
            out[i] = v
    return out


@pytest.fixture(scope="session")
def in_two_processes():
    """``in_two_processes(work, items)``: ``[work(item) for item in items]`` on two forked
    processes at once (``in_two_processes_of_one_thread``), for tests made of several fits."""
    return in_two_processes_of_one_thread


@pytest.fixture(scope="session")
def fake_ao():
    return fake_ambient_occlusion


@pytest.fixture(scope="session")
def repo():
    return REPO


def run_cli(python, *args, cwd=None, timeout=1800):     # a safety net against a hang, never what is checked
    """Run ``python cli.py ARGS`` and return the CompletedProcess (text mode)."""
    import subprocess
    return subprocess.run([str(python), str(REPO / "cli.py"), *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, timeout=timeout)


@pytest.fixture(scope="session")
def cli():
    return lambda *args, **kw: run_cli(sys.executable, *args, **kw)


def _require(condition: bool, reason: str):
    """Skip when a prerequisite is missing — but fail under ``./run test`` / CI
    (MOMO_PRT_STRICT=1), where every tier must really run."""
    import os
    if condition:
        return
    if os.environ.get("MOMO_PRT_STRICT") == "1":
        pytest.fail(f"prerequisite missing (MOMO_PRT_STRICT=1): {reason}")
    pytest.skip(reason)


@pytest.fixture(scope="session")
def require():
    return _require


def brute_force_raster(window, triangles, W, H, keep=None, q=None):
    """Sequential reference rasterizer: triangles in id order, every pixel of the reference's
    floor/ceil box, inclusive edge functions, strict z-test. Returns (triangle id image,
    barycentrics (H, W, 3), depth)."""
    import math
    import numpy as np
    zbuf = np.full((H, W), np.inf)
    tid = np.full((H, W), -1)
    bccs = np.zeros((H, W, 3))
    for i, (ia, ib, ic) in enumerate(triangles):
        if keep is not None and not keep[i]:
            continue
        (ax, ay, az), (bx, by, bz), (cx, cy, cz) = window[ia], window[ib], window[ic]
        vals = [ax, ay, az, bx, by, bz, cx, cy, cz]
        if not all(math.isfinite(v) for v in vals):
            continue
        area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
        if area == 0:
            continue
        x0 = min(max(math.floor(min(ax, bx, cx)), 0), W - 1)
        x1 = min(max(math.ceil(max(ax, bx, cx)), 0), W - 1)
        y0 = min(max(math.floor(min(ay, by, cy)), 0), H - 1)
        y1 = min(max(math.ceil(max(ay, by, cy)), 0), H - 1)
        for y in range(y0, y1 + 1):
            for x in range(x0, x1 + 1):
                xf, yf = float(x), float(y)
                e_ab = (bx - ax) * (yf - ay) - (by - ay) * (xf - ax)
                e_bc = (cx - bx) * (yf - by) - (cy - by) * (xf - bx)
                e_ca = (ax - cx) * (yf - cy) - (ay - cy) * (xf - cx)
                inside = (e_ab >= 0 and e_bc >= 0 and e_ca >= 0) if area > 0 else \
                    (e_ab <= 0 and e_bc <= 0 and e_ca <= 0)
                if not inside:
                    continue
                sb, sc = e_ca / area, e_ab / area
                if q is not None:
                    z1, z2, z3 = q[ia], q[ib], q[ic]
                    d = z2 * z3 + z3 * sb * (z1 - z2) + z2 * sc * (z1 - z3)
                    if d != 0:
                        sb, sc = z1 * z3 * sb / d, z1 * z2 * sc / d
                z = az + (bz - az) * sb + (cz - az) * sc
                if z < zbuf[y, x]:
                    zbuf[y, x], tid[y, x] = z, i
                    bccs[y, x] = (1.0 - sb - sc, sb, sc)
    return tid, bccs, zbuf




def rps_numbers(d):
    """Every number of a render-parameter JSON (to_json), in a fixed order (model URI left out)."""
    if isinstance(d, dict):
        for k in sorted(d):
            if k != "modelURI":
                yield from rps_numbers(d[k])
    elif isinstance(d, (list, tuple)):
        for v in d:
            yield from rps_numbers(v)
    elif isinstance(d, (int, float)) and not isinstance(d, bool):
        yield float(d)


@pytest.fixture(scope="session")
def numbers_of():
    return lambda d: list(rps_numbers(d))


@pytest.fixture(scope="session")
def brute_force():
    return brute_force_raster


# files a used checkout has besides the add-on (demo output, screenshots, a stray file that git
# does not track): the zips must not carry them
ZIP_PROBES = ("out/zip-probe/model.h5", "screenshots/zip-probe.png", "core/zip_probe_untracked.txt")


@pytest.fixture(scope="session")
def built_zips(tmp_path_factory):
    """The extension zips built by tools/build_extension.py in a checkout made to look used.
    ``MOMO_PRT_DIST`` (set by ./run test): a folder the first tier builds into and later tiers
    reuse — each tier still validates them with its own bpy's ``blender_ext``."""
    import shutil
    import subprocess
    shared = os.environ.get("MOMO_PRT_DIST")
    out = pathlib.Path(shared) if shared else tmp_path_factory.mktemp("dist")
    zips = sorted(out.glob("momo_prt-*.zip"))
    if zips:
        sys.path.insert(0, str(REPO / "tools"))
        try:
            import build_extension
        finally:
            sys.path.pop(0)
        script = build_extension.blender_ext_script()
        for z in zips:
            r = subprocess.run([sys.executable, script, "validate", str(z)], capture_output=True, text=True,
                               timeout=300)
            assert r.returncode == 0, f"{z.name}: " + r.stdout + r.stderr
        return zips
    made = []
    for rel in ZIP_PROBES:
        path = REPO / rel
        if not path.exists():
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(b"not part of the add-on")
            made.append(path)
    try:
        r = subprocess.run([sys.executable, str(REPO / "tools" / "build_extension.py"), "--out", str(out)],
                           capture_output=True, text=True, timeout=900)
    finally:
        for path in made:
            path.unlink()
        for d in ("out/zip-probe",):
            if (REPO / d).is_dir() and not any((REPO / d).iterdir()):
                shutil.rmtree(REPO / d)
    assert r.returncode == 0, r.stdout + r.stderr
    return sorted(out.glob("momo_prt-*.zip"))


@pytest.fixture
def png_bomb():
    """write(path, width, height): a PNG whose header declares width × height pixels but whose
    data is a few bytes (a "decompression bomb"); returns the path."""
    import struct
    import zlib

    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    def write(path, width, height):
        path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
                         + chunk(b"IDAT", zlib.compress(b"\0" * 1000)) + chunk(b"IEND", b""))
        return path
    return write
