"""MoMo HDF5 reading/writing and model maths against the scalismo-faces test files."""
import json
import shutil

import h5py
import numpy as np
import pytest

from momo_prt.core.errors import ModelFileError, MomoError
from momo_prt.core.model.morphable import MorphableModel, PCAModel
from momo_prt.core.files.model_io import model_info, read_model, write_model


@pytest.fixture(scope="module")
def momo(scalismo_data):
    return read_model(scalismo_data / "random-momo.h5")


@pytest.fixture(scope="module")
def l4(scalismo_data):
    return read_model(scalismo_data / "random-l4.h5")


# -- the reference files -------------------------------------------------------------------

def test_random_momo_sizes_and_landmarks(momo):
    assert (momo.n_vertices, momo.n_triangles) == (25, 32)
    assert momo.ranks() == {"shape": 10, "color": 10, "expression": 10}
    assert momo.shape.noise_variance == pytest.approx(0.1)
    # JSON coordinates differ from the float32 vertices by ~1e-7: matched by nearest vertex
    assert sorted(momo.landmarks) == sorted(["69hsGX0vL4", "zUAfXHdZyU", "xSW8ywne0O", "4aXbBvmcfl", "0s2kuFNgfT"])
    for lm in momo.landmarks.values():
        assert np.linalg.norm(momo.points[lm.vertex] - lm.point) < 1e-5


def test_random_momo_values_stated_by_the_reference(momo):
    neutral = momo.neutral()
    np.testing.assert_allclose(neutral.shape_points([1.0, -0.5])[0], [-0.6248531, 1.4496640, -0.0476512], atol=2e-6)
    np.testing.assert_allclose(momo.mean().points[0], [-1.4954108, 2.2539809, -1.4542461], atol=2e-6)
    np.testing.assert_allclose(neutral.shape.variance[:2], [1.4443191, 1.6380277], rtol=1e-6)
    a = neutral.coefficients(neutral.shape_points([1.0, -0.5]), neutral.colors()).shape
    np.testing.assert_allclose(a[:3], [0.9352465, -0.4712318, 0.0], atol=2e-6)


def test_random_l4_legacy_statismo_file(l4):
    assert (l4.n_vertices, l4.n_triangles) == (1529, 3044)      # uint32 cells accepted
    assert l4.ranks() == {"shape": 19, "color": 19, "expression": 0}
    assert l4.shape.noise_variance == pytest.approx(0.01234, rel=1e-6)
    assert l4.color.noise_variance == pytest.approx(0.02345, rel=1e-6)
    assert len(l4.landmarks) == 60 and not l4.warnings
    for name in ("center.nose.tip", "right.eye.corner_outer", "left.eye.corner_outer",
                 "right.lips.corner", "left.lips.corner"):
        assert name in l4.landmarks
    tip = l4.landmarks["center.nose.tip"]
    np.testing.assert_allclose(l4.points[tip.vertex], tip.point, atol=1e-4)
    assert l4.triangles.min() == 0 and l4.triangles.max() == 1528


def test_orthonormal_basis_and_zero_padding(l4):
    U = np.asarray(l4.shape.basis, np.float64)
    np.testing.assert_allclose(U.T @ U, np.eye(19), atol=1e-5)
    np.testing.assert_array_equal(l4.shape_points([0.3]), l4.shape_points([0.3] + [0.0] * 18))
    with pytest.raises(MomoError, match="20 coefficients"):
        l4.shape.instance_vector(np.zeros(20))
    with pytest.raises(MomoError, match="empty"):
        l4.shape.instance_vector([])


def test_instance_formula_against_explicit_computation(l4):
    a = np.linspace(-2, 2, 19)
    expected = (l4.shape.mean + np.asarray(l4.shape.basis, np.float64) @ (np.sqrt(l4.shape.variance) * a))
    np.testing.assert_allclose(l4.shape_points(a).ravel(), expected, atol=1e-3)


def test_ppca_projection_shrinks_and_zero_noise_recovers(l4):
    a = np.random.default_rng(3).standard_normal(19)
    inst = l4.instance(a, a)
    c = l4.coefficients(inst.points, inst.colors)
    lam = l4.shape.variance
    np.testing.assert_allclose(c.shape, lam / (lam + l4.shape.noise_variance) * a, rtol=1e-4, atol=1e-5)
    exact = PCAModel(l4.shape.mean, l4.shape.basis, l4.shape.variance, 0.0)
    np.testing.assert_allclose(exact.coefficients(exact.instance_vector(a)), a, atol=1e-4)


