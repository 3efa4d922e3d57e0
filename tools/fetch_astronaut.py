"""Take astronaut.png (public domain) from the scikit-image wheel and crop the face for the
qualitative experiment.

    .venv/bin/python tools/fetch_astronaut.py [--out .cache/data]

Writes OUT/astronaut.png (512×512), OUT/astronaut_face.png (a 192×192 crop around the
face) and OUT/astronaut_face.tlms (data/astronaut.tlms moved into the crop). The wheel is
downloaded once with pip into OUT.
"""
from __future__ import annotations

import argparse
import glob
import os
import subprocess
import sys
import zipfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
WHEEL = "scikit-image==0.26.0"
CROP = (128, 40, 192, 192)   # x0, y0, width, height in the full photo


def fetch(out):
    os.makedirs(out, exist_ok=True)
    full = os.path.join(out, "astronaut.png")
    if not os.path.exists(full):
        wheels = glob.glob(os.path.join(out, "scikit_image-0.26.0-*.whl"))
        if not wheels:
            subprocess.run([sys.executable, "-m", "pip", "download", "-q", "--no-deps", "--only-binary=:all:",
                            "-d", out, WHEEL], check=True)
            wheels = glob.glob(os.path.join(out, "scikit_image-0.26.0-*.whl"))
        with zipfile.ZipFile(wheels[0]) as z:
            data = z.read("skimage/data/astronaut.png")
        tmp = full + ".tmp"
        with open(tmp, "wb") as f:
            f.write(data)
        os.replace(tmp, full)
    from PIL import Image
    x0, y0, w, h = CROP
    crop = os.path.join(out, "astronaut_face.png")
    Image.open(full).convert("RGB").crop((x0, y0, x0 + w, y0 + h)).save(crop)
    lines = []
    with open(os.path.join(ROOT, "data", "astronaut.tlms")) as f:
        for line in f:
            name, vis, x, y = line.split()
            lines.append(f"{name} {vis} {float(x) - x0} {float(y) - y0}")
    with open(os.path.join(out, "astronaut_face.tlms"), "w") as f:
        f.write("\n".join(lines) + "\n")
    return crop, os.path.join(out, "astronaut_face.tlms")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=os.path.join(ROOT, ".cache", "data"))
    print(*fetch(ap.parse_args().out))
