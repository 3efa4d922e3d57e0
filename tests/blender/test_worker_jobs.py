"""Long jobs in a worker process against the same jobs in this process (the bpy wheel)."""
import time

import h5py
import numpy as np


def test_transfer_model_built_in_a_worker_equals_the_build_with_blenders_embree_caster(synthetic_low, tmp_path,
                                                                                       require):
    from momo_prt.blender import baking
    from momo_prt.core.prt import embree
    from momo_prt.core.files.model_io import read_model
    from momo_prt.core.prt.transfer_model import build_file_steps
    from momo_prt.core.worker.client import Worker
    from momo_prt.core.steps import run_steps
    require(embree.available(), "the embreex wheel is not installed")
    model_path = str(synthetic_low["face"])
    here_path, there_path = str(tmp_path / "here.h5"), str(tmp_path / "there.h5")
    here = run_steps(build_file_steps(read_model(model_path), 3, 5,
                                      baking.bake_function("bvh", 64, 3, method="embree"), here_path, 3, 64, "bvh",
                                      None, model_path))
    w = Worker("transfer_model", {"model": model_path, "n_components": 3, "n_shapes": 5, "bands": 3, "samples": 64,
                                  "backend": "bvh", "cache_dir": None, "model_file": model_path, "path": there_path})
    msgs, deadline = [], time.monotonic() + 300
    while not w.ended:
        assert time.monotonic() < deadline
        msgs += w.poll(timeout=0.5)
    assert msgs[-1][0] == "result", msgs[-1]
    there = msgs[-1][1]
    assert [m[1:3] for m in msgs if m[0] == "progress"] == [(i, 7) for i in range(1, 8)]   # 5 + 2 held out
    assert there == {**here, "path": there_path}
    with h5py.File(here_path) as a, h5py.File(there_path) as b:
        names = []
        a.visititems(lambda name, obj: names.append(name) if isinstance(obj, h5py.Dataset) else None)
        assert names and all(name in b for name in names)
        for name in names:
            np.testing.assert_array_equal(a[name][()], b[name][()], err_msg=name)
