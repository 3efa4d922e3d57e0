"""A BFM-2017-sized model (53k vertices, 199/199/100 components) loads within the memory budget."""
import tracemalloc

import fake_bfm  # tools/, put on sys.path by tests/conftest.py
import numpy as np
import pytest

from momo_prt.core.files.model_io import read_model


@pytest.mark.slow
def test_full_size_load_peak_memory_within_3x(tmp_path):
    path = tmp_path / "bfm_sized.h5"
    fake_bfm.write_bfm_sized(path)
    tracemalloc.start()
    model = read_model(path)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert model.n_vertices == 53149 and model.n_triangles == 105694
    assert model.ranks() == {"shape": 199, "color": 199, "expression": 100}
    assert model.shape.basis.dtype == np.float32          # kept as stored, no float64 copy
    assert "center.nose.tip" in model.landmarks
    ratio = peak / fake_bfm.array_bytes()
    print(f"peak {peak / 2**20:.0f} MiB for {fake_bfm.array_bytes() / 2**20:.0f} MiB of arrays: {ratio:.2f}x")
    assert ratio <= 3.0
