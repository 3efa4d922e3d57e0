"""Seeded mutations of valid files through each reader, in a child process with bounded memory.

    python fuzz_readers.py REPO CASES_PER_READER SEED OUT.json

Readers: OBJ, TLMS, .rps, PNG and JPEG headers, MATLAB v5 and v7.3, FLAME pickles, eos ``.bin``
(through ``convert`` where a command reads them so). Each reader gets CASES_PER_READER mutations (bit flips, bytes set to 0x00/0xff, truncations,
repeated chunks, and for text formats tokens replaced by huge, negative, non-finite or very long
numbers) of one valid file. A case passes when the reader returns or raises the project's
one-line error (``MomoError``); anything else — another exception, a case over ``CASE_SECONDS``
(SIGALRM) — is a finding. The child's address space is limited (RLIMIT_AS, ``MEMORY_BYTES``) and
the per-array limit lowered (``MOMO_PRT_MAX_ARRAY_BYTES``), so an allocation a file asks for
shows as a MemoryError finding instead of taking the machine; a RuntimeWarning (numpy's overflow
and invalid-value notes, which would reach the user's terminal) is a finding too. Writes {reader: {"cases", "ok",
"refused", "findings": [...]}} to OUT.json.
"""
import json
import os
import pickle
import random
import resource
import runpy
import signal
import struct
import sys
import types
import warnings

CASE_SECONDS = 10
MEMORY_BYTES = 6 << 30
os.environ["MOMO_PRT_MAX_ARRAY_BYTES"] = str(256 << 20)

repo, per_reader, seed, out_path = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
runpy.run_path(os.path.join(repo, "cli.py"))["load_package"]()
import numpy as np  # noqa: E402
import h5py  # noqa: E402
from scipy.io import savemat  # noqa: E402

from momo_prt.core.convert import convert  # noqa: E402
from momo_prt.core.convert.obj import read_obj  # noqa: E402
from momo_prt.core.errors import MomoError  # noqa: E402
from momo_prt.core.files.image_header import check_image_file  # noqa: E402
from momo_prt.core.files.landmarks import read_tlms  # noqa: E402
from momo_prt.core.files.params_io import read_rps, to_json  # noqa: E402
from momo_prt.core.files.png import png_bytes  # noqa: E402
from momo_prt.core.render.params import RenderParameter  # noqa: E402
from fuzz_mutations import mesh, mutate  # noqa: E402  (beside this script)

resource.setrlimit(resource.RLIMIT_AS, (MEMORY_BYTES, MEMORY_BYTES))
work = os.path.join(os.path.dirname(out_path), "fuzz-work")
os.makedirs(work, exist_ok=True)


