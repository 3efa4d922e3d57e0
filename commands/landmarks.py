"""`cli.py landmarks`: landmarks of a photo (``landmarks detect``), named as the model names them."""
from __future__ import annotations

import os
import time

from .common import blender_images, fail
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("landmarks", help="landmarks of a photo: detect them (offline, MediaPipe's models)")
    lsub = s.add_subparsers(dest="landmarks_command", metavar="ACTION")
    lsub.required = True
    d = lsub.add_parser("detect", help="detect a face's landmarks and write them as TLMS 2D (pixels)")
    d.add_argument("image", help="the photo (PNG/JPEG; grey, RGB(A), 8/16-bit)")
    d.add_argument("--out", required=True, help="output TLMS 2D file")
    d.add_argument("--model", help="keep only the landmark names this model (HDF5) has")
    d.add_argument("--face", type=int, default=0, help="which face when there are several: 0 = the largest (default)")
    d.set_defaults(func=run)


def run(args):
    """landmarks detect IMG --out L.tlms: the photo's landmarks, named as the model names them."""
    from ..core.detection import detector
    from ..core.files import landmarks, model_io
    if args.face < 0:
        fail(f"--face must be 0 or more (0 = the largest face), got {args.face}")
    images = blender_images("landmarks detect")
    names = None
    if args.model:
        names = set(model_io.read_model(args.model).landmarks)
    t0 = time.perf_counter()
    image = images.read_image(args.image)
    faces = detector.detect_all(image, names, source=args.image)
    if not faces:
        fail(f"{args.image}: no face found")
    if args.face >= len(faces):
        fail(f"{args.image}: --face {args.face} asked for, but {len(faces)} found (0 = the largest)")
    face = faces[args.face]
    if not face.landmarks:
        fail(f"{args.image}: the face was found, but {args.model} has none of the detectable landmark names")
    landmarks.write_tlms(args.out, face.tlms())
    out = {"out": os.path.abspath(args.out), "faces": len(faces), "face": args.face,
           "box": [round(float(v), 2) for v in face.box], "score": round(face.score, 4),
           "presence": round(face.presence, 4), "landmarks": len(face.landmarks),
           "not_visible": [l.name for l in face.landmarks if not l.visible],
           "confidence": {l.name: round(l.confidence, 3) for l in face.landmarks},
           "seconds": round(time.perf_counter() - t0, 3)}
    if names is not None:
        missing = names - {l.name for l in face.landmarks}
        # a converted model's unnamed iBUG points (ibug68.NN: the jaw contour, …) as one count
        out["model_names_not_detectable"] = sorted(n for n in missing if not n.startswith("ibug68."))
        if any(n.startswith("ibug68.") for n in missing):
            out["model_ibug68_points_not_detectable"] = sum(n.startswith("ibug68.") for n in missing)
    print(strict_json.dumps(out, "the result"))
    return 0
