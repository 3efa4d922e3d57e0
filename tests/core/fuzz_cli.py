"""Seeded mutations of valid inputs through the CLI's commands, into ``--out`` folders that
already hold a finished result, in a child process with bounded memory.

    python fuzz_cli.py REPO CASES_PER_INPUT SEED OUT.json

Inputs (each mutated by :func:`fuzz_mutations.mutate`): ``fit``'s photo (PNG), landmarks (TLMS)
and ``--init`` (.rps), ``render``'s ``--params`` (.rps), ``texture``'s ``--fit`` (.rps) and
``convert``'s model file (BFM-layout MATLAB v5). Every case runs the command's own entry
(``commands.main``, as ``cli.py`` does) in a sandbox folder. A case passes when

* the exit status is 0, 1 or 2, and a non-zero one ends stderr with one ``error:`` line (or the
  usage line) and no traceback;
* nothing was written, moved or removed outside the command's ``--out`` and the neighbours the
  project's output sets keep (``<out>.previous``; ``convert``'s ``--out`` file); the input files
  are as they were;
* a failed command left the earlier result exactly as it was (its manifest and files, or the
  model file's bytes), and a command that succeeded left a complete set (the earlier one as
  ``<out>.previous``);
* it ended within ``CASE_SECONDS`` and ``MEMORY_BYTES``.

Writes {input: {"cases", "ok", "refused", "findings": [...]}} to OUT.json.
"""
import contextlib
import hashlib
import io
import json
import os
import random
import resource
import runpy
import shutil
import signal
import sys

CASE_SECONDS = 60
MEMORY_BYTES = 6 << 30
os.environ["MOMO_PRT_MAX_ARRAY_BYTES"] = str(256 << 20)

repo, per_input, seed, out_path = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
runpy.run_path(os.path.join(repo, "cli.py"))["load_package"]()
import numpy as np  # noqa: E402
from scipy.io import savemat  # noqa: E402

from momo_prt import commands  # noqa: E402
from momo_prt.core.files.landmarks import write_tlms  # noqa: E402
from momo_prt.core.files.model_io import read_model  # noqa: E402
from momo_prt.core.files.output_set import is_complete, read_manifest  # noqa: E402
from momo_prt.core.files.params_io import write_rps  # noqa: E402
from momo_prt.core.files.png import png_bytes  # noqa: E402
from momo_prt.core.synthetic import photo_target  # noqa: E402
from fuzz_mutations import mesh, mutate  # noqa: E402  (beside this script)

resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))
box = os.path.join(os.path.dirname(out_path), "fuzz-cli")
shutil.rmtree(box, ignore_errors=True)
os.makedirs(box)


