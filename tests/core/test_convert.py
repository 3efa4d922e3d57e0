"""The face-model converters (core/convert) on the real files in ../shared (ICT-FaceKit subset,
the Surrey Face Model, checked against eos-py) and on files written here in the public layouts of
BFM 2009, Deep3DFaceRecon and FLAME; the safe unpickler against a pickle that would run code."""
from __future__ import annotations

import json
import os
import pickle
import subprocess
import sys
import types

import h5py
import numpy as np
import pytest



from momo_prt.core.convert import convert, detect_format, flame, ibug68, ict, safe_pickle, sfm
from momo_prt.core.errors import ModelFileError
from momo_prt.core.files.model_io import read_model, write_model
from momo_prt.core.detection.bfm_names import MESH_TO_BFM


def obj_points(path):
    """An independent, naive OBJ vertex reader."""
    with open(path) as f:
        return np.array([[float(t) for t in line.split()[1:4]] for line in f if line.startswith("v ")])


# -- ICT-FaceKit ---------------------------------------------------------------------------------

# the ICT tests read the 240 MB subset (≈ 30 s in all): marked slow, they run once, in the main
# tier (the other tiers run the fast SFM and layout tests)


@pytest.fixture(scope="module")
def ict_model(ict_facekit):
    return ict.convert(ict_facekit, "face").model


@pytest.fixture(scope="module")
def ict_modes(ict_facekit):
    """(neutral (N, 3) cm, D (3N, 40) one-σ modes in mm of the whole head), read independently."""
    neutral = obj_points(ict_facekit / "generic_neutral_mesh.obj")
    return neutral, np.stack([(obj_points(ict_facekit / f"identity{k:03d}.obj") - neutral).ravel() * 10.0
                              for k in range(40)], axis=1)


@pytest.mark.slow
def test_ict_counts_names_and_units(ict_model, ict_facekit):
    m = ict_model
    assert m.n_vertices == 9409
    assert m.triangles.max() < 9409 and m.n_triangles > 18000
    assert m.shape.rank == 40 and m.shape.kind == "pca"
    names = json.load(open(ict_facekit / "vertex_indices.json"))["expressions"]
    assert m.expression.kind == "blendshapes" and list(m.expression.names) == names and len(names) == 53
    neutral = obj_points(ict_facekit / "generic_neutral_mesh.obj")
    np.testing.assert_allclose(m.points, neutral[:9409] * 10.0, rtol=0, atol=1e-9)          # cm → mm
    assert m.uv is not None and m.uv[1].shape == (m.n_triangles, 3)
    assert "MIT" in m.metadata["licence"] and json.loads(m.metadata["provenance"])["format"] == "ict"


@pytest.mark.slow
def test_ict_shape_is_the_same_gaussian_as_the_modes(ict_model, ict_modes):
    """U S² Uᵀ = D Dᵀ on the region (D the one-σ modes, read independently), and the variances are
    the eigenvalues of DᵀD; over the whole mesh the modes are orthogonal with variance ‖D_k‖²."""
    neutral, full = ict_modes
    G = full.T @ full
    norms2 = np.diag(G)
    assert np.abs(G - np.diag(norms2)).max() < 1e-3 * norms2.max()        # orthogonal on the full mesh
    D = full[:3 * 9409]
    np.testing.assert_allclose(np.sort(ict_model.shape.variance), np.sort(np.linalg.eigvalsh(D.T @ D)), rtol=1e-5)
    x = np.random.default_rng(0).normal(size=(3 * 9409, 3))
    U, S2 = np.asarray(ict_model.shape.basis, np.float64), ict_model.shape.variance
    np.testing.assert_allclose(U @ (S2[:, None] * (U.T @ x)), D @ (D.T @ x), rtol=1e-4, atol=1e-3)
    assert (ict_model.shape.variance < norms2.max() * 1.0001).all()


@pytest.mark.slow
def test_ict_blendshapes_are_the_full_strength_deltas(ict_model, ict_facekit):
    neutral = obj_points(ict_facekit / "generic_neutral_mesh.obj")[:9409] * 10.0
    m = ict_model
    for name in ("jawOpen", "mouthSmile_L", "eyeBlink_R"):
        w = np.zeros(m.expression.rank)
        w[m.expression.names.index(name)] = 1.0
        want = obj_points(ict_facekit / f"{name}.obj")[:9409] * 10.0
        np.testing.assert_allclose(m.shape_points(expression=w), want, rtol=0, atol=2e-4)
        assert np.abs(want - neutral).max() > 1.0          # it moves the face by more than a mm


