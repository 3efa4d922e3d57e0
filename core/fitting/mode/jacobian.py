"""The rendered face pixels and their derivatives with respect to the render parameters, with
the visibility held fixed (the mode finder's linearisation: :mod:`.photo_system`).

Fixed visibility: every face pixel keeps its triangle; its barycentrics follow the triangle's
moving corners (the pixel is sampled at window coordinate (i, j) exactly, as by the
rasterizer). Screen barycentrics s of the fixed pixel position change as δs = −G·Σⱼ sⱼ δvⱼ
(G: the gradients of s with respect to the sample position, constant per triangle; vⱼ the
corners' window positions); the perspective ("world") barycentrics are wᵢ = (sᵢ/qᵢ) / Σ sⱼ/qⱼ
with the rasterizer's per-vertex depth q = −2F·d/(d + F) (eye depth d, far plane F), the form
``raster.perspective_inv_depth`` takes for the window depth; orthographic: w = s.

The parameters are increments δ on a :class:`ParameterBlocks` layout: Euler angle increments
(yaw, pitch, roll; rad), translation (x, y and, when the distance is fitted, z; model units),
log focal length, shape / expression / colour coefficients (standardised) and the SH light
(coefficient-major, channels inner). Light and colour enter the local and the PRT shading
linearly; the colour transform is held fixed (a linear map of the shaded colour). Local
shading: albedo ⊙ Σ kₗ Yₗ(n̂) Lₗ with n̂ the normalised interpolated world normal; the vertex
normals (the unweighted sum of unit face normals) move with shape and expression. PRT:
albedo ⊙ (Σ wᵢ Tᵢ(α))ᵀ D(R_poseᵀ) L, the transfer's slopes its linear model's.

Every sum over pixels or vertices is an einsum (one fixed summation order): the mode finder's
steps, and so the chain after them, are the same bit for bit whatever the BLAS thread count
(a worker process runs with one thread).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import scipy.sparse

from ...render import projection, sh
from ...render.params import MoMoInstance, Pose, RenderParameter, SphericalHarmonicsLight


@dataclass(frozen=True)
class ParameterBlocks:
    """The layout of the parameter increments δ: block name → slice, in the order
    rotation (yaw, pitch, roll), translation (x, y[, z]), focal (log f), shape, expression,
    colour, light ((n_light, 3) raveled)."""

    n_shape: int
    n_color: int
    n_expression: int = 0
    n_light: int = 9
    fit_distance: bool = True
    fit_focal: bool = True

    @property
    def sizes(self):
        return (("rotation", 3), ("translation", 3 if self.fit_distance else 2), ("focal", int(self.fit_focal)),
                ("shape", self.n_shape), ("expression", self.n_expression), ("color", self.n_color),
                ("light", 3 * self.n_light))

    @property
    def slices(self) -> dict:
        out, k = {}, 0
        for name, n in self.sizes:
            out[name] = slice(k, k + n)
            k += n
        return out

    @property
    def size(self) -> int:
        return sum(n for _, n in self.sizes)

    @property
    def geometry(self) -> slice:
        """The blocks that move the geometry (rotation … expression): a prefix of the layout."""
        return slice(0, self.slices["expression"].stop)

    @property
    def coefficients(self):
        """Indices of the standardised coefficients (the N(0, 1) prior's)."""
        s = self.slices
        return np.r_[s["shape"], s["expression"], s["color"]]

    def apply(self, p: RenderParameter, delta) -> RenderParameter:
        """The parameters ``p`` moved by the increments ``delta``."""
        d = np.asarray(delta, np.float64)
        s = self.slices
        yaw, pitch, roll = d[s["rotation"]]
        t = np.array(p.pose.translation, np.float64)
        t[:s["translation"].stop - s["translation"].start] += d[s["translation"]]
        pose = Pose(p.pose.scaling, tuple(t), p.pose.roll + roll, p.pose.yaw + yaw, p.pose.pitch + pitch)
        q = p.with_pose(pose)
        if self.fit_focal:
            q = q.with_camera(p.camera.copy_with(focal_length=p.camera.focal_length * math.exp(d[s["focal"]][0])))
        m = p.momo
        momo = MoMoInstance(_add(m.shape, d[s["shape"]]), _add(m.color, d[s["color"]]),
                            _add(m.expression, d[s["expression"]]), m.model_uri)
        L = p.environment_map.array + d[s["light"]].reshape(-1, 3)
        return q.with_momo(momo).with_environment_map(SphericalHarmonicsLight(L))

    def coefficient_values(self, p: RenderParameter) -> np.ndarray:
        """The prior's coefficients of ``p`` in layout order (shape, expression, colour)."""
        m = p.momo
        return np.concatenate([np.asarray(m.shape[:self.n_shape]), np.asarray(m.expression[:self.n_expression]),
                               np.asarray(m.color[:self.n_color])])


def _add(values, delta):
    v = np.array(values, np.float64)
    v[:delta.size] += delta
    return tuple(v)


def blocks_for(renderer, p: RenderParameter, fit_distance=True, fit_focal=True) -> ParameterBlocks:
    """The layout for fitting every coefficient ``p`` has with ``renderer``'s model."""
    return ParameterBlocks(len(p.momo.shape), len(p.momo.color), len(p.momo.expression),
                           len(p.environment_map.coefficients), fit_distance, fit_focal)


# -- rotations -----------------------------------------------------------------------------

def _d_rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    if axis == "x":
        return np.array([[0.0, 0, 0], [0, -s, -c], [0, c, -s]])
    if axis == "y":
        return np.array([[-s, 0, c], [0, 0.0, 0], [-c, 0, -s]])
    return np.array([[-s, -c, 0], [c, -s, 0], [0, 0, 0.0]])


def pose_rotation_derivatives(pose: Pose) -> np.ndarray:
    """dR/d(yaw, pitch, roll) of R = Rz(roll)·Ry(yaw)·Rx(pitch): (3, 3, 3)."""
    Rx, Ry, Rz = projection.rot_x(pose.pitch), projection.rot_y(pose.yaw), projection.rot_z(pose.roll)
    return np.stack([Rz @ _d_rot("y", pose.yaw) @ Rx, Rz @ Ry @ _d_rot("x", pose.pitch),
                     _d_rot("z", pose.roll) @ Ry @ Rx])


@lru_cache(maxsize=None)
def _sh_generators(bands: int):
    """dD(R_axis(θ))/dθ at θ = 0 for the x, y, z axes ((n, n) each): D is exact for every
    rotation, so the central difference over ±1e-5 rad is exact to rounding (~1e-11)."""
    h = 1e-5
    return {a: (sh.rotation_matrix(f(h), bands) - sh.rotation_matrix(f(-h), bands)) / (2 * h)
            for a, f in (("x", projection.rot_x), ("y", projection.rot_y), ("z", projection.rot_z))}


def model_light_derivatives(pose: Pose, n: int):
    """(D(Rᵀ), d D(Rᵀ)/d(yaw, pitch, roll) (3, n, n)) with D(Rᵀ) = D(Rx(−p))·D(Ry(−y))·D(Rz(−r))."""
    bands = sh.bands_for(n)
    Dx = sh.rotation_matrix(projection.rot_x(-pose.pitch), bands)
    Dy = sh.rotation_matrix(projection.rot_y(-pose.yaw), bands)
    Dz = sh.rotation_matrix(projection.rot_z(-pose.roll), bands)
    G = _sh_generators(bands)
    D = Dx @ Dy @ Dz
    return D, np.stack([-Dx @ G["y"] @ Dy @ Dz, -G["x"] @ D, -D @ G["z"]])


def color_transform_matrix(ct) -> tuple:
    """(M (3, 3), offset (3,)) of the colour transform c' = M c + offset."""
    k = ct.color_contrast
    M = np.asarray(ct.gain)[:, None] * (k * np.eye(3) + (1 - k) * np.tile([0.3, 0.59, 0.11], (3, 1)))
    return M, np.asarray(ct.offset, np.float64)


# -- vertices --------------------------------------------------------------------------------

class _Projection:
    """Window positions of eye points and their derivatives (x, y; pixel units)."""

    def __init__(self, p: RenderParameter):
        self.p = p
        cam, size = p.camera, p.image_size
        self.W, self.H = size.width, size.height
        self.ortho = cam.orthographic
        fr = projection.Frustum.of_camera(cam)
        self.pp = cam.principal_point
        if self.ortho:
            P = fr.orthographic_matrix()
            self.ax, self.ay, self.bx, self.by = P[0, 0], P[1, 1], P[0, 3], P[1, 3]
        else:
            self.ax, self.ay = 2 * fr.near / (fr.right - fr.left), 2 * fr.near / (fr.top - fr.bottom)
        self.far = cam.far

    def window(self, eye):
        """(x, y) window rows (2, n) of eye points (n, 3)."""
        x, y, z = eye.T
        if self.ortho:
            return np.stack([self.W / 2 * (self.ax * x + self.bx + 1), self.H / 2 * (1 - self.ay * y - self.by)])
        return np.stack([self.W / 2 * (1 + self.pp[0] - self.ax * x / z), self.H / 2 * (1 - self.pp[1] + self.ay * y / z)])

    def derivative(self, eye):
        """d(x, y)/d eye: (n, 2, 3)."""
        n = len(eye)
        J = np.zeros((n, 2, 3))
        if self.ortho:
            J[:, 0, 0], J[:, 1, 1] = self.W / 2 * self.ax, -self.H / 2 * self.ay
            return J
        x, y, z = eye.T
        J[:, 0, 0] = -self.W / 2 * self.ax / z
        J[:, 0, 2] = self.W / 2 * self.ax * x / (z * z)
        J[:, 1, 1] = self.H / 2 * self.ay / z
        J[:, 1, 2] = -self.H / 2 * self.ay * y / (z * z)
        return J

    def focal_derivative(self, win):
        """d(x, y)/d log f (2, n) of window rows (the image scales about the principal point)."""
        return np.stack([win[0] - self.W / 2 * (1 + self.pp[0]), win[1] - self.H / 2 * (1 - self.pp[1])])

    def depth(self, eye):
        """The rasterizer's per-vertex q (n,) and dq/dz_eye (n,) (perspective only)."""
        d, F = -eye[:, 2], self.far
        return -2 * F * d / (d + F), 2 * F * F / ((d + F) ** 2)


def _model_rows(pca, vertices, n):
    """Scaled basis rows (k, 3, n) of ``vertices`` for the first n components of a PCA model."""
    if pca is None or n == 0:
        return np.zeros((len(vertices), 3, n))
    rows = (3 * np.asarray(vertices)[:, None] + np.arange(3)).ravel()
    return (np.asarray(pca.basis[rows, :n], np.float64) * pca.std[:n]).reshape(len(vertices), 3, n)


def vertex_derivatives(p: RenderParameter, blocks: ParameterBlocks, points, shape_rows, expression_rows):
    """Window positions (2, n) of model points (n, 3) and their derivatives (n, 2, G) with
    respect to the geometry blocks; also the eye points (n, 3) and d eye/dθ (n, 3, G)."""
    mv = projection.model_view(p)
    A = mv[:3, :3]
    Rv_t = projection.world_to_eye(p.view)[:3, :3]
    eye = np.einsum("nj,ij->ni", points, A) + mv[:3, 3]
    proj = _Projection(p)
    win = proj.window(eye)
    s, g = blocks.slices, blocks.geometry.stop
    d_eye = np.zeros((len(points), 3, g))
    dR = pose_rotation_derivatives(p.pose) * p.pose.scaling
    for k in range(3):
        d_eye[:, :, k] = np.einsum("nj,ij->ni", points, Rv_t @ dR[k])
    tr = s["translation"]
    d_eye[:, :, tr] = Rv_t[None, :, :tr.stop - tr.start]
    d_eye[:, :, s["shape"]] = np.einsum("ij,njk->nik", A, shape_rows)
    d_eye[:, :, s["expression"]] = np.einsum("ij,njk->nik", A, expression_rows)
    d_win = np.einsum("nij,njk->nik", proj.derivative(eye), d_eye)
    if blocks.fit_focal:
        d_win[:, :, s["focal"].start] = proj.focal_derivative(win).T
    return win, d_win, eye, d_eye, proj


def vertex_normal_derivatives(points, triangles, vertices, d_points_of):
    """Unit vertex normals (k, 3) of ``vertices`` (the unweighted sum of the adjacent unit face
    normals, normalised, as ``mesh.vertex_normals``) and their derivatives (k, 3, P), where
    ``d_points_of(ids)`` gives d point/dθ (len(ids), 3, P) of any vertices.

    A face's unnormalised normal c = (b − a) × (c − a) moves as dc = Σ_corners [e]ₓ d(corner) with
    e = c − b at a, a − c at b, b − a at c; its unit normal by (I − f̂f̂ᵀ)/|c| dc. Summed over each
    vertex's faces these are 3×3 blocks of one block-sparse matrix (vertex × ring vertex) applied to
    the ring's point derivatives once: a product over the basis columns instead of per-face arrays
    of them."""
    want = np.zeros(len(points), bool)
    want[vertices] = True
    tri = triangles[want[triangles].any(1)]
    if len(tri) == 0:
        P = d_points_of(np.zeros(0, np.int64)).shape[2]
        return np.zeros((len(vertices), 3)), np.zeros((len(vertices), 3, P))
    ring, inv = np.unique(tri, return_inverse=True)
    corners = inv.reshape(-1, 3)
    pts = points[ring]
    a, b, c = (pts[corners[:, k]] for k in range(3))
    cr = _cross(b - a, c - a)
    length = np.sqrt(np.einsum("mi,mi->m", cr, cr))
    ok = length > 0
    safe = np.where(ok, length, 1.0)
    f = np.where(ok[:, None], cr / safe[:, None], 0.0)
    unit = (np.eye(3) - f[:, :, None] * f[:, None, :]) * (ok / safe)[:, None, None]
    F = np.stack([unit @ _skew(c - b), unit @ _skew(a - c), unit @ _skew(b - a)], 1)    # (m, corner, 3, 3)
    local = np.searchsorted(ring, vertices)
    row_of = np.full(len(ring), -1)
    row_of[local] = np.arange(len(local))
    m = len(tri)
    summed = np.repeat(corners, 3, axis=1).ravel()        # per block: the vertex whose normal it sums into
    moved = np.tile(corners, (1, 3)).ravel()              # and the corner whose motion it carries
    keep = np.flatnonzero(row_of[summed] >= 0)
    order = keep[np.argsort(row_of[summed[keep]], kind="stable")]
    indptr = np.concatenate([[0], np.cumsum(np.bincount(row_of[summed[order]], minlength=len(local)))])
    blocks = np.broadcast_to(F[:, None], (m, 3, 3, 3, 3)).reshape(m * 9, 3, 3)[order]
    # as CSR (duplicates kept: summed by the product): its product is 2.4× faster than BSR's here
    N = scipy.sparse.bsr_matrix((blocks, moved[order], indptr), shape=(3 * len(local), 3 * len(ring))).tocsr()
    dP = d_points_of(ring)
    dS = (N @ dP.reshape(3 * len(ring), -1)).reshape(len(local), 3, -1)
    S = np.zeros((len(ring), 3))
    np.add.at(S, corners.ravel(), np.repeat(f, 3, axis=0))
    S = S[local]
    ls = np.linalg.norm(S, axis=1)
    ok = ls > 0
    nrm = np.divide(S, ls[:, None], out=np.zeros_like(S), where=ok[:, None])
    # d n̂ = (I − n̂n̂ᵀ) dS / |S|, in place (a vertex without a normal: 0)
    along = np.einsum("ni,nik->nk", nrm, dS)
    dS -= nrm[:, :, None] * along[:, None, :]
    dS[ok] /= ls[ok, None, None]
    dS[~ok] = 0.0
    return nrm, dS


def _cross(u, v):
    """Cross products along axis 1 of (n, 3[, P]) arrays (broadcasting over the rest)."""
    return np.stack([u[:, 1] * v[:, 2] - u[:, 2] * v[:, 1], u[:, 2] * v[:, 0] - u[:, 0] * v[:, 2],
                     u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]], 1)


