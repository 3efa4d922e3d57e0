"""Local-illumination Morphable Model renderer (scalismo-faces' MoMoRenderer), numpy.

render(params) = instance → vertex normals → visibility buffer (culling, z-buffer) →
per-pixel interpolated albedo and world normal → SH Lambert shading (albedo ·
Σ kₗ Yᵢ(n) Lᵢ, no 1/π; only the first 9 coefficients) — or the directional light when
the environment map is empty — → colour transform → RGBA image (H, W, 4) with alpha 1
exactly on face pixels and the clear colour elsewhere (default transparent black).

Caches (memoised by the parameters that matter, like the reference's ``cached(5)``):
the instance (shape / colour coefficients), the visibility buffer (shape, pose, view,
camera, image size) and the per-pixel fragments, so that a light- or colour-only change
re-shades the cached fragments without re-rasterising.
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from . import projection, sh
from .landmarks import TLMSLandmark
from .outline import silhouette_window
from ..model.mesh_names import is_contour
from ..model.mesh import face_normals_and_corners, incidence_matrix, vertex_normals
from .params import ColorTransform, RenderParameter
from .raster import VisibilityBuffer, backface_keep_affine, perspective_inv_depth, rasterize


class _LRU:
    def __init__(self, size):
        self.size, self.data = size, OrderedDict()

    def get(self, key, make):
        hit = self.data.get(key)
        if hit is not None:
            self.data.move_to_end(key)
            return hit
        value = make()
        self.data[key] = value
        if len(self.data) > self.size:
            self.data.popitem(last=False)
        return value


@dataclass(frozen=True, eq=False)
class ShapeInstance:
    """A shape of the model with what every pose needs from it (model frame)."""

    points: np.ndarray              # (N, 3)
    normals: np.ndarray             # (N, 3) unit vertex normals
    face_normal_rows: np.ndarray    # (3, M) unit face normals (zero if degenerate)
    normal_dot_a: np.ndarray        # (M,) face normal · first corner (for culling)

    def __iter__(self):             # ``pts, normals = renderer.shape(momo)``
        return iter((self.points, self.normals))


@dataclass(frozen=True, eq=False)
class Fragments:
    """Per covered pixel, as rows (3, K): albedo, unit world normal; and (lazily, only the
    specular light needs them) the world positions."""

    visibility: VisibilityBuffer
    albedo: np.ndarray
    normals: np.ndarray
    model_points: np.ndarray = None     # (N, 3) of the instance, for ``positions``
    triangles: np.ndarray = None
    model_to_world: np.ndarray = None   # 4×4

    @cached_property
    def positions(self) -> np.ndarray:
        """World positions (3, K) of the pixels' surface points."""
        local = self.visibility.interpolate_rows(np.ascontiguousarray(self.model_points.T), self.triangles)
        M = self.model_to_world
        return M[:3, :3] @ local + M[:3, 3:4]


def apply_color_transform(ct: ColorTransform, rgb_rows: np.ndarray) -> np.ndarray:
    """gain ⊙ (contrast·c + (1 − contrast)·lum(c)) + offset on rows (3, K);
    lum = 0.3r + 0.59g + 0.11b."""
    if ct.is_neutral:
        return rgb_rows
    lum = 0.3 * rgb_rows[0] + 0.59 * rgb_rows[1] + 0.11 * rgb_rows[2]
    k = ct.color_contrast
    gain, offset = np.asarray(ct.gain)[:, None], np.asarray(ct.offset)[:, None]
    return gain * (k * rgb_rows + (1 - k) * lum) + offset


def shade(params: RenderParameter, frag: Fragments) -> np.ndarray:
    """Shaded, colour-transformed RGB rows (3, K) of the fragments."""
    env = params.environment_map
    if not env.is_empty:
        rgb = frag.albedo * sh.lambert_irradiance_rows(frag.normals, env.array)
    else:
        rgb = _directional(params, frag)
    return apply_color_transform(params.color_transform, rgb)