@pytest.mark.slow
def test_ict_landmarks_sit_on_the_sources_ibug_vertices(ict_model, ict_facekit):
    idx = json.load(open(ict_facekit / "vertex_indices.json"))["idx_to_landmark_verts"]
    for point, name in ibug68.IBUG68_TO_BFM.items():
        lm = ict_model.landmarks[name]
        assert lm.vertex == idx[point]
        np.testing.assert_allclose(lm.point, ict_model.points[idx[point]], atol=1e-3)
    # subject's right eye on the −x side (the Basel frame), nose tip in front
    L = ict_model.landmarks
    assert L["right.eye.corner_outer"].point[0] < 0 < L["left.eye.corner_outer"].point[0]
    assert L["center.nose.tip"].point[2] > L["right.eye.corner_outer"].point[2]


def test_ibug_names_are_names_the_detector_writes():
    assert set(ibug68.IBUG68_TO_BFM.values()) <= set(MESH_TO_BFM)
    assert ibug68.ibug68_name(0) == "ibug68.00"


@pytest.mark.slow
def test_ict_round_trip_and_scalismo_layout(ict_model, tmp_path):
    path = tmp_path / "ict.h5"
    write_model(ict_model, path)
    back = read_model(path)
    np.testing.assert_allclose(back.points, ict_model.points, atol=1e-3)
    assert np.array_equal(back.triangles, ict_model.triangles)
    assert back.expression.kind == "blendshapes" and back.expression.names == ict_model.expression.names
    np.testing.assert_allclose(back.expression.variance, ict_model.expression.variance, rtol=1e-6)
    assert back.metadata == ict_model.metadata and np.array_equal(back.uv[1], ict_model.uv[1])
    with h5py.File(path) as f:       # what scalismo-faces' MoMoIO.read needs
        for sub in ("shape", "color", "expression"):
            assert f[f"{sub}/model/pcaBasis"].shape == (3 * 9409, {"shape": 40, "color": 40, "expression": 53}[sub])
            assert f[f"{sub}/representer/points"].shape == (3, 9409)
            assert f[f"{sub}/representer/cells"].dtype == np.int32
        assert f["version/majorVersion"][()] == 0 and f["version/minorVersion"][()] == 9


@pytest.mark.slow
def test_ict_regions_and_component_counts(ict_facekit):
    head = ict.convert(ict_facekit, "head", n_shape=5, n_expression=3, n_color=10).model
    assert head.n_vertices == 11248 and head.shape.rank == 5 and head.color.rank == 10
    assert head.expression.names == ("browDown_L", "browDown_R", "browInnerUp_L")
    with pytest.raises(ValueError, match="region"):
        ict.convert(ict_facekit, "teeth")


@pytest.mark.slow
def test_ict_bad_sources_name_the_file(ict_facekit, tmp_path):
    bad = tmp_path / "FaceXModel"
    bad.mkdir()
    for f in os.listdir(ict_facekit):
        if f != "identity005.obj":
            os.symlink(ict_facekit / f, bad / f)
    with pytest.raises(ModelFileError, match="identity005.obj.*missing identity mode"):
        ict.convert(bad)
    os.remove(bad / "identity003.obj")
    lines = open(ict_facekit / "identity003.obj").read().splitlines()
    v = [i for i, l in enumerate(lines) if l.startswith("v ")]
    (bad / "identity003.obj").write_text("\n".join(lines[:v[-1]] + lines[v[-1] + 1:]))
    (bad / "identity005.obj").symlink_to(ict_facekit / "identity005.obj")
    with pytest.raises(ModelFileError, match=r"identity003.obj: 'v' records: has 26718 vertices"):
        ict.convert(bad)


# -- the Surrey Face Model, against eos-py ------------------------------------------------------

EOS_DUMP = """
import sys, numpy as np, eos
m = eos.morphablemodel.load_model(sys.argv[1]); s = m.get_shape_model()
b = eos.morphablemodel.load_blendshapes(sys.argv[2])
np.savez(sys.argv[3], mean=np.array(s.get_mean()), basis=np.array(s.get_orthonormal_pca_basis()),
         ev=np.array(s.get_eigenvalues()), tris=np.array(s.get_triangle_list()),
         uv=np.array(m.get_texture_coordinates()), names=np.array([x.name for x in b]),
         deltas=np.stack([np.array(x.deformation) for x in b], axis=1))
"""


def _eos_python():
    """An interpreter with eos-py (only a Python 3.11 wheel exists: the 3.13 tier uses its peer's)."""
    for py in (sys.executable, os.environ.get("MOMO_PRT_PEER_PYTHON")):
        if py and subprocess.run([py, "-c", "import eos"], capture_output=True).returncode == 0:
            return py
    if os.environ.get("CI") == "true":
        pytest.fail("eos-py is not installed in this or the peer interpreter (./run installs it)")
    pytest.skip("eos-py not installed (./run installs it in the Python 3.11 venv)")


