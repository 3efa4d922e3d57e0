"""Landmark detection and fitting by photo size: the astronaut as a 512² photo, up-scaled into a
4000×3000 photo, and the 256² crop the fit of the large one works on.

    .venv/bin/python bench/photo_size.py [--repeat 3] [--iterations 1000]

Prints medians (s) of: detection on the image array (numpy TFLite runner), the CLI's
``landmarks detect`` end to end (Blender's image reader included), and ``cli.py fit`` end to end
on the 4000×3000 photo vs on its crop saved as a 256² image (same landmarks, moved into it).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from _common import REPO, cache_dir, median_time, package


def _cli(*args):
    t = time.perf_counter()
    r = subprocess.run([sys.executable, os.path.join(REPO, "cli.py"), *map(str, args)], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(r.stderr)
    return time.perf_counter() - t, r.stdout


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--iterations", type=int, default=1000)
    a = ap.parse_args()
    package()
    import numpy as np
    from PIL import Image
    import fetch_astronaut
    from momo_prt.core.detection import detector
    from momo_prt.core.files import landmarks as lmio
    from momo_prt.core.fitting.problem.photo_crop import PhotoCrop
    d = cache_dir()
    fetch_astronaut.fetch(os.path.join(REPO, ".cache", "data"))
    small = Image.open(os.path.join(REPO, ".cache", "data", "astronaut.png")).convert("RGB")
    big = Image.new("RGB", (4000, 3000), (40, 40, 40))
    big.paste(small.resize((2900, 2900), Image.BICUBIC), (800, 40))
    big_path = os.path.join(d, "astronaut_4000x3000.png")
    big.save(big_path)
    model_dir = os.path.join(d, "photo_size_model")
    if not os.path.exists(os.path.join(model_dir, "face.h5")):
        _cli("synth", "--out", model_dir, "--level", "low")
    model = os.path.join(model_dir, "face.h5")
    rows = {}
    for name, img in (("512x512", np.asarray(small)), ("4000x3000", np.asarray(big))):
        detector.detect(img)
        rows[f"detect array {name}"] = median_time(lambda img=img: detector.detect(img), a.repeat)[0]
    lms = os.path.join(d, "big.tlms")
    rows["cli landmarks detect 4000x3000"] = statistics.median(
        _cli("landmarks", "detect", big_path, "--out", lms, "--model", model)[0] for _ in range(a.repeat))
    # the crop the fit works on, as its own 256² photo with its landmarks
    pts = [l.point for l in lmio.read_tlms(lms, 2)]
    crop = PhotoCrop.around_landmarks(pts, 4000, 3000, 256)
    crop_img = crop.image(np.asarray(big, np.float64) / 255.0)
    crop_path = os.path.join(d, "astronaut_crop256.png")
    Image.fromarray((np.clip(crop_img, 0, 1) * 255).round().astype(np.uint8)).save(crop_path)
    crop_lms = os.path.join(d, "crop.tlms")
    lmio.write_tlms(crop_lms, crop.landmarks_to_crop(lmio.read_tlms(lms, 2)))
    fits = {}
    for name, img, l in (("4000x3000", big_path, lms), ("crop 256x256", crop_path, crop_lms)):
        times, out = [], None
        for _ in range(a.repeat):
            t, stdout = _cli("fit", model, "--image", img, "--landmarks", l, "--out", os.path.join(d, "fit_" + name[:4]),
                             "--iterations", a.iterations)
            times.append(t)
            out = json.loads(stdout)
        fits[name] = out
        rows[f"cli fit {name} ({a.iterations} it)"] = statistics.median(times)
    for k, v in rows.items():
        print(f"{k:40s} {v:8.3f} s")
    ratio = rows[f"cli fit 4000x3000 ({a.iterations} it)"] / rows[f"cli fit crop 256x256 ({a.iterations} it)"]
    print(f"fit 4000x3000 / fit of its crop: {ratio:.2f}×; landmark error: 4000x3000 "
          f"{fits['4000x3000']['landmark_error_photo_px']:.2f} photo px = {fits['4000x3000']['landmark_error_px']:.2f} "
          f"crop px; the crop alone {fits['crop 256x256']['landmark_error_px']:.2f} px")


if __name__ == "__main__":
    main()