def _directional(params, frag):
    light = params.directional_light
    l_dir = np.asarray(light.direction, np.float64)
    l_dir = l_dir / np.linalg.norm(l_dir)
    n = frag.normals
    ndl = np.clip(l_dir @ n, 0.0, None)
    rgb = frag.albedo * (np.asarray(light.ambient)[:, None] + np.asarray(light.diffuse)[:, None] * ndl)
    if any(light.specular):
        v = np.asarray(params.view.translation)[:, None] - frag.positions
        v /= np.sqrt((v * v).sum(0))
        h = v + l_dir[:, None]
        h /= np.sqrt((h * h).sum(0))
        spec = np.clip((n * h).sum(0), 0.0, None) ** light.shininess
        rgb = rgb + np.asarray(light.specular)[:, None] * spec
    return rgb


class MoMoRenderer:
    """Renders a :class:`~momo_prt.core.model.morphable.MorphableModel` from render parameters."""

    def __init__(self, model, clear_color=(0.0, 0.0, 0.0, 0.0), cache_size=5):
        self.model = model
        self.clear_color = tuple(float(c) for c in clear_color)
        self._shapes, self._colors = _LRU(cache_size), _LRU(cache_size)
        self._identities, self._expressions = _LRU(cache_size), _LRU(cache_size)
        self._vis, self._frags, self._normals = _LRU(cache_size), _LRU(cache_size), _LRU(cache_size)
        self._incidence = incidence_matrix(model.n_vertices, model.triangles)

    # -- model instance ------------------------------------------------------------------
    def _shape_key(self, momo):
        return momo.shape, momo.expression

    def shape(self, momo) -> ShapeInstance:
        """The instance's shape: points, model-frame vertex normals (unpacks as
        ``points, normals``) and the face data for culling."""
        def make():
            model = self.model
            if model.has_expression:        # model.shape_points, its two parts remembered apart: a move
                # of the identity keeps the expression's vector and the other way round (the same sum)
                identity = self._identities.get(momo.shape, lambda: model.identity_vector(momo.shape))
                expression = self._expressions.get(momo.expression, lambda: model.expression_vector(momo.expression))
                pts = (identity + expression).reshape(-1, 3)
            else:
                pts = model.shape_points(momo.shape or None)
            fn, a = face_normals_and_corners(pts, self.model.triangles)
            normals = vertex_normals(pts, self.model.triangles, self._incidence, fn)
            return ShapeInstance(pts, normals, fn, fn[0] * a[0] + fn[1] * a[1] + fn[2] * a[2])
        return self._shapes.get(self._shape_key(momo), make)

    def colors(self, momo) -> np.ndarray:
        return self._colors.get(momo.color, lambda: self.model.colors(momo.color or None))

    # -- geometry ----------------------------------------------------------------------------
    def _geometry_key(self, p: RenderParameter):
        return self._shape_key(p.momo), p.pose, p.view, p.camera, p.image_size

    def visibility(self, params: RenderParameter) -> VisibilityBuffer:
        def make():
            shape = self.shape(params.momo)
            tris = self.model.triangles
            mv = projection.model_view(params)
            eye = projection.transform_points(mv, shape.points)
            win = projection.ndc_to_window(params.image_size, projection.eye_to_ndc(params.camera, eye))
            keep = backface_keep_affine(shape.face_normal_rows, shape.normal_dot_a, mv)
            q = None if params.camera.orthographic else perspective_inv_depth(win[:, 2], params.camera.near,
                                                                              params.camera.far)
            return rasterize(win, tris, params.image_size.width, params.image_size.height, keep, q)
        return self._vis.get(self._geometry_key(params), make)

    def world_normals(self, params: RenderParameter) -> np.ndarray:
        """(3, K) unit world normals of the covered pixels (the vertex normals interpolated,
        rotated by the pose; zero where they cancel) — a geometry's, shared by its colours."""
        def make():
            vis = self.visibility(params)
            _, normals = self.shape(params.momo)
            R = projection.pose_rotation(params.pose) * np.sign(params.pose.scaling or 1.0)
            n = R @ vis.interpolate_rows(np.ascontiguousarray(normals.T), self.model.triangles)
            length = np.sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])
            return np.divide(n, length, out=np.zeros_like(n), where=length > 0)
        return self._normals.get(self._geometry_key(params), make)

    def fragments(self, params: RenderParameter) -> Fragments:
        def make():
            vis = self.visibility(params)
            pts, _ = self.shape(params.momo)
            tris = self.model.triangles
            albedo = vis.interpolate_rows(np.ascontiguousarray(self.colors(params.momo).T), tris)
            return Fragments(vis, albedo, self.world_normals(params), pts, tris,
                             projection.model_to_world(params.pose))
        return self._frags.get((self._geometry_key(params), params.momo.color), make)

    # -- images ------------------------------------------------------------------------------
    def face_pixels(self, params: RenderParameter):
        """(pixels (K,), shaded RGB rows (3, K)) of the face pixels — the fitter's fast path."""
        frag = self.fragments(params)
        return frag.visibility.pixels, shade(params, frag)

    def render(self, params: RenderParameter) -> np.ndarray:
        """RGBA float image (H, W, 4): row 0 is the top; alpha 1 on face pixels."""
        pixels, rgb = self.face_pixels(params)
        return self.visibility(params).compose_rows((rgb[0], rgb[1], rgb[2], 1.0), self.clear_color)

    def render_mask(self, params: RenderParameter) -> np.ndarray:
        return self.visibility(params).mask()

    # -- landmarks ---------------------------------------------------------------------------
    def landmark_window(self, params: RenderParameter, names=None):
        """Window coordinates (k, 3) of model landmarks on the instance; the outline's sliding
        points (``mesh_names.CONTOUR``) where the instance's silhouette is (:mod:`.outline`)."""
        names = list(self.model.landmarks) if names is None else list(names)
        pts, _ = self.shape(params.momo)
        idx = [self.model.landmarks[n].vertex for n in names]
        win = projection.project(params, pts[idx])
        outline = [i for i, n in enumerate(names) if is_contour(n)]
        if outline:
            win[outline] = silhouette_window(self.model, params, pts, [names[i] for i in outline])
        return names, win

    def render_landmarks(self, params: RenderParameter, names=None, occlusion=False) -> list:
        """TLMS 2D landmarks. ``occlusion=False`` marks all visible, as the reference does;
        True tests each against the depth buffer (hidden by the face or off-image → invisible)."""
        names, win = self.landmark_window(params, names)
        visible = np.ones(len(names), bool)
        if occlusion:       # (the outline's sliding points lie on the silhouette: always seen)
            visible = self.vertex_visibility(params, [self.model.landmarks[n].vertex for n in names])
            visible |= np.array([is_contour(n) for n in names], bool)
        return [TLMSLandmark(n, (float(w[0]), float(w[1])), bool(v)) for n, w, v in zip(names, win, visible)]

    def vertex_visibility(self, params: RenderParameter, vertices=None) -> np.ndarray:
        """Whether each vertex (all, or the indices ``vertices``) is seen in the rendering: its
        projection lies on the image and nothing is in front of it — the depth of the surface
        drawn at the pixel its window position rounds to (the rasterizer samples integer window
        positions) is not nearer than the vertex by more than 1 % of the face's extent. A vertex
        whose pixel no triangle covers (on the silhouette) counts as seen. Bool array (k,)."""
        W, H = params.image_size.width, params.image_size.height
        vis = self.visibility(params)
        pts, _ = self.shape(params.momo)
        idx = np.arange(len(pts)) if vertices is None else np.asarray(vertices, np.int64)
        eye = projection.eye_points(params, pts)
        win = projection.project(params, pts[idx])
        tol = 0.01 * float(np.linalg.norm(pts.max(0) - pts.min(0)) * abs(params.pose.scaling))
        finite = np.isfinite(win[:, :2]).all(1)
        x = np.where(finite, np.round(np.nan_to_num(win[:, 0])), -1).astype(np.int64)
        y = np.where(finite, np.round(np.nan_to_num(win[:, 1])), -1).astype(np.int64)
        inside = finite & (x >= 0) & (x < W) & (y >= 0) & (y < H)
        pixel = np.where(inside, y * W + x, 0)
        tri = np.where(inside, vis.triangle_image().ravel()[pixel], -1)
        bcc = np.zeros((W * H, 3))
        bcc[vis.pixels] = vis.bcc
        covered = tri >= 0
        z_surface = np.full(len(idx), -np.inf)
        corners = self.model.triangles[tri[covered]]
        z_surface[covered] = (bcc[pixel[covered]] * eye[corners, 2]).sum(1)
        # eye z is negative: larger = nearer
        return inside & (~covered | (eye[idx, 2] >= z_surface - tol))