def test_sfm_reader_equals_eos_py(eos_sfm, tmp_path):
    dump = tmp_path / "eos.npz"
    subprocess.run([_eos_python(), "-c", EOS_DUMP, str(eos_sfm / "sfm_shape_3448.bin"),
                    str(eos_sfm / "expression_blendshapes_3448.bin"), str(dump)], check=True)
    ref = np.load(dump)
    mean, basis, ev, tris, uv = sfm.read_eos_model(eos_sfm / "sfm_shape_3448.bin")
    assert np.array_equal(mean, ref["mean"].astype(np.float64)) and np.array_equal(basis, ref["basis"])
    assert np.array_equal(ev, ref["ev"].astype(np.float64)) and np.array_equal(tris, ref["tris"])
    assert np.array_equal(uv, ref["uv"])
    shapes = sfm.read_blendshapes(eos_sfm / "expression_blendshapes_3448.bin")
    assert [n for n, _ in shapes] == list(ref["names"])
    np.testing.assert_array_equal(np.stack([d for _, d in shapes], axis=1), ref["deltas"])


def test_sfm_conversion(eos_sfm, tmp_path):
    c = convert(eos_sfm / "sfm_shape_3448.bin")
    m = c.model
    assert (m.n_vertices, m.n_triangles, m.shape.rank) == (3448, 6736, 63)
    assert m.expression.kind == "blendshapes" and m.expression.names[3] == "happiness"
    mapping = sfm.read_ibug_mapping(eos_sfm / "ibug_to_sfm.txt")
    assert m.landmarks["center.nose.tip"].vertex == mapping[30] == 114
    assert m.landmarks["right.eye.corner_outer"].point[0] < 0
    assert "non-commercial" in m.metadata["licence"]
    write_model(m, tmp_path / "sfm.h5")
    assert read_model(tmp_path / "sfm.h5").shape.rank == 63


def test_sfm_truncated_file_names_the_field(eos_sfm, tmp_path):
    data = (eos_sfm / "sfm_shape_3448.bin").read_bytes()
    (tmp_path / "cut.bin").write_bytes(data[:200000])
    with pytest.raises(ModelFileError, match="cut.bin: shape model basis: the file ends early"):
        sfm.read_eos_model(tmp_path / "cut.bin")


# -- BFM 2009 and Deep3DFaceRecon, in files written here -----------------------------------------

def small_mesh(n_side=8):
    """A bumpy half-sphere face mask (mm) with its triangles (0-based, outward)."""
    th, ph = np.meshgrid(np.linspace(-1.2, 1.2, n_side), np.linspace(-1.0, 1.0, n_side))
    P = np.stack([80 * np.sin(th) * np.cos(ph), 90 * np.sin(ph), 70 * np.cos(th) * np.cos(ph)], -1).reshape(-1, 3)
    i = np.arange(n_side * n_side).reshape(n_side, n_side)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    T = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return P, T


def test_bfm2009_mat_units_variances_and_triangles(tmp_path):
    from scipy.io import savemat
    P, T = small_mesh()
    rng = np.random.default_rng(1)
    n3, K = P.size, 4
    U, _ = np.linalg.qr(rng.normal(size=(n3, K)))
    sd = np.array([4000.0, 2000.0, 1000.0, 500.0])               # µm, standard deviations
    tex = rng.uniform(80, 200, n3)
    Ut, _ = np.linalg.qr(rng.normal(size=(n3, 3)))
    mapping = tmp_path / "map.txt"
    mapping.write_text("[landmark_mappings]\n31 = 5 # nose tip (iBUG 1-based)\n37 = 2\n")
    for name, save in (("v5.mat", lambda p, d: savemat(p, d)), ("v73.mat", None)):
        path = tmp_path / name
        fields = {"shapeMU": (P.reshape(-1, 1) * 1000.0), "shapePC": U, "shapeEV": sd.reshape(-1, 1),
                  "texMU": tex.reshape(-1, 1), "texPC": Ut, "texEV": np.array([[20.0], [10.0], [5.0]]),
                  "tl": (T[:, [0, 2, 1]] + 1).astype(np.float64)}          # clockwise, 1-based, as stored
        if save:
            save(path, fields)
        else:
            with h5py.File(path, "w") as f:                                # MATLAB v7.3: HDF5, transposed
                for k, v in fields.items():
                    f[k] = np.asarray(v).T
        assert detect_format(path) == "bfm2009"
        m = convert(path, landmark_mapping=mapping).model
        np.testing.assert_allclose(m.points, P, atol=1e-9)
        np.testing.assert_allclose(m.shape.variance, (sd / 1000.0) ** 2)
        np.testing.assert_allclose(m.color.mean, tex / 255.0)
        np.testing.assert_allclose(m.color.variance, (np.array([20.0, 10.0, 5.0]) / 255.0) ** 2)
        assert sorted(map(tuple, np.sort(m.triangles, 1))) == sorted(map(tuple, np.sort(T, 1)))
        tri = m.triangles[0]
        n = np.cross(P[tri[1]] - P[tri[0]], P[tri[2]] - P[tri[0]])
        assert n @ (P[tri].mean(0) - P.mean(0)) > 0                           # made counter-clockwise outside
        assert m.landmarks["center.nose.tip"].vertex == 5 and m.landmarks["right.eye.corner_outer"].vertex == 2
    bad = tmp_path / "nofield.mat"
    savemat(bad, {k: v for k, v in fields.items() if k != "texEV"})
    with pytest.raises(ModelFileError, match="nofield.mat: texEV: missing field"):
        convert(bad)


