"""The live fit in the real Blender UI against the CLI (docs/results.md, The live fit in Blender's UI).

    ./run bench ui_fit [--iterations 10000] [--seed 0] [--repeat 3]
    MOMO_PRT_BLENDER=tools/blender-debian13 MOMO_PRT_XVFB_RUN=tools/xvfb-run-debian13 ./run bench ui_fit

For one target (the low synthetic face, 1,520 vertices, 160×160, 10 shape + 10 colour
components) and one seed it runs, with the same Blender binary: the CLI fit
(``blender -b -P cli.py -- fit``, image-chain seconds from its summary) and the modal fit in
the real UI under Xvfb (``bench/ui_fit_session.py``: the Fit operator as the button starts
it). Prints the image-chain iterations/s of both and their ratio (medians over ``--repeat``
runs), the live view's update rate, how long Blender takes to handle a real key press during
the fit (keys sent at random moments by a separate process), how long ESC takes to end a fit, and whether both gave the same fit.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile

from _common import REPO, cache_dir, package

package()
import numpy as np  # noqa: E402

from momo_prt.core.files.landmarks import write_tlms
from momo_prt.core.files.model_io import read_model
from momo_prt.core.files.params_io import from_json, read_rps
from momo_prt.core.files.png import write_png
from momo_prt.core.synthetic import photo_target


def blender_run(blender, args, env=None, timeout=900):
    r = subprocess.run([blender, *map(str, args)], capture_output=True, text=True, env=env, timeout=timeout)
    if r.returncode != 0:
        sys.exit(f"blender failed ({r.returncode}): {' '.join(map(str, args))}\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    return r


def make_target(work, blender):
    model_path = os.path.join(work, "face.h5")
    if not os.path.exists(model_path):
        blender_run(blender, ["-b", "--factory-startup", "-P", os.path.join(REPO, "cli.py"), "--", "synth",
                              "--out", work, "--level", "low"])
    img, landmarks, _ = photo_target(read_model(model_path))
    image, tlms = os.path.join(work, "target.png"), os.path.join(work, "target.tlms")
    write_png(image, img)
    write_tlms(tlms, landmarks)
    return model_path, image, tlms


def cli_fit(blender, model, image, tlms, iterations, seed, out):
    blender_run(blender, ["-b", "--factory-startup", "-P", os.path.join(REPO, "cli.py"), "--", "fit", model,
                          "--image", image, "--landmarks", tlms, "--out", out, "--iterations", iterations,
                          "--seed", seed, "--landmark-iterations", 200, "--shape-components", 10,
                          "--color-components", 10])
    with open(os.path.join(out, "summary.json")) as f:
        summary = json.load(f)
    return iterations / summary["image_chain_seconds"], read_rps(os.path.join(out, "fit.rps"))


def ui_fit(blender, xvfb_run, empty, scripts, model, image, tlms, iterations, seed, out_json, screen, aa):
    env = dict(os.environ, BLENDER_USER_SCRIPTS=scripts)
    if aa == "plain":                     # Fast Live View off (it is on by default)
        env["MOMO_BENCH_FAST_VIEW"] = "0"
    elif aa != "default":
        env["MOMO_BENCH_VIEWPORT_AA"] = aa
    cmd = [xvfb_run, "-a", "-s", f"-screen 0 {screen}x24", blender, "--factory-startup", empty, "-P",
           os.path.join(REPO, "bench", "ui_fit_session.py"), "--", model, image, tlms, str(iterations), str(seed), out_json]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=1800)
    if not os.path.exists(out_json):
        sys.exit(f"the UI session failed ({r.returncode}):\n{r.stdout[-3000:]}{r.stderr[-3000:]}")
    with open(out_json) as f:
        log = json.load(f)
    shutil.copy(out_json, os.path.join(cache_dir(), "ui_fit", "last_session.json"))
    for path in (out_json, out_json + ".keys", out_json + ".esc"):
        if os.path.exists(path):
            os.remove(path)
    image_samples = [(t, int(s.rsplit(" ", 1)[-1].split("/")[0])) for t, s, _ in log["samples"] if s.startswith("fitting")]
    t0, k0 = image_samples[0]
    rate = (log["fit_iterations"] - k0) / (log["t_end"] - t0)
    updates = [t for t in log["mesh_updates"] if t0 <= t <= log["t_end"]]
    gaps = np.diff(updates) if len(updates) > 1 else np.array([np.nan])
    latencies = []
    for sent in log["keys_sent"]:
        handled = [h for h in log["keys_handled"] if h >= sent]
        if handled:
            latencies.append(handled[0] - sent)
    return {"rate": rate, "live_hz": len(updates) / (log["t_end"] - t0), "live_gap_median": float(np.median(gaps)),
            "live_gap_max": float(np.max(gaps)), "keys_sent": len(log["keys_sent"]), "key_latencies": latencies,
            "esc_seconds": log["esc_seconds"], "esc_own_seconds": log.get("esc_own_seconds", float("nan")), "esc_kept_iterations": log["esc_kept_iterations"],
            "params": from_json(json.loads(log["fit_rps"])), "version": log["version"], "aa": log["viewport_aa"]}


def same_fit(a, b):
    return (a.pose == b.pose and a.camera == b.camera and a.environment_map == b.environment_map
            and tuple(a.momo.shape) == tuple(b.momo.shape) and tuple(a.momo.color) == tuple(b.momo.color))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--iterations", type=int, default=10000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--configs", default="1600x1000:default,1600x1000:plain,1024x640:default,1024x640:plain",
                    help="comma-separated SCREEN:VIEW (Xvfb screen size; 'default': Blender's and the add-on's "
                         "defaults, i.e. Fast Live View on; 'plain': Fast Live View off; or Blender's viewport "
                         "anti-aliasing preference: OFF, FXAA, 5, 8, ...)")
    args = ap.parse_args()
    blender = os.environ.get("MOMO_PRT_BLENDER") or shutil.which("blender")
    xvfb_run = os.environ.get("MOMO_PRT_XVFB_RUN") or shutil.which("xvfb-run")
    if not blender or not xvfb_run or not shutil.which("xdotool"):
        sys.exit("needs blender, xvfb-run and xdotool (./run setup)")
    work = os.path.join(cache_dir(), "ui_fit")
    os.makedirs(work, exist_ok=True)
    model, image, tlms = make_target(work, blender)
    configs = [c.split(":") for c in args.configs.split(",")]
    tmp = tempfile.mkdtemp(prefix="momo_ui_fit_")
    rows = []
    try:
        empty = os.path.join(tmp, "empty.blend")
        blender_run(blender, ["-b", "--factory-startup", "--python-expr",
                              f"import bpy; bpy.ops.wm.save_as_mainfile(filepath={empty!r})"])
        scripts = os.path.join(tmp, "scripts")
        os.makedirs(os.path.join(scripts, "addons"))
        os.symlink(REPO, os.path.join(scripts, "addons", "momo_prt"))
        for screen, aa in configs:
            cli_rates, uis, same = [], [], []
            for k in range(args.repeat):
                rate, cli_params = cli_fit(blender, model, image, tlms, args.iterations, args.seed,
                                           os.path.join(tmp, "cli"))
                cli_rates.append(rate)
                ui = ui_fit(blender, xvfb_run, empty, scripts, model, image, tlms, args.iterations, args.seed,
                            os.path.join(tmp, "ui.json"), screen, aa)
                uis.append(ui)
                same.append(same_fit(ui["params"], cli_params))
                print(f"{screen} AA {ui['aa']}, run {k + 1}: CLI {rate:.0f} it/s, modal {ui['rate']:.0f} it/s "
                      f"({ui['rate'] / rate:.2f}×), live {ui['live_hz']:.1f} Hz, key latency max "
                      f"{1000 * max(ui['key_latencies'] or [np.nan]):.0f} ms, ESC {1000 * ui['esc_seconds']:.0f} ms "
                      f"(its handling {1000 * ui['esc_own_seconds']:.0f} ms), "
                      f"same fit: {same[-1]}", flush=True)
            cli, modal = statistics.median(cli_rates), statistics.median(u["rate"] for u in uis)
            lat = [x for u in uis for x in u["key_latencies"]]
            rows.append((f"{screen}", uis[0]["aa"], cli, modal, modal / cli,
                         statistics.median(u["live_hz"] for u in uis), 1000 * statistics.median(lat),
                         1000 * float(np.percentile(lat, 90)), 1000 * max(lat), len(lat),
                         1000 * statistics.median(u["esc_seconds"] for u in uis), all(same)))
            version = uis[0]["version"]
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"\nBlender {'.'.join(map(str, version))} under Xvfb, {os.cpu_count()} CPUs, {args.iterations} image-chain "
          f"iterations, seed {args.seed}; medians of {args.repeat} runs")
    print("| screen | viewport AA | CLI it/s | modal it/s | ratio | live view Hz | key press median / 90 % / max ms (n) "
          "| ESC ms | same fit |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r[0]} | {r[1]} | {r[2]:.0f} | {r[3]:.0f} | {r[4]:.2f}× | {r[5]:.1f} | {r[6]:.0f} / {r[7]:.0f} / {r[8]:.0f} ({r[9]}) "
              f"| {r[10]:.0f} | {'yes' if r[11] else 'no'} |")


if __name__ == "__main__":
    main()