@dataclass(frozen=True, eq=False)
class PRTFragments(Fragments):
    """Fragments plus the per-pixel interpolated transfer rows (n, K) (model frame)."""

    transfer: np.ndarray = None


def light_in_model_frame(params: RenderParameter, n_coeffs: int) -> np.ndarray:
    """SH light (n, 3) rotated from the world frame into the model frame: D(R_poseᵀ)·L.

    A world function f becomes f(R ω_model) in the model frame; with D(R) mapping a
    function's coefficients to those of f(Rᵀω), that is D(Rᵀ).
    """
    L = params.environment_map.array
    bands = sh.bands_for(n_coeffs)
    L = np.vstack([L, np.zeros((max(0, n_coeffs - len(L)), 3))])[:n_coeffs]
    R = projection.pose_rotation(params.pose)
    return sh.rotation_matrix(R.T, bands) @ L


class PRTRenderer(MoMoRenderer):
    """MoMoRenderer with self-shadowing: vertex radiance = albedo ⊙ (T(α)ᵀ L_model).

    T(α) comes from a :class:`~momo_prt.core.model.transfer_model.LinearTransferModel` of the
    model's first K shape components; the environment map (world frame, as in ``.rps``)
    is rotated into the model frame by the inverse pose rotation. All SH bands of the
    transfer are used (the local renderer uses 9 coefficients at most). Same interface,
    visibility buffer and caches as the local renderer; light- and colour-only changes
    re-shade the cached per-pixel transfer. With an empty environment map the
    directional light is shaded locally (no PRT), as in the local renderer.
    """

    def __init__(self, model, transfer_model, clear_color=(0.0, 0.0, 0.0, 0.0), cache_size=5):
        transfer_model.check_model(model)
        super().__init__(model, clear_color, cache_size)
        self.transfer_model = transfer_model
        self._transfers, self._pixel_transfers = _LRU(cache_size), _LRU(cache_size)

    def transfer(self, momo) -> np.ndarray:
        """Per-vertex transfer (N, n) of the instance's shape and expression."""
        tm = self.transfer_model
        key = (momo.shape[:tm.n_components], momo.expression[:tm.n_expression_components])
        return self._transfers.get(key, lambda: tm.predict(momo.shape, momo.expression))

    def fragments(self, params: RenderParameter) -> PRTFragments:
        def make():
            base = MoMoRenderer.fragments(self, params)
            return PRTFragments(base.visibility, base.albedo, base.normals, base.model_points, base.triangles,
                                base.model_to_world, self.pixel_transfer(params))
        return self._frags.get(("prt", self._geometry_key(params), params.momo.color), make)

    def pixel_transfer(self, params: RenderParameter) -> np.ndarray:
        """(n, K) the transfer interpolated at the covered pixels — a geometry's, shared by its colours."""
        def make():
            T = self.transfer(params.momo)
            return self.visibility(params).interpolate_rows(np.ascontiguousarray(T.T), self.model.triangles)
        return self._pixel_transfers.get(self._geometry_key(params), make)

    def face_pixels(self, params: RenderParameter):
        frag = self.fragments(params)
        if params.environment_map.is_empty:
            rgb = shade(params, frag)
        else:
            L = light_in_model_frame(params, frag.transfer.shape[0])
            rgb = apply_color_transform(params.color_transform,         # einsum: the same bits whatever
                                        frag.albedo * np.einsum("kc,kn->cn", L, frag.transfer))   # BLAS's threads
        return frag.visibility.pixels, rgb

    def vertex_radiance(self, params: RenderParameter) -> np.ndarray:
        """Per-vertex PRT radiance (N, 3) before the colour transform (for inspection)."""
        T = self.transfer(params.momo)
        L = light_in_model_frame(params, T.shape[1])
        return self.colors(params.momo) * (T @ L)
