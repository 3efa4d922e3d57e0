"""`cli.py render`: render a model with render parameters, locally or with self-shadowing (PRT)."""
from __future__ import annotations

import os

from .common import blender_images, fail, floats, size
from ..core.files import strict_json


def add_parser(sub):
    s = sub.add_parser("render", help="render a model with render parameters (.rps) to a PNG")
    s.add_argument("model")
    s.add_argument("--params", required=True, help="render parameters, .rps JSON V1–V4")
    s.add_argument("--out", required=True, help="output PNG (RGBA; alpha = face mask)")
    s.add_argument("--landmarks-out", help="write the model landmarks as TLMS 2D (window pixels)")
    s.add_argument("--landmark-visibility", action="store_true",
                   help="mark landmarks hidden by the face as invisible (the reference marks all visible)")
    s.add_argument("--size", type=size, help="image size WxH (fits the .rps view into it, keeping the aspect)")
    s.add_argument("--shape", type=floats, default=None, help="shape coefficients (default: the .rps ones)")
    s.add_argument("--color", type=floats, default=None, help="colour coefficients (default: the .rps ones)")
    s.add_argument("--expression", type=floats, default=None, help="expression coefficients")
    s.add_argument("--transfer-model", help="render with self-shadowing (PRT) using this transfer model")
    s.set_defaults(func=run)


def run(args):
    from ..core.files import landmarks, model_io, params_io
    from ..core.files import transfer_model_io
    from ..core.render.renderer import MoMoRenderer, PRTRenderer
    images = blender_images("render")
    from ..core.files.output_set import check_fit_model
    model = model_io.read_model(args.model)
    params = params_io.read_rps(args.params)
    if args.shape is None and args.color is None and args.expression is None:
        check_fit_model(args.params, model, args.model)      # a fit's coefficients mean this model's face
    momo = params.momo
    if args.shape is not None:
        momo = momo.copy_with(shape=tuple(args.shape))
    if args.color is not None:
        momo = momo.copy_with(color=tuple(args.color))
    if args.expression is not None:
        momo = momo.copy_with(expression=tuple(args.expression))
    for name, values, rank in (("shape", momo.shape, model.shape.rank), ("color", momo.color, model.color.rank),
                               ("expression", momo.expression, model.ranks()["expression"])):
        if len(values) > rank:
            fail(f"{len(values)} {name} coefficients for a model with {rank} {name} components")
    params = params.with_momo(momo)
    if args.size:
        params = params.fit_to_image_size(*args.size)
    if args.transfer_model:
        renderer = PRTRenderer(model, transfer_model_io.read_transfer_model(args.transfer_model))
    else:
        renderer = MoMoRenderer(model)
    image = renderer.render(params)
    images.write_png(args.out, image)
    out = {"out": os.path.abspath(args.out), "width": params.image_size.width, "height": params.image_size.height,
           "face_pixels": int(image[..., 3].sum())}
    if args.landmarks_out:
        landmarks.write_tlms(args.landmarks_out, renderer.render_landmarks(params, occlusion=args.landmark_visibility))
        out["landmarks"] = os.path.abspath(args.landmarks_out)
    print(strict_json.dumps(out, "the result"))
    return 0