def test_joint_shape_expression_projection_matches_regularised_least_squares(momo):
    rng = np.random.default_rng(5)
    s, e = rng.standard_normal(10), rng.standard_normal(10)
    inst = momo.instance(s, np.zeros(10), e)
    got = momo.coefficients(inst.points, inst.colors)
    W = np.hstack([np.asarray(momo.shape.basis, np.float64) * momo.shape.std,
                   np.asarray(momo.expression.basis, np.float64) * momo.expression.std])
    reg = momo.shape.noise_variance + momo.expression.noise_variance
    x = inst.points.ravel() - momo.shape.mean - momo.expression.mean
    # argmin |Wα − x|² + reg |α|², solved by an augmented least-squares system
    A = np.vstack([W, np.sqrt(reg) * np.eye(20)])
    b = np.concatenate([x, np.zeros(20)])
    ref = np.linalg.lstsq(A, b, rcond=None)[0]
    np.testing.assert_allclose(np.concatenate([got.shape, got.expression]), ref, atol=1e-5)


def test_truncate_neutral_sample(momo):
    t = momo.truncate(5, 4, 3)
    assert t.ranks() == {"shape": 5, "color": 4, "expression": 3}
    assert momo.neutral().expression is None
    with pytest.raises(MomoError):
        momo.truncate(11, 1)
    c1, c2 = momo.sample(np.random.default_rng(1)), momo.sample(np.random.default_rng(1))
    np.testing.assert_array_equal(c1.shape, c2.shape)
    assert c1.expression.size == 10


def test_model_info(momo):
    info = model_info(momo)
    assert info["vertices"] == 25 and info["components"]["expression"] == 10
    assert info["version"]["shape"] == "0.9"
    json.dumps(info)


# -- writing ----------------------------------------------------------------------------------

def test_write_read_round_trip_is_identical(momo, tmp_path):
    out = tmp_path / "rt.h5"
    write_model(momo, out)
    back = read_model(out)
    for name in ("shape", "color", "expression"):
        a, b = getattr(momo, name), getattr(back, name)
        np.testing.assert_array_equal(a.mean, b.mean)
        np.testing.assert_array_equal(a.basis, b.basis)
        np.testing.assert_array_equal(a.variance, b.variance)
        assert a.noise_variance == b.noise_variance
    np.testing.assert_array_equal(momo.points, back.points)
    np.testing.assert_array_equal(momo.triangles, back.triangles)
    assert back.landmarks == momo.landmarks


def test_written_layout_is_what_scalismo_reads(momo, tmp_path):
    out = tmp_path / "layout.h5"
    write_model(momo, out)
    with h5py.File(out, "r") as f:
        for sub in ("shape", "color", "expression"):
            assert f[f"{sub}/model/mean"].dtype == np.float32
            assert f[f"{sub}/model/pcaBasis"].dtype == np.float32
            assert f[f"{sub}/model/pcaBasis"].shape == (75, 10)
            assert f[f"{sub}/model/noiseVariance"].shape == (1,)
            assert f[f"{sub}/representer/cells"].dtype == np.int32
            assert f[f"{sub}/representer/cells"].shape == (3, 32)
            assert f[f"{sub}/representer/points"].shape == (3, 25)
            for v in ("majorVersion", "minorVersion"):
                ds = f[f"{sub}/version/{v}"]
                assert ds.shape == () and ds.dtype == np.int32
            assert f[f"{sub}/representer"].attrs["datasetType"] == b"POLYGON_MESH"
        assert f["shape/representer"].attrs["name"] == b"gravis::MeshShapeRepresenter"
        lm = f["metadata/landmarks/json"]
        assert lm.shape == ()
        parsed = json.loads(lm[()])
        assert {d["id"] for d in parsed} == set(momo.landmarks)