def test_deep3d_scaled_bases_become_the_same_gaussians(tmp_path):
    from scipy.io import savemat
    P, T = small_mesh()
    rng = np.random.default_rng(2)
    n3 = P.size
    id_base, ex_base, tex_base = rng.normal(0, 0.01, (n3, 5)), rng.normal(0, 0.005, (n3, 3)), rng.normal(0, 3, (n3, 4))
    path = tmp_path / "BFM_model_front.mat"
    savemat(path, {"meanshape": P.reshape(1, -1) / 100.0, "idBase": id_base, "exBase": ex_base,
                   "meantex": rng.uniform(80, 200, (1, n3)), "texBase": tex_base, "tri": T + 1,
                   "keypoints": (np.arange(68) % len(P) + 1).reshape(1, -1)})
    assert detect_format(path) == "deep3d"
    m = convert(path).model
    np.testing.assert_allclose(m.points, P, atol=1e-9)
    def cov(pca):
        B = np.asarray(pca.basis, np.float64) * pca.std
        return B @ B.T
    np.testing.assert_allclose(cov(m.shape), (id_base * 100) @ (id_base * 100).T, atol=1e-9)
    np.testing.assert_allclose(cov(m.expression), (ex_base * 100) @ (ex_base * 100).T, atol=1e-9)
    np.testing.assert_allclose(cov(m.color), (tex_base / 255) @ (tex_base / 255).T, atol=1e-9)
    assert m.expression.kind == "pca" and m.landmarks["center.nose.tip"].vertex == 30


# -- FLAME and the allow-list unpickler ---------------------------------------------------------

def _fake_chumpy():
    """A module ``chumpy.ch`` with a class ``Ch`` (state {'x': array}), as FLAME's pickles name it."""
    mod, ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x
    Ch.__module__, Ch.__qualname__ = "chumpy.ch", "Ch"
    ch.Ch, mod.ch = Ch, ch
    return {"chumpy": mod, "chumpy.ch": ch}


def test_flame_pickle_with_chumpy_arrays_loads_without_chumpy(tmp_path, monkeypatch):
    P, T = small_mesh()
    rng = np.random.default_rng(3)
    dirs = rng.normal(0, 1e-3, (len(P), 3, 302))                     # metres: 300 shape + 2 expression
    fake = _fake_chumpy()
    for k, v in fake.items():
        monkeypatch.setitem(sys.modules, k, v)
    data = {"v_template": fake["chumpy.ch"].Ch(P / 1000.0), "f": T.astype(np.uint32),
            "shapedirs": fake["chumpy.ch"].Ch(dirs), "kintree_table": np.zeros((2, 5), np.int64)}
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    for k in fake:
        monkeypatch.delitem(sys.modules, k)
    assert detect_format(path) == "flame"
    c = convert(path, n_shape=300)
    m = c.model
    np.testing.assert_allclose(m.points, P, atol=1e-9)
    B = dirs.reshape(-1, 302) * 1000.0
    np.testing.assert_allclose(np.sort(m.shape.variance), np.sort(np.linalg.svd(B[:, :300], compute_uv=False) ** 2)
                               [-m.shape.rank:], rtol=1e-9)
    assert m.expression.rank == 2 and m.color.rank > 0 and "landmark" in c.notes[0]


def test_a_pickle_that_would_run_code_is_refused(tmp_path):
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))
    path = tmp_path / "flame2023.pkl"
    path.write_bytes(pickle.dumps({"v_template": Evil()}, protocol=2))
    with pytest.raises(ModelFileError, match=r"flame2023.pkl: the pickle asks for (posix|os)\.system.*refused"):
        flame.convert(path)
    assert not marker.exists()
    with pytest.raises(safe_pickle.UnsafePickle):
        safe_pickle.load(pickle.dumps(subprocess.Popen))


# -- the command --------------------------------------------------------------------------------

