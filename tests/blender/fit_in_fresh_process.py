"""One fit in a fresh process, for the parity test: through the Fit operator (+ Export Fit
Results) or through core's FitSetup. (Fresh like `cli.py fit`: the last bits of BLAS sums can
depend on how a long-lived process has laid out its memory, and an MH chain diverges on them.)

    python fit_in_fresh_process.py operator|core MODEL IMAGE LANDMARKS OUT_DIR OPTIONS_JSON

IMAGE and LANDMARKS may each be several paths joined by "|": photos of one person, fitted jointly
(the operator: the panel's photo and More Photos); the RESULT line then holds each photo's
fit.rps document ("photos").
"""
import json
import os
import runpy
import sys

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
momo_prt = runpy.run_path(os.path.join(REPO, "cli.py"))["load_package"]()
mode, model, image, lms, out, values = sys.argv[1], *sys.argv[2:6], json.loads(sys.argv[6])

import bpy  # noqa: E402

from momo_prt.blender.images import read_image, write_png  # noqa: E402
from momo_prt.blender.props import option_key, switch_value  # noqa: E402
from momo_prt.core.fitting.problem.options import OPTION_SPECS, FitOptions  # noqa: E402
from momo_prt.core.fitting.running.outputs import write_fit_outputs  # noqa: E402
from momo_prt.core.fitting.problem.setup import FitSetup  # noqa: E402
from momo_prt.core.fitting.running.run import run_fit
from momo_prt.core.files.landmarks import read_tlms
from momo_prt.core.files.model_io import read_model

images, landmark_files = image.split("|"), lms.split("|")
image, lms = images[0], landmark_files[0]
if mode == "operator":
    momo_prt.register()
    bpy.ops.wm.read_factory_settings(use_empty=True)
    from momo_prt.operators import jobs
    jobs.LIVE_SECONDS = -1.0     # the live view at every step: looking at the fit must not change it
    specs = {s.name: s for s in OPTION_SPECS}
    bpy.ops.momo_prt.import_model(filepath=model)
    for more_image, more_lms in zip(images[1:], landmark_files[1:]):
        assert bpy.ops.momo_prt.photo_add() == {"FINISHED"}
        photo = bpy.context.scene.momo_prt.fit_photos[-1]
        photo.image, photo.landmarks = more_image, more_lms
    assert bpy.ops.momo_prt.fit(image=image, landmarks=lms,
                                **{option_key(specs[n]): switch_value(v) if specs[n].type is bool and specs[n].optional
                                   else v for n, v in values.items()}) == {"FINISHED"}
    obj = bpy.context.active_object
    if len(images) > 1:
        photos = [json.loads(ph["rps"]) for ph in json.loads(obj.momo_prt.fit_photos)]
        print("RESULT " + json.dumps({"inputs": json.loads(obj.momo_prt.fit_inputs), "photos": photos}))
    else:
        assert bpy.ops.momo_prt.export_fit(directory=out) == {"FINISHED"}
        print("RESULT " + json.dumps({"inputs": json.loads(obj.momo_prt.fit_inputs)}))
elif len(images) > 1:
    from momo_prt.core.files.params_io import to_json
    face = read_model(model)
    setups = [FitSetup(face, read_image(i), read_tlms(t, 2), FitOptions(**values)) for i, t in zip(images, landmark_files)]
    best = run_fit(setups).best
    print("RESULT " + json.dumps({"photos": [to_json(s.to_photo(q)) for s, q in zip(setups, best)]}))
else:
    setup = FitSetup(read_model(model), read_image(image), read_tlms(lms, 2), FitOptions(**values))
    write_fit_outputs(out, setup, run_fit(setup).best, write_png, model_uri=model)
    print("RESULT {}")
sys.stdout.flush()
os._exit(0)      # bpy 4.2's module teardown can crash after an operator run: the result is out already
