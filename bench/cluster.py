"""The quantitative experiment on a local Dask cluster vs the local process pool.

    .venv/bin/python bench/cluster.py [--targets 8] [--iterations 300] [--repeat 2]

Wall time (median of --repeat) of `cli.py experiment quantitative` on the built-in low face:
--jobs 1 (one process), --jobs 2 (the fork pool), --cluster local:2 and local:4 (Dask worker
processes, one thread each, started by the run: their start-up is included), each from an empty
output folder. Per-task overhead: the same with --iterations 0 (a target's fit costs ~nothing),
cluster minus local, per task.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from _common import REPO, package


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--targets", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    package()
    import numpy as np
    from momo_prt.core.prt import transfer as tr
    from momo_prt.core.synthetic import write_synthetic
    from momo_prt.core.files.transfer_model_io import write_transfer_model
    from momo_prt.core.prt.transfer_model import build
    from momo_prt.core.files.model_io import read_model
    d = tempfile.mkdtemp(prefix="bench_cluster_")
    paths = write_synthetic(d, "low", 0, lambda p, t, n: 0.75 + 0.25 * np.tanh(n[:, 2]))
    tm = build(read_model(paths["deluminated"]), 3, 6, lambda p, t, n: tr.unoccluded_transfer(n, 3) * 0.9,
               backend="analytic")
    write_transfer_model(tm, os.path.join(d, "tm.h5"))
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")

    def run(extra, iterations, targets):
        out = tempfile.mkdtemp(dir=d)
        t = time.perf_counter()
        r = subprocess.run([sys.executable, os.path.join(REPO, "cli.py"), "experiment", "quantitative", "--model",
                            paths["face"], "--deluminated", paths["deluminated"], "--transfer-model",
                            os.path.join(d, "tm.h5"), "--targets", str(targets), "--candidates", "20",
                            "--iterations", str(iterations), "--out", out, *extra],
                           capture_output=True, text=True, env=env)
        if r.returncode:
            raise SystemExit(r.stderr)
        return time.perf_counter() - t, open(os.path.join(out, "metrics.csv")).read()

    configs = {"local, 1 process": ["--jobs", "1"], "local pool, 2 processes": ["--jobs", "2"],
               "Dask local:2": ["--cluster", "local:2"], "Dask local:4": ["--cluster", "local:4"]}
    rows, reference = {}, None
    for name, extra in configs.items():
        times = []
        for _ in range(a.repeat):
            t, metrics = run(extra, a.iterations, a.targets)
            times.append(t)
            reference = reference or metrics
            assert metrics == reference, f"{name}: other results"
        rows[name] = statistics.median(times)
    base = rows["local, 1 process"]
    print(f"{a.targets} targets × 2 methods, {a.iterations} iterations, OPENBLAS_NUM_THREADS=1 (all results equal)")
    print("| run | wall (s) | speed-up vs 1 process |")
    print("|---|---|---|")
    for name, t in rows.items():
        print(f"| {name} | {t:.1f} | {base / t:.2f}× |")
    t_local, _ = run(["--jobs", "1"], 0, a.targets)
    t_dask, _ = run(["--cluster", "local:2"], 0, a.targets)
    print(f"per-task overhead (--iterations 0, {a.targets} tasks): local {t_local:.1f} s, Dask local:2 {t_dask:.1f} s "
          f"(incl. starting the cluster): {(t_dask - t_local) / a.targets:.2f} s per task")
    print(json.dumps(rows))


if __name__ == "__main__":
    main()