def run(args):
    """(exit status, stderr) of ``cli.py ARGS`` run in this process."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            rc = commands.main([str(a) for a in args])
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 1
    return rc, err.getvalue()


def tree(root, skip=()):
    """{relative path: sha256} of every file under ``root`` but the paths in ``skip`` (and below)."""
    out = {}
    for d, dirs, files in os.walk(root):
        dirs[:] = [x for x in dirs if os.path.join(d, x) not in skip]
        for f in files:
            p = os.path.join(d, f)
            if p in skip:
                continue
            with open(p, "rb") as fh:
                out[os.path.relpath(p, root)] = hashlib.sha256(fh.read()).hexdigest()
    return out


# -- the valid inputs and the finished results the cases write over ------------------------------
model = os.path.join(box, "m", "face.h5")
assert run(["synth", "--out", os.path.join(box, "m"), "--level", "low", "--no-dense-landmarks"])[0] == 0
face = read_model(model)
img, lms, truth = photo_target(face.truncate(8, 8), 64, 3)
photo, landmarks, params = (os.path.join(box, n) for n in ("photo.png", "photo.tlms", "fit_in.rps"))
with open(photo, "wb") as f:
    f.write(png_bytes(img))
write_tlms(landmarks, lms)
write_rps(params, truth)
fit_args = ["fit", model, "--iterations", "3", "--landmark-iterations", "3", "--shape-components", "4",
            "--color-components", "4", "--mode-finder-iterations", "2"]
fit_out = os.path.join(box, "fit")
rc, err = run(fit_args + ["--image", photo, "--landmarks", landmarks, "--out", fit_out])
assert rc == 0, err
rng = np.random.default_rng(1)
P, T = mesh()
U, _ = np.linalg.qr(rng.normal(size=(P.size, 3)))
bfm = os.path.join(box, "bfm.mat")
savemat(bfm, {"shapeMU": P.reshape(-1, 1) * 1000.0, "shapePC": U, "shapeEV": np.array([[4000.0], [2000.0], [900.0]]),
              "texMU": rng.uniform(80, 200, (P.size, 1)), "texPC": U, "texEV": np.array([[20.0], [10.0], [5.0]]),
              "tl": (T[:, [0, 2, 1]] + 1).astype(np.float64)})
conv_out = os.path.join(box, "conv.h5")
rc, err = run(["convert", bfm, "--out", conv_out, "--no-dense-landmarks"])
assert rc == 0, err
render_out, tex_out = os.path.join(box, "render.png"), os.path.join(box, "tex")
for args in (["render", model, "--params", params, "--size", "48x48", "--out", render_out],
             ["texture", model, "--fit", params, "--image", photo, "--size", "64", "--out", tex_out]):
    rc, err = run(args)
    assert rc == 0, err

# input name → (the valid file, the command with the case's path for it, what it may write)
INPUTS = {
    "fit-photo": (photo, lambda p: fit_args + ["--image", p, "--landmarks", landmarks, "--out", fit_out], fit_out),
    "fit-landmarks": (landmarks, lambda p: fit_args + ["--image", photo, "--landmarks", p, "--out", fit_out], fit_out),
    "fit-init": (params, lambda p: fit_args + ["--image", photo, "--landmarks", landmarks, "--init", p,
                                              "--out", fit_out], fit_out),
    "render-params": (params, lambda p: ["render", model, "--params", p, "--size", "48x48", "--out", render_out],
                      render_out),
    "texture-fit": (params, lambda p: ["texture", model, "--fit", p, "--image", photo, "--size", "64",
                                       "--out", tex_out], tex_out),
    "convert-bfm": (bfm, lambda p: ["convert", p, "--out", conv_out, "--no-dense-landmarks"], conv_out),
}


def outputs_of(out):
    """What the earlier result at ``out`` is: a set's manifest and files, or a file's digest."""
    if os.path.isdir(out):
        return read_manifest(out), tree(out)
    if os.path.isfile(out):
        with open(out, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    return None


class Timeout(Exception):
    pass


def alarm(signum, frame):
    raise Timeout()


signal.signal(signal.SIGALRM, alarm)
report = {}
for name, (valid, command, out) in INPUTS.items():
    r = random.Random(f"{seed}-{name}")
    with open(valid, "rb") as f:
        data = f.read()
    case_path = os.path.join(box, "case" + os.path.splitext(valid)[1])
    stats = {"cases": 0, "ok": 0, "refused": 0, "findings": []}
    family = {out, out + ".previous", out + ".interrupted", case_path}
    for k in range(per_input):
        with open(case_path, "wb") as f:
            f.write(mutate(data, r))
        before, earlier = tree(box, family), outputs_of(out)
        stats["cases"] += 1
        signal.alarm(CASE_SECONDS)
        try:
            rc, err = run(command(case_path))
        except Timeout:
            stats["findings"].append({"case": k, "kind": f"over {CASE_SECONDS} s"})
            continue
        except BaseException as e:  # noqa: BLE001  (every other outcome is what this looks for)
            stats["findings"].append({"case": k, "kind": type(e).__name__, "message": str(e)[:300]})
            continue
        finally:
            signal.alarm(0)
        lines = [line for line in err.strip().splitlines() if line.strip()]
        found = []
        if rc not in (0, 1, 2):
            found.append(f"exit status {rc}")
        if "Traceback" in err:
            found.append("a traceback")
        if rc == 1 and not (lines and lines[-1].startswith("error: ")):
            found.append("no one-line error")
        if tree(box, family) != before:
            found.append("wrote, moved or removed outside --out")
        if rc == 0:
            stats["ok"] += 1
            if os.path.isdir(out) and not is_complete(out):
                found.append("an incomplete set after exit 0")
            if os.path.isdir(out + ".previous"):
                shutil.rmtree(out + ".previous")        # the next case starts from one finished set
        else:
            stats["refused"] += 1
            if outputs_of(out) != earlier:
                found.append("the earlier result changed")
        if found:
            stats["findings"].append({"case": k, "kind": "; ".join(found), "exit": rc, "stderr": err[-400:]})
        if len(stats["findings"]) >= 10:
            break
    report[name] = stats
with open(out_path, "w") as f:
    json.dump(report, f, indent=1)