def _skew(e):
    """The cross-product matrices [e]ₓ (n, 3, 3) of vectors e (n, 3): [e]ₓ v = e × v."""
    z = np.zeros(len(e))
    return np.stack([np.stack([z, -e[:, 2], e[:, 1]], 1), np.stack([e[:, 2], z, -e[:, 0]], 1),
                     np.stack([-e[:, 1], e[:, 0], z], 1)], 1)


# -- pixels ------------------------------------------------------------------------------------

@dataclass(frozen=True, eq=False)
class PixelLinearisation:
    """Face pixels (K,) of a visibility, their colours rows (3, K) and d colour/dδ (3, K, P)
    (columns of blocks not asked for are zero); the screen barycentrics (K, 3) of each pixel in its
    triangle and their gradients (K, 3, 2) with respect to the sample position (per pixel of window
    x, y); for the image motion of the surface point under a pixel (:meth:`motion_of`) the
    triangles' corners (K, 3) as rows of ``vertex_motion``, the window motion (n, 2, G) of those
    vertices with respect to the geometry blocks (G = 0 without them)."""

    pixels: np.ndarray
    rgb: np.ndarray
    jacobian: np.ndarray
    screen_barycentrics: np.ndarray
    barycentric_gradients: np.ndarray
    corners: np.ndarray
    vertex_motion: np.ndarray

    @property
    def geometry_columns(self) -> int:
        """G: the geometry blocks' columns the motion has (0 without the geometry)."""
        return self.vertex_motion.shape[2]

    def motion_of(self, rows) -> np.ndarray:
        """The image motion (n, 2, G) of the surface point under pixels ``rows`` (pixels): Σⱼ sⱼ dvⱼ."""
        s = self.screen_barycentrics[rows]
        c = self.corners[rows]
        return sum(s[:, j, None, None] * self.vertex_motion[c[:, j]] for j in range(3))

    def edge_distance(self, rows, direction) -> np.ndarray:
        """Distance (pixels) from the sample positions of pixels ``rows`` along ``direction``
        (n, 2) (unit steps) to the edge where they leave their triangle (inf: never)."""
        s = self.screen_barycentrics[rows]
        rate = np.einsum("nid,nd->ni", self.barycentric_gradients[rows], direction)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(rate < 0, -s / rate, np.inf)
        return np.clip(t.min(1), 0.0, None)


