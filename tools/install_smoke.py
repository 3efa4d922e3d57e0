"""Use an installed extension zip as a user would: install (unless already installed), enable,
import a model, render a target with the installed package and fit it with the Fit operator.

    BLENDER_USER_RESOURCES=$(mktemp -d) python tools/install_smoke.py ZIP MODEL.h5 WORKDIR
    blender --command extension install-file -r user_default -e ZIP      (a real Blender), then
    blender -b -P tools/install_smoke.py -- - MODEL.h5 WORKDIR           (ZIP "-": already installed)

Run with a Python that has ``bpy`` but not h5py, scipy or embreex, so that the bundled
wheels are what gets imported. Prints one line ``SMOKE {json}`` with what it found.
"""
import importlib
import json
import os
import sys

import bpy

argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else sys.argv[1:]
zip_path, model_path, work = argv[:3]
MODULE = "bl_ext.user_default.momo_prt"
out = {"python": list(sys.version_info[:2]), "blender": list(bpy.app.version)}
if zip_path != "-":
    result = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                       enable_on_install=True)
    out["operator_result"] = sorted(result)
modules = [a.module for a in bpy.context.preferences.addons]
out["enabled"] = MODULE in modules
if out["enabled"]:
    import numpy as np
    out["numpy"] = np.__version__
    import h5py
    import scipy
    out["h5py"], out["scipy"] = h5py.__file__, scipy.__file__
    try:
        import embreex
        out["embreex"] = embreex.__file__
    except ImportError:
        out["embreex"] = None
    raycast = importlib.import_module(MODULE + ".blender.raycast")
    out["ray_method"] = raycast.resolve_method("auto")
    caster = raycast._caster(out["ray_method"], [[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]])
    out["ray_hits"] = caster.hits([[0.2, 0.2, 1], [0.2, 0.2, 1]], [[0, 0, -1], [0, 0, 1]]).tolist()
    # (no factory reset here: it would also reset the preferences and disable the add-on)
    out["import_result"] = sorted(bpy.ops.momo_prt.import_model(filepath=model_path))
    obj = bpy.context.active_object
    out["object"] = obj.name if obj else None
    out["vertices"] = len(obj.data.vertices) if obj else 0
    out["face_module"] = type(obj.momo_prt).__module__ if obj else None

    # a target rendered by the installed package, then a short fit through the operator
    model_io = importlib.import_module(MODULE + ".core.files.model_io")
    params = importlib.import_module(MODULE + ".core.render.params")
    renderer = importlib.import_module(MODULE + ".core.render.renderer")
    landmarks = importlib.import_module(MODULE + ".core.files.landmarks")
    images = importlib.import_module(MODULE + ".blender.images")
    model = model_io.read_model(model_path).truncate(6, 6)
    L = np.zeros((9, 3))
    L[0], L[1] = [1.0, 0.9, 0.8], [0.3, 0.25, 0.2]
    truth = params.RenderParameter.default_square().with_image_size(params.ImageSize(96, 96)).with_pose(
        params.Pose(1.0, (10, -5, -1000), yaw=0.25)).with_environment_map(
        params.SphericalHarmonicsLight(L)).with_momo(params.MoMoInstance((1.0, -0.5, 0.5, 0, 0, 0)))
    r = renderer.MoMoRenderer(model)
    img = r.render(truth)
    img[..., 3] = 1.0
    os.makedirs(work, exist_ok=True)
    image_path, lms_path = os.path.join(work, "target.png"), os.path.join(work, "target.tlms")
    images.write_png(image_path, img)
    landmarks.write_tlms(lms_path, r.render_landmarks(truth))
    s = bpy.context.scene.momo_prt
    s.fit_shape_components, s.fit_color_components = 6, 6
    out["fit_result"] = sorted(bpy.ops.momo_prt.fit(image=image_path, landmarks=lms_path, iterations=150))
    p = obj.momo_prt
    out["fit_iterations"] = p.fit_iterations
    out["fit_landmark_error"] = p.fit_landmark_error
    out["fit_image_error"] = p.fit_image_error
    # the same fit in a worker process, as the modal Fit runs it: the installed package's core
    # with the extension's own wheels (h5py, scipy) on the worker's path
    client = importlib.import_module(MODULE + ".core.worker.client")
    inputs = importlib.import_module(MODULE + ".core.fitting.problem.inputs").FitInputs.from_json(p.fit_inputs)
    target = images.read_image(inputs.image)
    worker = client.Worker("fit", {"photos": [{"inputs": inputs.with_landmarks(inputs.read_landmarks()).as_dict(),
                                               "target": target}]})
    import time
    messages, deadline = [], time.monotonic() + 120
    while not worker.ended and time.monotonic() < deadline:
        messages += worker.poll(timeout=0.5)
    worker.close()
    out["worker_python"] = worker.python
    out["worker_last"] = messages[-1][0] if messages else None
    if messages and messages[-1][0] == "result":
        fitted = json.loads(p.fit_rps)
        out["worker_same_fit"] = (messages[-1][1]["best"][0]["pose"] == fitted["pose"]
                                  and messages[-1][1]["best"][0]["momo"]["shape"] == fitted["momo"]["shape"])
    else:
        out["worker_error"] = messages[-1] if messages else "no message"
    # the landmark detector of the installed package (its model files inside the zip), through
    # the Detect operator on a frontal render of the model at 256²
    det_models = importlib.import_module(MODULE + ".core.detection.models")
    out["face_models"] = det_models.models_dir()
    out["detect_unavailable"] = det_models.unavailable_reason()
    front = params.RenderParameter.default_square().with_image_size(params.ImageSize(256, 256)).with_pose(
        params.Pose(1.0, (0, 0, -900))).with_environment_map(params.SphericalHarmonicsLight(L))
    photo = renderer.MoMoRenderer(model_io.read_model(model_path)).render(front)
    photo[photo[..., 3] == 0, :3] = [0.35, 0.4, 0.45]
    photo[..., 3] = 1.0
    photo_path = os.path.join(work, "front.png")
    images.write_png(photo_path, photo)
    try:
        out["detect_result"] = sorted(bpy.ops.momo_prt.detect_landmarks(filepath=photo_path))
    except RuntimeError as e:
        out["detect_result"] = str(e)
    out["detected"] = len(importlib.import_module(MODULE + ".blender.photo_landmarks").read(bpy.context.scene))
print("SMOKE " + json.dumps(out))