def test_writes_are_atomic(momo, tmp_path):
    out = tmp_path / "keep.h5"
    write_model(momo, out)
    before = out.read_bytes()

    class Boom(Exception):
        pass

    broken = MorphableModel(momo.points, momo.triangles, momo.shape, momo.color, None, {})
    import momo_prt.core.files.model_io as mio
    original = mio._write_sub
    try:
        def fail(*a, **k):
            raise Boom()
        mio._write_sub = fail
        with pytest.raises(Boom):
            write_model(broken, out)
    finally:
        mio._write_sub = original
    assert out.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["keep.h5"]


@pytest.mark.parametrize("edit, field", [
    (lambda m: m.points.__setitem__((0, 0), 1e60), "shape/representer/points"),            # finite float64, inf float32
    (lambda m: m.color.mean.__setitem__(0, 1e100), "color/model/mean"),
    (lambda m: m.shape.variance.__setitem__(0, np.nan), "shape/model/pcaVariance"),
], ids=["vertex-1e60", "mean-1e100", "variance-nan"])
def test_a_model_that_cannot_be_stored_leaves_the_earlier_file_intact(momo, tmp_path, edit, field):
    """Values finite in float64 but not in the float32 the file holds are refused before anything
    is written, naming the dataset; the earlier file stays byte for byte, no temporary file left."""
    import copy
    out = tmp_path / "keep.h5"
    write_model(momo, out)
    before = out.read_bytes()
    bad = copy.deepcopy(momo)
    edit(bad)
    with pytest.raises(ModelFileError, match=field) as err:
        write_model(bad, out)
    assert str(out) in str(err.value)
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["keep.h5"]


def test_a_written_model_that_does_not_read_back_does_not_replace_the_earlier_file(momo, tmp_path, monkeypatch):
    """The file written is read back (every reader's check) before it replaces the earlier one: a
    failing read names the file it was to become, and that file is untouched."""
    import momo_prt.core.files.model_io as mio
    out = tmp_path / "keep.h5"
    write_model(momo, out)
    before = out.read_bytes()
    real = mio.read_model

    def reads_back_wrong(path):
        if str(path).endswith(".tmp"):
            raise ModelFileError(path, "shape/model/pcaBasis", "not orthonormal")
        return real(path)
    monkeypatch.setattr(mio, "read_model", reads_back_wrong)
    with pytest.raises(ModelFileError, match=r"keep\.h5: shape/model/pcaBasis: not orthonormal \(in the model to be written"):
        write_model(momo, out)
    assert out.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["keep.h5"]


def _rewrite(src, dst, edit):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        edit(f)
    return dst


def test_version_08_basis_is_renormalised(l4, tmp_path):
    def to_v08(f):
        for sub in ("shape", "color"):
            basis = f[f"{sub}/model/pcaBasis"][()]
            var = f[f"{sub}/model/pcaVariance"][()]
            f[f"{sub}/model/pcaBasis"][...] = basis * np.sqrt(var)
            del f[f"{sub}/version"]          # missing version → 0.8
    path = _rewrite(l4.source, tmp_path / "v08.h5", to_v08)
    m = read_model(path)
    np.testing.assert_allclose(m.shape.basis, l4.shape.basis, atol=2e-6)
    assert m.versions["shape"] == "0.8"


def test_legacy_reference_mesh_representer(momo, tmp_path):
    def to_legacy(f):
        for sub in ("shape", "color", "expression"):
            rep = f[f"{sub}/representer"]
            pts, cells = rep["points"][()], rep["cells"][()]
            del rep["points"], rep["cells"]
            rep.attrs["name"] = np.bytes_("gravis::Mesh Shape Representer")
            g = rep.create_group("reference-mesh")
            g["vertex-coordinates"] = pts.T
            g["triangle-list"] = cells.T
    m = read_model(_rewrite(momo.source, tmp_path / "legacy.h5", to_legacy))
    np.testing.assert_array_equal(m.points, momo.points)
    np.testing.assert_array_equal(m.triangles, momo.triangles)


def test_text_landmarks(l4, momo, tmp_path):
    text = "".join(f"{lm.name} 1 {lm.point[0]} {lm.point[1]} {lm.point[2]}\n" for lm in momo.landmarks.values())

    def to_text(f):
        del f["metadata/landmarks/json"]
        f["metadata/landmarks/text"] = np.bytes_(text.encode())
    m = read_model(_rewrite(momo.source, tmp_path / "text.h5", to_text))
    assert m.landmarks.keys() == momo.landmarks.keys()


