"""`cli.py texture`: the photo and de-lit albedo textures of a fit, and the textured face as OBJ + MTL and glTF."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from .common import blender_images, deferred_interrupt, fail
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("texture", help="UV textures of a fit: the photo projected, and the albedo with the light "
                                       "(and self-shadowing) divided out; OBJ + MTL and glTF of the textured face")
    s.add_argument("model", help="the model that was fitted (with PRT: the deluminated model)")
    s.add_argument("--fit", required=True, action="append",
                   help="the fit's render parameters of the whole photo (DIR/fit.rps); several --fit/--image pairs "
                        "(a joint fit's DIR/photo_NN/fit.rps): one texture blended from all the photos")
    s.add_argument("--image", required=True, action="append", help="the photo that was fitted (full resolution)")
    s.add_argument("--out", required=True, help="output folder (texture_photo.png, texture_albedo.png, face.obj, "
                                                "face.mtl, face.glb)")
    s.add_argument("--size", type=int, default=1024, help="texture size in texels per side (default 1024)")
    s.add_argument("--transfer-model", help="de-light with self-shadowing (PRT): also writes the local de-lit "
                                            "texture and their difference")
    s.add_argument("--segmentation", action=argparse.BooleanOptionalAction, default=True,
                   help="where a fit has its occlusion segmentation beside it (DIR/segmentation.png, from "
                        "fit --segmentation), leave what it calls non-face (hair, glasses, a hand) out of the "
                        "textures: filled from the fitted model instead (default: on)")
    s.set_defaults(func=run)


def run(args):
    """texture MODEL --fit fit.rps --image PHOTO --out DIR: the photo and de-lit albedo textures
    in the model's UV layout, and the textured face as OBJ + MTL and glTF."""
    from ..core.files import model_io, params_io
    from ..core.files.output_set import OutputSet, check_fit_model
    from ..core.files import transfer_model_io
    from ..core.texture import asset_export, photo_texture
    from ..core.texture.uv import layout_for
    images = blender_images("texture")
    if args.size <= 0:
        fail(f"--size must be a positive number of texels, got {args.size}")
    t0 = time.perf_counter()
    if len(args.fit) != len(args.image):
        fail(f"{len(args.fit)} --fit and {len(args.image)} --image: give them in pairs, in order")
    options = photo_texture.TextureOptions(size=args.size)
    model = model_io.read_model(args.model)
    fits = [params_io.read_rps(f) for f in args.fit]
    for f, params in zip(args.fit, fits):
        photo_texture.check_fit_for_model(model, params, f"{f}")
        check_fit_model(f, model, args.model)
    photos = [images.read_image(i) for i in args.image]
    for k, (f, i, params, photo) in enumerate(zip(args.fit, args.image, fits, photos), 1):
        W, H = params.image_size.width, params.image_size.height
        if (photo.shape[1], photo.shape[0]) != (W, H):
            fail(f"{f}: the fit of a {W}×{H} image, but its --image {i} is {photo.shape[1]}×{photo.shape[0]}"
                 + (f" (pair {k}: give each --fit with its own --image, in order)" if len(fits) > 1 else
                    " (use the fit's whole-photo parameters, fit.rps)"))
    masks = [segmentation_beside(f, photo, images) if args.segmentation else None for f, photo in zip(args.fit, photos)]
    tm = None
    if args.transfer_model:
        tm = transfer_model_io.read_transfer_model(args.transfer_model)
    one = len(fits) == 1
    with OutputSet(args.out, "texture", {"size": args.size}, model=model,
                   inputs={"model": os.path.abspath(args.model),
                           "fit": os.path.abspath(args.fit[0]) if one else [os.path.abspath(f) for f in args.fit],
                           "image": os.path.abspath(args.image[0]) if one else [os.path.abspath(i) for i in args.image]},
                   need_bytes=asset_export.estimated_bytes(model, args.size)) as outputs:
        uv = layout_for(model, args.model)
        result = photo_texture.bake_several(model, fits, photos, uv, tm, options,
                                            masks if any(m is not None for m in masks) else None)
        strict_json.dumps(result.stats, "the result")        # checked before anything is put in place
        with deferred_interrupt() as interrupted:
            paths = asset_export.write_textured_face(outputs.folder, model, fits[0], uv, result)
            out, note = outputs.commit()
    paths = {k: os.path.join(out, os.path.relpath(v, outputs.folder)) for k, v in paths.items()}
    if note:
        print(f"note: {note}", file=sys.stderr)
    print(strict_json.dumps({"out": out, "files": paths, "delighting": "prt" if tm is not None else "local",
                             "segmentations": sum(m is not None for m in masks),
                      **result.stats, "seconds": round(time.perf_counter() - t0, 3)}, "the result"))
    return 130 if interrupted() else 0


def segmentation_beside(fit_path, photo, images):
    """The occlusion segmentation a fit wrote beside ``fit_path`` (segmentation.png, mapped to the
    whole photo through summary.json's crop), as P(face) over ``photo``'s pixels; None without one."""
    from ..core.fitting.problem.segmentation import photo_face_probability
    folder = os.path.dirname(os.path.abspath(fit_path))
    path = os.path.join(folder, "segmentation.png")
    if not os.path.exists(path):
        return None
    seg = images.read_image(path)
    crop = None
    summary = os.path.join(folder, "summary.json")
    if os.path.exists(summary):
        try:
            with open(summary, encoding="utf-8") as f:
                crop = json.load(f).get("crop")
        except (OSError, ValueError, AttributeError) as e:
            fail(f"{summary}: cannot read the fit's crop for {path} ({e})")
    try:
        return photo_face_probability(seg[..., 0], crop, photo.shape[1], photo.shape[0])
    except (ValueError, KeyError, TypeError) as e:
        fail(f"{path}: {e}")