def seeds() -> dict:
    """{reader name: (valid file bytes, suffix, read(path))}."""
    P, T = mesh()
    rng = np.random.default_rng(1)
    obj = "".join(f"v {x:.4f} {y:.4f} {z:.4f}\n" for x, y, z in P) + "".join(
        f"vt {u:.3f} {v:.3f}\n" for u, v in rng.uniform(0, 1, (len(P), 2))) + "".join(
        f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}\n" for a, b, c in T)
    tlms = "".join(f"{name} 1 {x:.2f} {y:.2f}\n" for name, (x, y) in
                   (("center.nose.tip", (40.0, 50.0)), ("left.eye.corner_outer", (60.5, 30.25)),
                    ("right.eye.corner_outer", (20.0, 30.0)), ("left.lips.corner", (55.0, 70.0))))
    rps = json.dumps(to_json(RenderParameter.default_square()))
    img = rng.uniform(0, 1, (8, 8, 4))
    png = png_bytes(img)
    from io import BytesIO
    from PIL import Image
    buf = BytesIO()
    Image.fromarray((img[..., :3] * 255).astype(np.uint8)).save(buf, "JPEG")
    U, _ = np.linalg.qr(rng.normal(size=(P.size, 3)))
    fields = {"shapeMU": P.reshape(-1, 1) * 1000.0, "shapePC": U, "shapeEV": np.array([[4000.0], [2000.0], [900.0]]),
              "texMU": rng.uniform(80, 200, (P.size, 1)), "texPC": U, "texEV": np.array([[20.0], [10.0], [5.0]]),
              "tl": (T[:, [0, 2, 1]] + 1).astype(np.float64)}
    savemat(os.path.join(work, "seed5.mat"), fields)
    with h5py.File(os.path.join(work, "seed73.mat"), "w") as f:
        for k, v in fields.items():
            f[k] = np.asarray(v).T
    mod, ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    Ch = type("Ch", (), {"__module__": "chumpy.ch"})
    ch.Ch, mod.ch = Ch, ch
    sys.modules.update({"chumpy": mod, "chumpy.ch": ch})
    template, dirs = Ch(), Ch()
    template.x, dirs.x = P / 1000.0, rng.normal(0, 1e-3, (len(P), 3, 4))
    flame = pickle.dumps({"v_template": template, "f": T.astype(np.uint32), "shapedirs": dirs,
                          "kintree_table": np.zeros((2, 5), np.int64)}, protocol=2)
    del sys.modules["chumpy"], sys.modules["chumpy.ch"]

    def eos_matrix(a):
        a = np.asarray(a, np.float32)
        return struct.pack("<II", *a.shape) + np.asfortranarray(a).tobytes(order="F")

    def eos_pca(mean, basis, ev, tris):
        return (eos_matrix(mean.reshape(-1, 1)) + eos_matrix(basis) + eos_matrix(ev.reshape(-1, 1))
                + struct.pack("<Q", len(tris)) + np.asarray(tris, "<i4").tobytes())
    eos = (struct.pack("<I", 1) + eos_pca(P.reshape(-1), U, np.array([4.0, 2.0, 0.9]), T)
           + eos_pca(np.full(P.size, 0.5), U, np.array([0.1, 0.05, 0.01]), T)
           + struct.pack("<Q", len(P)) + rng.uniform(0, 1, (len(P), 2)).astype("<f8").tobytes())
    return {
        "obj": (obj.encode(), ".obj", read_obj),
        "tlms": (tlms.encode(), ".tlms", lambda p: read_tlms(p, 2)),
        "rps": (rps.encode(), ".rps", read_rps),
        "png": (png, ".png", check_image_file),
        "jpeg": (buf.getvalue(), ".jpg", check_image_file),
        "mat-v5": (open(os.path.join(work, "seed5.mat"), "rb").read(), ".mat", convert),
        "mat-v7.3": (open(os.path.join(work, "seed73.mat"), "rb").read(), ".mat", convert),
        "flame-pickle": (flame, ".pkl", lambda p: convert(p, "flame")),
        "eos-bin": (eos, ".bin", lambda p: convert(p, "sfm")),
    }





class Timeout(Exception):
    pass


def alarm(signum, frame):
    raise Timeout()


signal.signal(signal.SIGALRM, alarm)
warnings.simplefilter("error", RuntimeWarning)      # numpy's overflow notes would reach the user's terminal
report = {}
for name, (data, suffix, read) in seeds().items():
    r = random.Random(f"{seed}-{name}")
    path = os.path.join(work, "case" + suffix)
    stats = {"cases": 0, "ok": 0, "refused": 0, "findings": []}
    for k in range(per_reader):
        case = mutate(data, r)
        if os.environ.get("FUZZ_TRACE"):
            print(name, k, flush=True)
        with open(path, "wb") as f:
            f.write(case)
        stats["cases"] += 1
        signal.alarm(CASE_SECONDS)
        try:
            read(path)
            stats["ok"] += 1
        except MomoError as e:
            stats["refused"] += 1
            if "\n" in str(e).strip():
                stats["findings"].append({"case": k, "kind": "two-line error", "message": str(e)[:300]})
        except Timeout:
            stats["findings"].append({"case": k, "kind": f"over {CASE_SECONDS} s"})
        except BaseException as e:  # noqa: BLE001  (every other outcome is what this looks for)
            stats["findings"].append({"case": k, "kind": type(e).__name__, "message": str(e)[:300]})
        finally:
            signal.alarm(0)
        if len(stats["findings"]) >= 20:
            break
    report[name] = stats
with open(out_path, "w") as f:
    json.dump(report, f, indent=1)