# -- bad input --------------------------------------------------------------------------------

BAD_CASES = {
    "missing dataset": (lambda f: f.__delitem__("shape/model/pcaVariance"), "shape/model/pcaVariance: missing"),
    "basis rows": (lambda f: (f.__delitem__("color/model/pcaBasis"),
                              f.create_dataset("color/model/pcaBasis", data=np.zeros((72, 10), np.float32))),
                   "color/model/pcaBasis: has 72 rows"),
    "cells out of range": (lambda f: f["shape/representer/cells"].__setitem__((0, 0), 99),
                           "shape/representer/cells: cell indices out of range"),
    "nan": (lambda f: f["shape/model/mean"].__setitem__(3, np.nan), "shape/model/mean: contains NaN"),
    "inf": (lambda f: f["color/model/pcaBasis"].__setitem__((0, 0), np.inf), "color/model/pcaBasis: contains NaN or Inf"),
    "other mesh": (lambda f: f["color/representer/points"].__setitem__((0, 0), 55.0),
                   "color/representer/points: differ from the shape model"),
    "expression on another mesh": (lambda f: f["expression/representer/points"].__setitem__((0, 1), 55.0),
                                   "expression/representer/points: differ from the shape model"),
    "landmark json": (lambda f: (f.__delitem__("metadata/landmarks/json"),
                                 f.create_dataset("metadata/landmarks/json", data=np.bytes_(b'{"id": 3}'))),
                      "metadata/landmarks/json: expected a JSON array"),
    "landmark coordinates": (lambda f: (f.__delitem__("metadata/landmarks/json"),
                                        f.create_dataset("metadata/landmarks/json",
                                                         data=np.bytes_(b'[{"id":"a","coordinates":[1,2]}]'))),
                             "coordinates must be 3 numbers"),
    "version": (lambda f: f["shape/version/majorVersion"].__setitem__((), 7), "shape/version: unsupported model version 7.9"),
    "no colour": (lambda f: f.__delitem__("color"), "color: missing sub-model group"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_files_give_one_line_naming_file_and_dataset(momo, tmp_path, case):
    edit, expected = BAD_CASES[case]
    path = _rewrite(momo.source, tmp_path / f"{case.replace(' ', '_')}.h5", edit)
    with pytest.raises(ModelFileError) as err:
        read_model(path)
    msg = str(err.value)
    assert "\n" not in msg
    assert msg.startswith(str(path)), msg
    assert expected in msg, msg


def test_not_hdf5_and_truncated_and_missing(momo, tmp_path):
    text = tmp_path / "text.h5"
    text.write_text("hello")
    with pytest.raises(ModelFileError, match="not an HDF5 file"):
        read_model(text)
    data = open(momo.source, "rb").read()
    trunc = tmp_path / "trunc.h5"
    trunc.write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelFileError, match=str(trunc)):
        read_model(trunc)
    with pytest.raises(ModelFileError, match="file not found"):
        read_model(tmp_path / "nope.h5")
    with pytest.raises(ModelFileError, match="is a folder"):
        read_model(tmp_path)


def test_written_files_get_the_umask_permissions_not_0600(momo, tmp_path):
    """The atomic writer's temporary file (mkstemp: 0600) must not leak its mode into the result."""
    import os
    import stat
    from momo_prt.core.files.atomic import atomic_write_text
    old = os.umask(0o022)
    try:
        write_model(momo, tmp_path / "m.h5")
        atomic_write_text(tmp_path / "a.txt", "x")
        for name in ("m.h5", "a.txt"):
            assert stat.S_IMODE((tmp_path / name).stat().st_mode) == 0o644, name
        os.umask(0o077)
        atomic_write_text(tmp_path / "b.txt", "x")
        assert stat.S_IMODE((tmp_path / "b.txt").stat().st_mode) == 0o600
        os.chmod(tmp_path / "a.txt", 0o640)          # a replaced file keeps its mode
        atomic_write_text(tmp_path / "a.txt", "y")
        assert stat.S_IMODE((tmp_path / "a.txt").stat().st_mode) == 0o640
    finally:
        os.umask(old)