def test_cli_convert_writes_a_model_and_bad_input_writes_nothing(eos_sfm, tmp_path, capsys):
    from momo_prt.commands import main
    out = tmp_path / "sfm.h5"
    assert main(["convert", str(eos_sfm / "sfm_shape_3448.bin"), "--out", str(out), "--shape-components", "20"]) == 0
    captured = capsys.readouterr()
    info = json.loads(captured.out.strip().splitlines()[-1])
    assert info["components"] == {"shape": 20, "color": 40, "expression": 6} and info["expression_kind"] == "blendshapes"
    model = read_model(out)
    assert model.shape.rank == 20
    from momo_prt.core.detection import models as detector_models
    from momo_prt.core.model.mesh_names import is_dense
    dense = [n for n in model.landmarks if is_dense(n)]
    if detector_models.unavailable_reason() is None:      # the detector's files: ./run test fetches them
        assert len(dense) > 350 and "note: dense landmarks: " in captured.err
    else:
        assert not dense and "dense landmarks left out: landmark detection unavailable" in captured.err
    assert main(["convert", str(eos_sfm / "sfm_shape_3448.bin"), "--out", str(out), "--no-dense-landmarks"]) == 0
    assert not [n for n in read_model(out).landmarks if is_dense(n)]
    capsys.readouterr()
    bad = tmp_path / "x.pkl"
    bad.write_bytes(b"not a pickle")
    assert main(["convert", str(bad), "--out", str(tmp_path / "bad.h5")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "x.pkl" in err[0]
    assert not (tmp_path / "bad.h5").exists()


@pytest.mark.slow
def test_ict_parts_move_with_the_shape_and_expression_coefficients(ict_model, ict_modes, ict_facekit, tmp_path):
    """The parts (eyeballs, teeth, …) at any shape coefficients α are the source's raw modes at
    c = V α — the same identity the face region shows — and the blendshapes move them as the
    source's files do; they survive a round trip and truncation."""
    m = ict_model
    names = {p.name for p in m.parts}
    assert {"teeth", "sclera_left", "iris_left", "iris_right", "gums_and_tongue", "mouth_socket"} <= names
    neutral, D = ict_modes
    a = np.random.default_rng(1).normal(size=40)
    c = np.linalg.lstsq(D[:3 * 9409], (m.shape_points(a) - m.points).ravel(), rcond=None)[0]
    full = (neutral.ravel() * 10.0 + D @ c).reshape(-1, 3)
    for p in m.parts:
        a0, b0 = ict.PARTS[p.name]
        np.testing.assert_allclose(p.instance(a), full[a0:b0], atol=1e-6)
        assert p.triangles.min() >= 0 and p.triangles.max() < b0 - a0
    eye = next(p for p in m.parts if p.name == "iris_left")
    k = m.expression.names.index("eyeLookOut_L")
    look = obj_points(ict_facekit / "eyeLookOut_L.obj")[22221:23021] * 10.0
    np.testing.assert_allclose(eye.instance(None, np.eye(m.expression.rank)[k]), look, atol=2e-4)
    write_model(m, tmp_path / "p.h5")
    back = {p.name: p for p in read_model(tmp_path / "p.h5").truncate(10, 10, 5).parts}
    assert back["teeth"].shape.shape[1] == 10 and back["teeth"].expression.shape[1] == 5
    assert len(ict.convert(ict_facekit, n_shape=3, n_expression=2, parts=False).model.parts) == 0


def test_flame_landmark_embeddings_name_the_ibug_points(tmp_path):
    """FLAME's static embedding (51 points, iBUG 17–67) and DECA's npy (68 points): each point on
    the triangle corner with the largest barycentric weight, under the detector's names."""
    P, T = small_mesh()
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps({"v_template": P / 1000.0, "f": T, "shapedirs": np.zeros((len(P), 3, 2))}, protocol=2))
    rng = np.random.default_rng(4)
    faces = rng.integers(0, len(T), 51)
    bary = rng.dirichlet([1, 1, 1], 51)
    static = tmp_path / "flame_static_embedding.pkl"
    static.write_bytes(pickle.dumps({"lmk_face_idx": faces, "lmk_b_coords": bary}, protocol=2))
    m = convert(path, landmark_mapping=static).model
    k = 30 - 17                                                 # iBUG 30, the nose tip, is the 14th point
    assert m.landmarks["center.nose.tip"].vertex == T[faces[k], np.argmax(bary[k])]
    assert "ibug68.00" not in m.landmarks and len(m.landmarks) == 51
    full_faces, full_bary = rng.integers(0, len(T), (1, 68)), rng.dirichlet([1, 1, 1], (1, 68))
    deca = tmp_path / "landmark_embedding.npy"
    np.save(deca, {"full_lmk_faces_idx": full_faces, "full_lmk_bary_coords": full_bary,
                   "static_lmk_faces_idx": faces}, allow_pickle=True)
    m = convert(path, landmark_mapping=deca).model
    assert len(m.landmarks) == 68
    assert m.landmarks["center.chin.tip"].vertex == T[full_faces[0, 8], np.argmax(full_bary[0, 8])]


def _bfm2009_mat(path, P, T, shape_mean_scale=1.0):
    from scipy.io import savemat
    rng = np.random.default_rng(1)
    U, _ = np.linalg.qr(rng.normal(size=(P.size, 4)))
    Ut, _ = np.linalg.qr(rng.normal(size=(P.size, 3)))
    mu = P.reshape(-1, 1) * 1000.0
    mu[0] *= shape_mean_scale
    savemat(path, {"shapeMU": mu, "shapePC": U, "shapeEV": np.array([[4000.0], [2000.0], [1000.0], [500.0]]),
                   "texMU": rng.uniform(80, 200, (P.size, 1)), "texPC": Ut, "texEV": np.array([[20.0], [10.0], [5.0]]),
                   "tl": (T[:, [0, 2, 1]] + 1).astype(np.float64)})


def test_a_failed_convert_leaves_the_earlier_model_and_never_overwrites_its_source(tmp_path, capsys):
    """A good conversion into keep.h5, then one whose vertex is 1e60 µm: exit 1 with one line
    naming the source and field, keep.h5 byte for byte as it was (a value the reader lets through
    but the file's float32 cannot hold: test_model_io.py); `--out` the source itself is refused
    before any work, the source untouched."""
    from momo_prt.commands import main
    P, T = small_mesh()
    good, bad = tmp_path / "good.mat", tmp_path / "bad.mat"
    _bfm2009_mat(good, P, T)
    _bfm2009_mat(bad, P, T, shape_mean_scale=1e60)
    out = tmp_path / "keep.h5"
    assert main(["convert", str(good), "--out", str(out)]) == 0
    capsys.readouterr()
    before = out.read_bytes()
    assert main(["convert", str(bad), "--out", str(out)]) == 1
    err = [line for line in capsys.readouterr().err.strip().splitlines() if not line.startswith("note: ")]
    assert len(err) == 1 and err[0].startswith(f"error: {bad}: shapeMU: holds values up to "), err
    assert out.read_bytes() == before and read_model(out).n_vertices == len(P)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.mat", "good.mat", "keep.h5"]
    source = good.read_bytes()
    assert main(["convert", str(good), "--out", str(good)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is the source" in err[0] and good.read_bytes() == source


def test_a_second_convert_into_the_same_out_stops_before_its_work(tmp_path, capsys, monkeypatch):
    """The output's lock is taken before the conversion: with another live run holding it, convert
    stops at once with one line (the conversion itself is never started), the earlier file intact."""
    from momo_prt.commands import main
    from momo_prt.core import convert as conversions
    P, T = small_mesh()
    good = tmp_path / "good.mat"
    _bfm2009_mat(good, P, T)
    out = tmp_path / "keep.h5"
    assert main(["convert", str(good), "--out", str(out)]) == 0
    before = out.read_bytes()
    (tmp_path / "keep.h5.lock").write_text(f"{os.getppid()}\n")         # a live process holds it
    started = []
    monkeypatch.setattr(conversions, "convert", lambda *a, **k: started.append(a))
    capsys.readouterr()
    assert main(["convert", str(good), "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "another run" in err[0] and str(os.getppid()) in err[0], err
    assert started == [] and out.read_bytes() == before


HOSTILE_PICKLE_CHILD = r"""
import pickle, runpy, sys, types
runpy.run_path(sys.argv[1] + "/cli.py")["load_package"]()
import numpy as np
from momo_prt.core.convert import safe_pickle

def sparse(shape, indices, indptr, data):
    mod = types.ModuleType("scipy.sparse._hostile")
    cls = type("csr_matrix", (), {"__module__": "scipy.sparse._hostile"})
    mod.csr_matrix = cls
    sys.modules[mod.__name__] = mod
    obj = cls()
    obj.__dict__.update({"_shape": shape, "indices": np.asarray(indices, np.int32),
                         "indptr": np.asarray(indptr, np.int32), "data": np.asarray(data, np.float64)})
    return pickle.dumps({"v_template": obj}, protocol=2)

cases = {
    "sparse-index-past-the-end": sparse((1, 4), [50_000_000], [0, 1], [1.0]),
    "sparse-26-GiB": sparse((60000, 60000), [0], [0] + [1] * 60000, [1.0]),
    "ndarray-8-TiB": b"cnumpy\nndarray\n((I1099511627776\ntp0\ntp1\nR.",
    "empty-array-protocol-2": pickle.dumps({"x": np.zeros(0)}, protocol=2),
}
for name, data in cases.items():
    try:
        d = safe_pickle.load(data)
        v = d["v_template"].array() if "v_template" in d else d["x"]
        print(name, "loaded", np.asarray(v).shape)
    except safe_pickle.UnsafePickle as e:
        print(name, "refused", str(e).splitlines()[0])
"""


def test_hostile_pickles_are_refused_before_memory_is_touched(repo, tmp_path):
    """In a child process (a regression would crash it, not the suite): a sparse stand-in whose
    index lies past its columns, one whose shape asks for 26.8 GiB, a pickled ``numpy.ndarray((2**40,))``
    — each refused with one line naming what it asks for; an empty array written by Python 3 at
    protocol 2 (its data ``bytes()``) loads."""
    import subprocess
    import sys
    script = tmp_path / "child.py"
    script.write_text(HOSTILE_PICKLE_CHILD)
    r = subprocess.run([sys.executable, str(script), str(repo)], capture_output=True, text=True, timeout=120,
                       env={**os.environ, "MOMO_PRT_MAX_ARRAY_BYTES": str(1 << 30)})
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    out = dict(line.split(" ", 1) for line in r.stdout.strip().splitlines())
    assert out["sparse-index-past-the-end"].startswith("refused") and "outside its 4 columns" in out["sparse-index-past-the-end"]
    assert out["sparse-26-GiB"].startswith("refused") and "26.8 GiB" in out["sparse-26-GiB"]
    assert out["ndarray-8-TiB"].startswith("refused") and "8.19e+03 GiB" in out["ndarray-8-TiB"]
    assert out["empty-array-protocol-2"] == "loaded (0,)"


def test_a_mat_file_reads_only_the_variables_it_uses_each_within_the_limit(tmp_path):
    """A v7.3 BFM 2009 file with an extra 10⁵ × 10⁵ dataset it never uses converts (the dataset is
    never read: h5py allocates nothing for it); the same size in a field it uses is refused with one
    line naming the field and the limit, before any memory is touched."""
    P, T = small_mesh()
    rng = np.random.default_rng(1)
    U, _ = np.linalg.qr(rng.normal(size=(P.size, 4)))
    Ut, _ = np.linalg.qr(rng.normal(size=(P.size, 3)))
    fields = {"shapeMU": P.reshape(-1, 1) * 1000.0, "shapePC": U, "shapeEV": np.array([[4000.0], [2000.0], [1000.0], [500.0]]),
              "texMU": rng.uniform(80, 200, (P.size, 1)), "texPC": Ut, "texEV": np.array([[20.0], [10.0], [5.0]]),
              "tl": (T[:, [0, 2, 1]] + 1).astype(np.float64)}
    path = tmp_path / "v73.mat"
    with h5py.File(path, "w") as f:
        for k, v in fields.items():
            f[k] = np.asarray(v).T
        f.create_dataset("unused", shape=(100_000, 100_000), dtype="f8")          # 74.5 GiB declared, no data
    assert path.stat().st_size < 100_000
    assert convert(path).model.n_vertices == len(P)
    with h5py.File(path, "a") as f:
        del f["texEV"]
        f.create_dataset("texEV", shape=(100_000, 100_000), dtype="f8")
    with pytest.raises(ModelFileError, match=r"v73.mat: texEV: declares an array of 74.5 GiB .*MOMO_PRT_MAX_ARRAY_BYTES"):
        convert(path)


def test_obj_records_separated_by_tabs_read_and_a_bad_texture_index_is_an_error(tmp_path):
    """`v\\tx\\ty\\tz` lines are vertices (were read as none); a `vt` index beyond the file's (e.g.
    −99999) is an error naming the records, not a UV layout silently dropped."""
    from momo_prt.core.convert.obj import read_obj
    good = tmp_path / "tabs.obj"
    good.write_text("v\t0 0 0\nv\t1 0 0\nv 0 1 0\nvt\t0 0\nvt 1 0\nvt 0 1\nf 1/1 2/2 3/3\n")
    mesh = read_obj(good)
    assert mesh.points.shape == (3, 3) and len(mesh.uvs) == 3 and (mesh.triangle_uvs >= 0).all()
    bad = tmp_path / "vt.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1/-99999 2/1 3/1\n")
    with pytest.raises(ModelFileError, match=r"vt.obj: 'f' records: texture-coordinate index out of range"):
        read_obj(bad)


def test_a_format_given_that_the_file_does_not_hold_is_refused(tmp_path):
    """`--format deep3d` on a BFM 2009 file (or the other way round) is refused naming what the file
    holds, not silently converted as the format it really is."""
    P, T = small_mesh()
    path = tmp_path / "bfm.mat"
    _bfm2009_mat(path, P, T)
    assert convert(path, "bfm2009").model.n_vertices == len(P)
    with pytest.raises(ModelFileError, match=r"bfm.mat: --format deep3d given, but the file holds a bfm2009 model"):
        convert(path, "deep3d")


def test_landmarks_mapped_outside_the_mesh_are_left_out_with_a_note_and_a_binary_mapping_is_an_error(tmp_path):
    """An iBUG mapping with vertex 99999 on a 64-vertex mesh: that landmark left out, named in a
    note (was: an IndexError); a mapping file that is not text: one line naming it."""
    P, T = small_mesh()
    path = tmp_path / "bfm.mat"
    _bfm2009_mat(path, P, T)
    mapping = tmp_path / "map.txt"
    mapping.write_text("[landmark_mappings]\n31 = 5\n37 = 99999\n")
    result = convert(path, landmark_mapping=mapping)
    assert list(result.model.landmarks) == ["center.nose.tip"]
    assert any("map.txt: 1 landmark (right.eye.corner_outer) map to vertices outside the mesh (0…63)" in n
               for n in result.notes), result.notes
    binary = tmp_path / "map.bin"
    binary.write_bytes(b"\xff\xfe\x00\x80" * 16)
    with pytest.raises(ModelFileError, match=r"map.bin: not a readable landmark mapping"):
        convert(path, landmark_mapping=binary)


@pytest.mark.parametrize("template, message", [
    ("no-x", r"v_template: chumpy.ch.Ch: no array in the pickled state"),
    ("huge", r"v_template: holds values up to 1e\+300, beyond any face model's"),
    ("ragged", r"v_template: not an array of numbers"),
], ids=["chumpy-without-x", "template-1e300", "ragged-lists"])
def test_a_broken_flame_template_is_one_line_naming_the_field(tmp_path, monkeypatch, template, message):
    P, T = small_mesh()
    fake = _fake_chumpy()
    for k, v in fake.items():
        monkeypatch.setitem(sys.modules, k, v)
    Ch = fake["chumpy.ch"].Ch
    if template == "no-x":
        v = Ch(P / 1000.0)
        del v.x
    elif template == "huge":
        v = Ch(np.full_like(P, 1e300))
    else:
        v = [[0.0, 1.0, 2.0], [1.0, 2.0]] * 40
    data = {"v_template": v, "f": T.astype(np.uint32), "shapedirs": Ch(np.zeros((len(P), 3, 4))),
            "kintree_table": np.zeros((2, 5), np.int64)}
    path = tmp_path / "generic_model.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    for k in fake:
        monkeypatch.delitem(sys.modules, k)
    with pytest.raises(ModelFileError, match=rf"generic_model.pkl: {message}"):
        convert(path, "flame")


@pytest.mark.parametrize("compressed", [False, True], ids=["plain", "compressed"])
def test_the_bounded_mat5_reader_reads_what_scipy_writes(tmp_path, compressed):
    """Doubles, singles and integers, column vectors and matrices, plain and zlib-compressed:
    the same arrays as scipy's reader gives; a cell array is listed but refused when read."""
    from scipy.io import loadmat, savemat
    from momo_prt.core.convert.mat5 import Mat5
    rng = np.random.default_rng(0)
    arrays = {"d": rng.normal(size=(7, 3)), "s": rng.normal(size=(5, 1)).astype(np.float32),
              "i": rng.integers(-100, 100, (2, 4)).astype(np.int32), "u": np.arange(6, dtype=np.uint8).reshape(3, 2),
              "e": np.zeros((0, 3)), "x": np.array([[2.5]])}
    path = tmp_path / "a.mat"
    savemat(path, {**arrays, "c": np.array([[1.0, "a"]], dtype=object)}, do_compression=compressed)
    ref = loadmat(path)
    m = Mat5(path)
    for name in arrays:
        got = m.read(name)
        assert got.dtype == ref[name].dtype and got.shape == ref[name].shape, name
        np.testing.assert_array_equal(got, ref[name])
    with pytest.raises(ModelFileError, match=r"a.mat: c: is a cell array"):
        m.read("c")


@pytest.mark.slow
def test_ict_hostile_values_name_the_file_and_landmarks_outside_a_note(ict_facekit, tmp_path):
    """ICT-FaceKit with a neutral vertex of 1e60 (converted, it would not fit the file's float32):
    one line naming the OBJ and its records; landmark indices −5 and 99999999 in the index file:
    those landmarks left out, named in a note (were: silently dropped)."""
    import json as js
    bad = tmp_path / "FaceXModel"
    bad.mkdir()
    for f in os.listdir(ict_facekit):
        if f not in ("generic_neutral_mesh.obj", "vertex_indices.json"):
            os.symlink(ict_facekit / f, bad / f)
    lines = open(ict_facekit / "generic_neutral_mesh.obj").read().splitlines()
    first = next(i for i, l in enumerate(lines) if l.startswith("v "))
    (bad / "generic_neutral_mesh.obj").write_text("\n".join(lines[:first] + ["v 1e60 0 0"] + lines[first + 1:]))
    shutil_copy = (ict_facekit / "vertex_indices.json").read_text()
    (bad / "vertex_indices.json").write_text(shutil_copy)
    with pytest.raises(ModelFileError, match=r"generic_neutral_mesh.obj: 'v' records: holds values up to 1e\+60"):
        ict.convert(bad)
    (bad / "generic_neutral_mesh.obj").unlink()
    os.symlink(ict_facekit / "generic_neutral_mesh.obj", bad / "generic_neutral_mesh.obj")
    indices = js.loads(shutil_copy)
    indices["idx_to_landmark_verts"][0], indices["idx_to_landmark_verts"][1] = -5, 99999999
    (bad / "vertex_indices.json").write_text(js.dumps(indices))
    result = ict.convert(bad)
    assert len(result.model.landmarks) <= 66
    assert any("vertex_indices.json: 2 landmarks" in n and "outside the mesh" in n for n in result.notes), result.notes
