"""Model I/O and Blender import benchmarks (docs/results.md, Speed).

    ./run bench model

Prints: load time and peak traced memory of a BFM-2017-sized file (53,149 vertices,
199/199/100 components); synthetic face build time per level; import-into-Blender
time and coefficient-slider update time for the 6k synthetic face and the 53k file.
"""
from __future__ import annotations

import os
import tracemalloc

import numpy as np
from _common import cache_dir, median_time, package

pkg = package()
from momo_prt.core.files.model_io import read_model

import fake_bfm  # noqa: E402


def main():
    d = cache_dir()
    big = os.path.join(d, "bfm_sized.h5")
    if not os.path.exists(big):
        fake_bfm.write_bfm_sized(big)
    med, times = median_time(lambda: read_model(big), repeat=5)
    tracemalloc.start()
    read_model(big)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    print(f"load 53k/199/199/100 file: median {med:.3f} s over {len(times)} runs "
          f"(min {min(times):.3f}); peak traced memory {peak / 2**20:.0f} MiB = "
          f"{peak / fake_bfm.array_bytes():.2f}x the arrays ({fake_bfm.array_bytes() / 2**20:.0f} MiB)")

    import bpy
    from momo_prt.blender.raycast import ambient_occlusion
    from momo_prt.core.model import synthetic
    for level, rep in (("low", 3), ("medium", 3), ("high", 1)):
        med, _ = median_time(lambda: synthetic.synthesize(level, 0, ambient_occlusion), repeat=rep, warmup=0)
        print(f"synthetic face, level {level:6s}: build {med:.2f} s (median of {rep})")
    face = os.path.join(d, "synth_medium")
    paths = synthetic.write_synthetic(face, "medium", 0, ambient_occlusion)

    pkg.register()
    from momo_prt.blender import faces
    for label, path in (("6k synthetic", paths["face"]), ("53k BFM-sized", big)):
        def do_import():
            bpy.ops.wm.read_factory_settings(use_empty=True)
            faces.forget_models()
            bpy.ops.momo_prt.import_model(filepath=path)
        med, _ = median_time(do_import, repeat=3, warmup=0)
        obj = bpy.context.active_object
        values = iter(np.linspace(-2, 2, 1000))

        def slide():
            obj.momo_prt.shape[0].value = float(next(values))
        smed, _ = median_time(slide, repeat=20, warmup=2)
        print(f"{label}: import into Blender {med:.3f} s (median of 3, includes reading the file); "
              f"slider update {smed * 1000:.1f} ms (median of 20)")


if __name__ == "__main__":
    main()
