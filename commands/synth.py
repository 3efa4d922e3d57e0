"""`cli.py synth`: write the built-in synthetic face (face.h5 and face_deluminated.h5)."""
from __future__ import annotations

import argparse
import sys
import time
from ..core.files import strict_json



def add_parser(sub):
    s = sub.add_parser("synth", help="write the built-in synthetic face (face.h5, face_deluminated.h5)")
    s.add_argument("--out", required=True, help="output folder")
    s.add_argument("--level", choices=("low", "medium", "high"), default="medium",
                   help="mesh resolution: ~1.5k, ~6k or ~24k vertices (default medium)")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--dense-landmarks", action=argparse.BooleanOptionalAction, default=True,
                   help="store where the landmark detector's face-mesh points lie on the face (mediapipe.NNN), "
                        "as convert does (default on)")
    s.add_argument("--skin-tones", action=argparse.BooleanOptionalAction, default=False,
                   help="a colour model whose first three modes are human skin tones (the Monk scale in the hue of "
                        "measured facial skin: every skin within 2σ); off: the colour model whose brightness mode "
                        "is 7.5 %% (default off; docs/models.md)")
    s.set_defaults(func=run)


def run(args):
    from ..blender import baking, raycast
    from ..core import synthetic
    baking.require_ray_casting()
    t0 = time.perf_counter()
    notes = []

    def dense(model):
        from ..core.detection.correspondence import with_dense_landmarks_if_possible
        model, note = with_dense_landmarks_if_possible(model)
        notes.append(note)
        return model
    paths = synthetic.write_synthetic(args.out, args.level, args.seed, raycast.ambient_occlusion,
                                      dense if args.dense_landmarks else None, args.skin_tones)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    print(strict_json.dumps({**paths, "level": args.level, "seed": args.seed, "skin_tones": args.skin_tones,
                      "seconds": round(time.perf_counter() - t0, 3)}, "the result"))
    return 0