@dataclass(frozen=True)
class _Shading:
    """A pixel shading's values and how they move: the factor (K, 3) the albedo is multiplied by,
    the light basis (K, n_L); with the geometry: ``surface`` (K, 3 channels, 3 corners), the factor's
    change per unit of a corner's perspective barycentric (the corner's own surface quantity held);
    ``vertex_rows`` (n, 3, G), the per-vertex quantity's derivatives (local: the unit normal; PRT:
    the transferred radiance per channel) and ``mixing`` (K, 3 channels, 3), the factor's change per
    unit of the barycentric sum of that quantity; ``rotation`` (K, 3 channels, 3), its change with
    yaw, pitch, roll at a fixed surface."""
    factor: np.ndarray
    light_cols: np.ndarray
    surface: np.ndarray = None
    vertex_rows: np.ndarray = None
    mixing: np.ndarray = None
    rotation: np.ndarray = None


def linearise_pixels(renderer, p: RenderParameter, blocks: ParameterBlocks, visibility=None,
                     geometry: bool = True) -> PixelLinearisation:
    """The colours of the face pixels of ``visibility`` (default: ``p``'s own) at ``p`` with the
    visibility held fixed, and their derivatives; ``geometry=False`` leaves the geometry blocks'
    columns zero (the appearance blocks only: cheaper).

    The geometry columns are a sum over each pixel's three corners of small per-pixel coefficient
    matrices (3 channels × F) times per-vertex derivative rows (F × G) — the window motion (2), the
    rasterizer's depth q (1, perspective) and the shading's per-vertex quantity (3) —, as the chain
    rule through the perspective barycentrics and the shading gives them (module docstring):
    per-pixel arrays are G columns wide once, at the end."""
    model = renderer.model
    vis = renderer.visibility(p) if visibility is None else visibility
    K, P = vis.count, blocks.size
    s = blocks.slices
    tris = model.triangles[vis.triangles]
    used, inv = np.unique(tris, return_inverse=True)
    corner = inv.reshape(K, 3)
    momo = p.momo
    shape = renderer.shape(momo)
    pts = shape.points[used]
    g = blocks.geometry.stop if geometry else 0
    shape_rows = _model_rows(model.shape, used, blocks.n_shape) if geometry else np.zeros((len(used), 3, blocks.n_shape))
    expr_rows = (_model_rows(model.expression, used, blocks.n_expression) if geometry
                 else np.zeros((len(used), 3, blocks.n_expression)))
    win, d_win, eye, d_eye, proj = vertex_derivatives(p, blocks, pts, shape_rows, expr_rows)
    d_win, d_eye = d_win[:, :, :g], d_eye[:, :, :g]
    # screen barycentrics of the fixed pixel positions and their gradients G (K, 3, 2)
    W = vis.width
    px, py = (vis.pixels % W).astype(np.float64), (vis.pixels // W).astype(np.float64)
    vx, vy = win[0][corner], win[1][corner]                 # (K, 3)
    ax, ay, bx, by, cx, cy = vx[:, 0], vy[:, 0], vx[:, 1], vy[:, 1], vx[:, 2], vy[:, 2]
    area = (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)
    sb = ((ax - cx) * (py - cy) - (ay - cy) * (px - cx)) / area
    sc = ((bx - ax) * (py - ay) - (by - ay) * (px - ax)) / area
    sbar = np.stack([1 - sb - sc, sb, sc], 1)
    G = np.zeros((K, 3, 2))
    G[:, 1, 0], G[:, 1, 1] = (cy - ay) / area, (ax - cx) / area
    G[:, 2, 0], G[:, 2, 1] = (ay - by) / area, (bx - ax) / area
    G[:, 0] = -G[:, 1] - G[:, 2]
    # perspective barycentrics w and their motion: dwᵢ = Σⱼ [−sⱼ·TGᵢ]·dvⱼ + Σⱼ Bqᵢⱼ·dqⱼ
    # (ds = −G·Σⱼ sⱼ dvⱼ; u = s/q, w = u/Σu: TG = Σₗ Tᵢₗ Gₗ/qₗ with T = (δ − w)/Σu)
    if proj.ortho:
        w, TG, Bq, dq_v = sbar, G, None, None
    else:
        q, dq_dz = proj.depth(eye)
        qc = q[corner]
        U = (sbar / qc).sum(1, keepdims=True)
        w = sbar / qc / U
        Gq = G / qc[:, :, None]
        TG = (Gq - w[:, :, None] * Gq.sum(1, keepdims=True)) / U[:, :, None]
        Bq = -(np.eye(3)[None] - w[:, :, None]) / U[:, :, None] * (sbar / (qc * qc))[:, None, :]
        dq_v = dq_dz[:, None] * d_eye[:, 2, :]                               # (n, g)
    albedo_c = renderer.colors(momo)[used][corner]                            # (K, corner, channel)
    albedo = np.einsum("kj,kjc->kc", w, albedo_c)                            # (K, 3)
    transfer = getattr(renderer, "transfer", None)
    shade = (_local_shading if transfer is None else _prt_shading)(renderer, p, blocks, used, corner, w, geometry)
    shading = shade.factor
    M, offset = color_transform_matrix(p.color_transform)
    rgb = np.einsum("kj,ij->ki", albedo * shading, M) + offset
    # d rgb = M · d(albedo ⊙ shading): M is folded into each block's per-pixel coefficients
    J = np.zeros((3, K, P))
    if g:
        # colour c = albedo_c · shading_c: its change per unit of barycentric i (corner i's
        # albedo and surface quantity held)
        a = shading[:, :, None] * albedo_c.transpose(0, 2, 1) + albedo[:, :, None] * shade.surface  # (K, c, i)
        features = [(-np.einsum("kci,kid->kcd", a, TG)[:, :, None, :] * sbar[:, None, :, None], d_win)]
        if Bq is not None:
            features.append((np.einsum("kci,kij->kcj", a, Bq)[..., None], dq_v[:, None, :]))
        features.append((albedo[:, :, None, None] * w[:, None, :, None] * shade.mixing[:, :, None, :],
                         shade.vertex_rows))
        C = np.einsum("ic,kcjf->kijf", M, np.concatenate([c for c, _ in features], 3))   # (K, out, corner, F)
        V = np.concatenate([v for _, v in features], 1)                                 # (n, F, g)
        _corner_sums(C, V, corner, J[:, :, :g])
        J[:, :, 0:3] += np.einsum("ic,kc,kcr->ikr", M, albedo, shade.rotation)
    color_rows = _model_rows(model.color, used, blocks.n_color)              # (n, 3, nc)
    d_color = np.einsum("kj,kjcn->kcn", w, color_rows[corner]) * shading[:, :, None]
    light = s["light"]
    nl = p.environment_map.array.shape[0]
    for i in range(3):
        J[i, :, s["color"]] = sum(M[i, c] * d_color[:, c, :] for c in range(3) if M[i, c] != 0.0)
        for c in range(3):          # channel c of coefficient l lights channel c, mixed into i
            if M[i, c] != 0.0:
                J[i, :, light.start + c:light.stop:3] = (M[i, c] * albedo[:, c:c + 1]) * shade.light_cols[:, :nl]
    return PixelLinearisation(vis.pixels, rgb.T, J, sbar, G, corner, d_win)


def _corner_sums(C, V, corner, out):
    """out (3, K, g) = Σⱼ C[k, :, j, :] · V[corner[k, j]] for per-pixel coefficients C (K, 3, 3, F)
    and per-vertex rows V (n, F, g): one sparse (3K × n·F, 3F entries a row) times dense product —
    faster than any batched per-pixel product here (scipy's CSR kernel streams the rows of V)."""
    K, F = C.shape[0], C.shape[3]
    n, g = V.shape[0], V.shape[2]
    if K == 0 or g == 0:
        return
    data = np.ascontiguousarray(C.transpose(1, 0, 2, 3)).reshape(-1)            # rows (out, k), then (j, f)
    cols = (corner[:, :, None] * F + np.arange(F)).reshape(K, 3 * F)
    indices = np.broadcast_to(cols, (3, K, 3 * F)).reshape(-1)
    S = scipy.sparse.csr_matrix((data, indices, np.arange(0, 9 * K * F + 1, 3 * F)), shape=(3 * K, n * F))
    out[...] = (S @ V.reshape(n * F, g)).reshape(3, K, g)


def _local_shading(renderer, p, blocks, used, corner, w, geometry) -> _Shading:
    """Irradiance Σₗ kₗ Lₗ Yₗ(n̂) of the interpolated unit world normal; its per-vertex quantity is
    the vertex's unit normal (model frame)."""
    s = blocks.slices
    model = renderer.model
    shape = renderer.shape(p.momo)
    g = blocks.geometry.stop if geometry else 0
    if g and (blocks.n_shape or blocks.n_expression):
        def d_points(ids):          # the shape and expression columns only (the rest move no normal)
            return np.concatenate([_model_rows(model.shape, ids, blocks.n_shape),
                                   _model_rows(model.expression, ids, blocks.n_expression)], 2)
        nrm_v, d_coeff = vertex_normal_derivatives(shape.points, model.triangles, used, d_points)
        d_nrm_v = np.zeros((len(used), 3, g))
        d_nrm_v[:, :, s["shape"].start:s["expression"].stop] = d_coeff
    else:
        nrm_v, d_nrm_v = shape.normals[used], np.zeros((len(used), 3, g))
    sign = np.sign(p.pose.scaling or 1.0)
    R = projection.pose_rotation(p.pose) * sign
    nrm_c = nrm_v[corner]                                                   # (K, corner, 3)
    m = np.einsum("kj,kjx->kx", w, nrm_c)                                   # model-frame normal (K, 3)
    n = np.einsum("kj,ij->ki", m, R)
    length = np.linalg.norm(n, axis=1)
    safe = np.where(length > 0, length, 1.0)
    nh = n / safe[:, None]
    L = p.environment_map.array
    nl = min(len(L), 9)
    Lk = sh.LAMBERT_KERNEL[:nl, None] * L[:nl]                               # (nl, 3)
    Y = sh.basis_rows(nh.T, nl)                                              # (nl, K)
    shading = np.einsum("lc,lk->kc", Lk, Y)
    light_cols = (sh.LAMBERT_KERNEL[:nl, None] * Y).T                        # (K, nl)
    if len(L) > nl:
        light_cols = np.concatenate([light_cols, np.zeros((len(nh), len(L) - nl))], 1)
    if g == 0:
        return _Shading(shading, light_cols)
    grad = sh.basis_gradient_rows(nh.T, nl)                                  # (nl, 3, K)
    gs = np.einsum("lc,lxk->kcx", Lk, grad)                                  # d shading_c / d n̂ (K, 3, 3)
    gn = (gs - np.einsum("kcx,kx->kc", gs, nh)[:, :, None] * nh[:, None, :]) / safe[:, None, None]   # d/d n
    t = np.einsum("kcy,yx->kcx", gn, R)                                      # d shading_c / d m (model frame)
    dR = pose_rotation_derivatives(p.pose) * sign
    rotation = np.einsum("kcy,ryx,kx->kcr", gn, dR, m)
    return _Shading(shading, light_cols, np.einsum("kcx,kix->kci", t, nrm_c), d_nrm_v, t, rotation)


def _prt_shading(renderer, p, blocks, used, corner, w, geometry) -> _Shading:
    """PRT radiance factor Σᵢ wᵢ Tᵢᵀ D(Rᵀ) L; its per-vertex quantity is the vertex's transferred
    radiance per channel, moving with the transfer's linear model (shape, expression)."""
    s = blocks.slices
    g = blocks.geometry.stop if geometry else 0
    tm = renderer.transfer_model
    T = renderer.transfer(p.momo)[used]                                      # (n_used, nT)
    nT = T.shape[1]
    L = p.environment_map.array
    L = np.vstack([L, np.zeros((max(0, nT - len(L)), 3))])[:nT]
    D, dD = model_light_derivatives(p.pose, nT)
    Lm = D @ L
    S_v = np.einsum("vn,nc->vc", T, Lm)                                      # (n_used, 3)
    S_c = S_v[corner]                                                        # (K, corner, 3)
    shading = np.einsum("kj,kjc->kc", w, S_c)
    t_pix = np.einsum("kj,kjn->kn", w, T[corner])                            # (K, nT)
    light_cols = np.einsum("kn,nm->km", t_pix, D)                            # (K, nT) world-light basis
    if g == 0:
        return _Shading(shading, light_cols)
    d_S = np.zeros((len(used), 3, g))
    for name, slopes in (("shape", tm.T), ("expression", tm.E)):
        sl = s[name]
        k = min(sl.stop - sl.start, slopes.shape[0])
        if k:
            d_S[:, :, sl.start:sl.start + k] = np.einsum("jnm,mc->ncj", np.asarray(slopes[:k][:, used], np.float64), Lm)
    rotation = np.einsum("kn,rnc->kcr", t_pix, np.einsum("rnm,mc->rnc", dD, L))
    mixing = np.broadcast_to(np.eye(3), (len(w), 3, 3))
    return _Shading(shading, light_cols, S_c.transpose(0, 2, 1), d_S, mixing, rotation)


@dataclass(frozen=True, eq=False)
class AppearanceBasis:
    """What the rendered face pixels are linear in, for fixed geometry: per pixel (K of them)
    the albedo (K, 3), d albedo/d colour coefficient (K, 3, n_c), the light basis (K, n_L) — the
    radiance per unit SH coefficient of a channel, before the albedo (local: kₗ·Yₗ(n̂); PRT: the
    transfer's model-frame projection of the world light) — and the colour transform
    c' = M c + offset. rgb = M·(albedo ⊙ (light_basis · L)) + offset."""

    pixels: np.ndarray
    albedo: np.ndarray
    color_basis: np.ndarray
    light_basis: np.ndarray
    M: np.ndarray
    offset: np.ndarray

    def rgb(self, albedo, L) -> np.ndarray:
        """(K, 3) colours for per-pixel albedo (K, 3) and light L (n_L, 3)."""
        pre = albedo * np.einsum("kl,lc->kc", self.light_basis, L)
        return np.einsum("kj,ij->ki", pre, self.M) + self.offset

    def light_jacobian(self, scale=None) -> np.ndarray:
        """d rgb / d L (K, 3, n_L·3), coefficient-major with channels inner (the light block's order),
        each pixel's rows × ``scale`` (K,) if given."""
        albedo = self.albedo if scale is None else self.albedo * scale[:, None]
        AM = albedo[:, None, :] * self.M[None]                                    # (K, 3 out, 3 in)
        J = AM[:, :, None, :] * self.light_basis[:, None, :, None]
        return J.reshape(len(self.pixels), 3, 3 * self.light_basis.shape[1])

    def color_jacobian(self, L, scale=None) -> np.ndarray:
        """d rgb / d colour coefficients (K, 3, n_c) under light L, each pixel's rows × ``scale``
        (K,) if given."""
        shading = np.einsum("kl,lc->kc", self.light_basis, L)
        if scale is not None:
            shading = shading * scale[:, None]
        if not (self.M - np.diag(np.diag(self.M))).any():                        # a diagonal M: a scaling
            return self.color_basis * (shading * np.diag(self.M))[:, :, None]
        return np.einsum("ic,kcn->kin", self.M, self.color_basis * shading[:, :, None])


def appearance_basis(renderer, p: RenderParameter, color_rows: np.ndarray) -> AppearanceBasis:
    """The :class:`AppearanceBasis` of ``p``'s face pixels from the renderer's cached fragments;
    ``color_rows``: the colour model's scaled modes per vertex (N, 3, n_c) (:func:`color_rows_of`)."""
    frag = renderer.fragments(p)
    vis = frag.visibility
    L = p.environment_map.array
    transfer = getattr(frag, "transfer", None)
    if transfer is not None:
        bands = sh.bands_for(transfer.shape[0])
        D = sh.rotation_matrix(projection.pose_rotation(p.pose).T, bands)
        light = np.einsum("nk,nm->km", transfer, D)[:, :len(L)]
        if light.shape[1] < len(L):
            light = np.concatenate([light, np.zeros((light.shape[0], len(L) - light.shape[1]))], 1)
    else:
        nl = min(len(L), 9)
        light = (sh.LAMBERT_KERNEL[:nl, None] * sh.basis_rows(frag.normals, nl)).T
        if len(L) > nl:
            light = np.concatenate([light, np.zeros((light.shape[0], len(L) - nl))], 1)
    corners = renderer.model.triangles[vis.triangles]                        # (K, 3)
    b = vis.bcc_rows
    basis = color_rows[corners[:, 0]] * b[0][:, None, None]
    for j in (1, 2):
        basis += color_rows[corners[:, j]] * b[j][:, None, None]
    M, offset = color_transform_matrix(p.color_transform)
    return AppearanceBasis(vis.pixels, np.ascontiguousarray(frag.albedo.T), basis, light, M, offset)


def color_rows_of(model, n_color: int) -> np.ndarray:
    """The colour model's first ``n_color`` scaled modes per vertex (N, 3, n_color): each vertex's
    modes contiguous, as the pixels' corners gather them."""
    N = model.n_vertices
    U = np.asarray(model.color.basis[:, :n_color], np.float64) * model.color.std[:n_color]
    return np.ascontiguousarray(U.reshape(N, 3, n_color))


def render_fixed(renderer, p: RenderParameter, visibility) -> np.ndarray:
    """Colours rows (3, K) of ``visibility``'s pixels at ``p`` with that visibility held fixed
    (the function :func:`linearise_pixels` differentiates; for checks)."""
    blocks = blocks_for(renderer, p, False, False)
    return linearise_pixels(renderer, p, blocks, visibility, geometry=False).rgb


def landmark_linearisation(lm_model, p: RenderParameter, blocks: ParameterBlocks):
    """Landmark window positions (k, 2) and d/dδ (k, 2, P) (:class:`.LandmarkModel` rows)."""
    k = len(lm_model.names)
    pts = lm_model.points(p.momo.shape, p.momo.expression)
    shape_rows = np.zeros((k, 3, blocks.n_shape))
    ns = min(blocks.n_shape, lm_model.basis.shape[1])
    shape_rows[:, :, :ns] = lm_model.basis[:, :ns].reshape(k, 3, ns)
    expr_rows = np.zeros((k, 3, blocks.n_expression))
    ne = min(blocks.n_expression, lm_model.expression_basis.shape[1])
    expr_rows[:, :, :ne] = lm_model.expression_basis[:, :ne].reshape(k, 3, ne)
    win, d_win, *_ = vertex_derivatives(p, blocks, pts, shape_rows, expr_rows)
    J = np.zeros((k, 2, blocks.size))
    J[:, :, :blocks.geometry.stop] = d_win
    return win.T, J
