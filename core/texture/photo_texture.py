"""Textures of a fitted face in its UV layout: the photo projected onto the fitted surface
(lighting included), and the albedo with the fitted light — and with PRT the self-shadowing —
divided out, so that the face can be relit.

Conventions
* A texture is (S, S, 3) float, row 0 = the top of the image = v 1 (Blender's and glTF's UV
  convention with the image stored top row first); texel (i, j) = (column, row) has its centre
  at uv ((i + ½)/S, 1 − (j + ½)/S). Texels no triangle covers (the gutter) get the value of the
  nearest covered texel, so bilinear and mip-mapped lookups see no dark seams.
* Photo pixels have their centres at integer window coordinates (the rasterizer samples there);
  the photo is sampled bilinearly at a surface point's projection (:func:`projection.project`
  of the fit's render parameters, which are those of the *whole* photo, as ``fit.rps``).
* Colours are the model's: linear RGB in [0, 1], the photo's values used as they are — the
  fitter compares them so.

Per texel: the surface point (barycentric in the UV layout), its normal, its visibility from the
fitted camera (depth against the fitted face's visibility buffer at the photo's resolution), the
view cosine. The photo's weight is smoothstep over the view cosine (``grazing``), zero where
occluded or outside the photo, and eased in over ``feather`` texels from occlusion boundaries; the
rest is filled from the model (its rendered colour for the photo texture, its albedo for the
de-lit one).

Specular highlights (the fit's shading is diffuse) are detected, not modelled: where the photo is
brighter than the fitted model's rendering by a near-white excess (:func:`highlight_weight`) its
weight goes to 0, so the model's albedo fills in — a specular term in the fit would add
parameters one photo hardly pins down and that the diffuse transfer of PRT cannot carry.

De-lighting: photo = C(albedo ⊙ shading) with C the fitted colour transform (affine, inverted
exactly) and shading the SH irradiance — local: Σₗ kₗYᵢ(n)Lᵢ (the local renderer's 9
coefficients), PRT: the interpolated transfer T(α, β)·L in the model frame (all bands, as the PRT
renderer). Where the shading's luminance is below ``dark`` × its median over the visible face,
division is unsafe: those texels are flagged and eased over to the model albedo; results are
clamped to [0, 1] (clamped texels counted).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
from scipy import ndimage

from ..errors import MomoError
from ..model.mesh import vertex_normals
from ..render import projection, sh
from ..render.params import ColorTransform, RenderParameter
from ..render.raster import rasterize
from ..render.renderer import MoMoRenderer, PRTRenderer, apply_color_transform, light_in_model_frame
from .uv import CornerUV, corner_uvs

MAX_SIZE = 8192


class TextureError(MomoError):
    pass


@dataclass(frozen=True)
class TextureOptions:
    """size: texels per side; grazing: view cosines (c₀, c₁) over which the photo's weight rises
    from 0 to 1; feather: texels over which the weight eases in at occlusion and photo
    boundaries; dark: shading luminance, as a fraction of its median on the visible face, below
    which de-lighting falls back to the model albedo; depth_tolerance: fraction of the camera
    distance a texel may lie behind the visible surface and still count as visible;
    highlight: how much brighter (luminance, colour values) than the fitted model's rendering a
    near-white excess must be to count as a specular highlight (:func:`highlight_weight`; None:
    none detected)."""

    size: int = 1024
    grazing: tuple = (0.15, 0.45)
    feather: float | None = None        # default size / 128
    dark: float = 0.15
    depth_tolerance: float = 0.01
    highlight: float | None = 0.08

    def __post_init__(self):
        if not isinstance(self.size, (int, np.integer)) or not 8 <= self.size <= MAX_SIZE:
            raise TextureError(f"texture size must be an integer in 8–{MAX_SIZE}, got {self.size!r}")
        c0, c1 = self.grazing
        if not 0.0 <= c0 < c1 <= 1.0:
            raise TextureError(f"grazing cosines must satisfy 0 ≤ c₀ < c₁ ≤ 1, got {self.grazing}")
        if not 0.0 < self.dark < 1.0:
            raise TextureError(f"dark must be in (0, 1), got {self.dark}")

    @property
    def feather_texels(self) -> float:
        return float(self.feather) if self.feather is not None else self.size / 128.0


@dataclass(frozen=True, eq=False)
class TexelSurface:
    """The texels the UV layout covers: flat indices j·S + i, their triangle and barycentrics."""

    size: int
    texels: np.ndarray        # (K,) int64
    triangles: np.ndarray     # (K,) triangle ids
    bcc_rows: np.ndarray      # (3, K)
    mesh_triangles: np.ndarray

    def interpolate_rows(self, vertex_rows: np.ndarray) -> np.ndarray:
        c = np.take(self.mesh_triangles, self.triangles, axis=0).T
        b = self.bcc_rows
        return (np.take(vertex_rows, c[0], axis=1) * b[0] + np.take(vertex_rows, c[1], axis=1) * b[1]
                + np.take(vertex_rows, c[2], axis=1) * b[2])

    def mask(self) -> np.ndarray:
        m = np.zeros(self.size * self.size, bool)
        m[self.texels] = True
        return m.reshape(self.size, self.size)

    @cached_property
    def _nearest_texel(self):
        """Per texel of the image, the flat index of the nearest covered texel (for the gutter)."""
        _, (ri, ci) = ndimage.distance_transform_edt(~self.mask(), return_indices=True)
        return (ri * self.size + ci).ravel()

    def image(self, value_rows: np.ndarray, fill_gutter: bool = True) -> np.ndarray:
        """(S, S, C) image of per-texel rows (C, K); the gutter dilated from the nearest texel."""
        C = value_rows.shape[0]
        img = np.zeros((self.size * self.size, C))
        img[self.texels] = value_rows.T
        if fill_gutter and self.texels.size < self.size * self.size:
            img = img[self._nearest_texel]
        return img.reshape(self.size, self.size, C)


def texel_surface(uv, triangles: np.ndarray, size: int) -> TexelSurface:
    """Rasterise the layout (per vertex (N, 2) or a :class:`~core.texture.uv.CornerUV` with
    seams): texel centres in window coordinates are x = u·S − ½, y = (1 − v)·S − ½. The texels'
    triangles and barycentrics refer to the mesh's ``triangles`` either way."""
    uvs, corners = corner_uvs(uv, triangles)
    window = np.stack([uvs[:, 0] * size - 0.5, (1.0 - uvs[:, 1]) * size - 0.5, np.zeros(len(uvs))], 1)
    tris = np.asarray(triangles, np.int64)
    vis = rasterize(window, corners, size, size)
    return TexelSurface(size, vis.pixels, vis.triangles, vis.bcc_rows, tris)


def vertex_texture(uv, triangles, vertex_values, size: int) -> np.ndarray:
    """Per-vertex values (N, C) rasterised into the UV layout: an (S, S, C) texture."""
    surf = texel_surface(uv, triangles, size)
    return surf.image(surf.interpolate_rows(np.ascontiguousarray(np.asarray(vertex_values, np.float64).T)))


def dilate_into_gutter(img: np.ndarray, covered: np.ndarray) -> np.ndarray:
    """Copy every uncovered texel from its nearest covered one (Euclidean)."""
    if covered.all() or not covered.any():
        return img
    _, (ri, ci) = ndimage.distance_transform_edt(~covered, return_indices=True)
    return img[ri, ci]


def inverse_color_transform(ct: ColorTransform, rgb_rows: np.ndarray) -> np.ndarray:
    """The colour before the fitted colour transform: M⁻¹((c′ − offset) ⊘ gain) with
    M = k·I + (1 − k)·1·wᵀ (w the luminance weights)."""
    if ct.is_neutral:
        return rgb_rows
    gain = np.asarray(ct.gain, np.float64)
    if np.any(np.abs(gain) < 1e-6) or abs(ct.color_contrast) < 1e-6:
        raise TextureError("the fit's colour transform cannot be undone (a gain or the contrast is 0)")
    k = ct.color_contrast
    w = np.array([0.3, 0.59, 0.11])
    M = k * np.eye(3) + (1 - k) * np.outer(np.ones(3), w)
    y = (rgb_rows - np.asarray(ct.offset)[:, None]) / gain[:, None]
    return np.linalg.solve(M, y)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _bilinear(img: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """(3, K) samples of img (H, W, ≥3) at window positions (pixel centres at integers)."""
    H, W = img.shape[:2]
    x = np.clip(x, 0.0, W - 1.0)
    y = np.clip(y, 0.0, H - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), W - 2) if W > 1 else np.zeros(len(x), np.int64)
    y0 = np.minimum(np.floor(y).astype(np.int64), H - 2) if H > 1 else np.zeros(len(y), np.int64)
    fx, fy = x - x0, y - y0
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    out = np.empty((3, len(x)))
    for c in range(3):
        ch = img[..., c]
        out[c] = ((ch[y0, x0] * (1 - fx) + ch[y0, x1] * fx) * (1 - fy)
                  + (ch[y1, x0] * (1 - fx) + ch[y1, x1] * fx) * fy)
    return out


@dataclass(frozen=True, eq=False)
class FaceTextures:
    """The result of :func:`bake`: (S, S, 3) textures, (S, S) maps, and figures.

    photo: the photo on the surface, the model's rendering where the photo does not show it;
    albedo_local / albedo_prt: de-lit with local shading / with PRT (``None`` without a transfer
    model); model_albedo: the fitted model albedo; weight: the photo's weight; dark_local /
    dark_prt: where the shading was too dark to divide by; covered: the layout's texels."""

    size: int
    photo: np.ndarray
    albedo_local: np.ndarray
    albedo_prt: np.ndarray | None
    model_albedo: np.ndarray
    weight: np.ndarray
    dark_local: np.ndarray
    dark_prt: np.ndarray | None
    covered: np.ndarray
    stats: dict = field(default_factory=dict)

    @property
    def albedo(self) -> np.ndarray:
        """The de-lit texture: with self-shadowing divided out when a transfer model was given."""
        return self.albedo_prt if self.albedo_prt is not None else self.albedo_local

    def delighting_difference(self, gain: float = 4.0) -> np.ndarray:
        """|PRT − local de-lit albedo| × gain: where self-shadowing changed the texture."""
        if self.albedo_prt is None:
            raise TextureError("the local/PRT difference needs a transfer model")
        return np.clip(np.abs(self.albedo_prt - self.albedo_local) * gain, 0.0, 1.0)


def check_fit_for_model(model, params: RenderParameter, what: str = "the fit") -> None:
    """One-line error when ``params`` has more coefficients than ``model`` has components."""
    ranks = model.ranks()
    for name, values in (("shape", params.momo.shape), ("color", params.momo.color),
                         ("expression", params.momo.expression)):
        if len(values) > ranks.get(name, 0):
            raise TextureError(f"{what} has {len(values)} {name} coefficients, the model {ranks.get(name, 0)}: "
                               "a fit of another model?")


def bake(model, params: RenderParameter, photo: np.ndarray, uv: np.ndarray, transfer_model=None,
         options: TextureOptions = TextureOptions(), face_probability=None) -> FaceTextures:
    """Photo and de-lit albedo textures of the fit ``params`` (of the whole ``photo``, (H, W, 3|4)),
    in stages: the fitted surface at every texel, where the camera sees it, the photo's weight,
    the shading, then the de-lighting (local, and PRT with a transfer model). ``face_probability``
    (H, W) or None: the fit's occlusion segmentation over the photo — the photo's weight is
    multiplied by it, so hair, glasses or a hand in front of the face are filled from the model,
    not painted into the texture."""
    return bake_several(model, [params], [photo], uv, transfer_model, options,
                        None if face_probability is None else [face_probability])


# several photos: each texel's photos weighted by their weight to this power, so that the photo
# that sees it best dominates and a grazing view adds little (1 would average them evenly)
BLEND_SHARPNESS = 4.0


def bake_several(model, params_list, photos, uv, transfer_model=None,
                 options: TextureOptions = TextureOptions(), face_probabilities=None) -> FaceTextures:
    """The textures of one face seen in several photos (a joint fit: one identity, each photo
    its fit's parameters). Per texel every photo is de-lit with its own light, colour transform
    and expression's surface; the photos are blended with weights (weight × safe shading)^
    :data:`BLEND_SHARPNESS` — the one that sees the texel best dominates — and the model fills in
    by 1 − the largest weight. The photo texture blends the photos' samples alike. One photo:
    :func:`bake`'s textures exactly. ``face_probabilities``: per photo its segmentation's P(face)
    over the photo (H, W) or None (:func:`bake`)."""
    if len(params_list) != len(photos) or not photos:
        raise TextureError(f"{len(params_list)} fits and {len(photos)} photos: give them in pairs")
    first = params_list[0].momo
    for k, p in enumerate(params_list[1:], 2):
        if tuple(p.momo.shape) != tuple(first.shape) or tuple(p.momo.color) != tuple(first.color):
            raise TextureError(f"fit {k} has another face than fit 1 (shape or colour coefficients differ): "
                               "the fits of one texture are of one identity (a joint fit)")
    masks = list(face_probabilities) if face_probabilities is not None else [None] * len(photos)
    if len(masks) != len(photos):
        raise TextureError(f"{len(masks)} segmentations for {len(photos)} photos")
    layers = []
    surf = None
    for k, (params, photo, mask) in enumerate(zip(params_list, photos, masks), 1):
        photo, uv = _checked_inputs(model, params, photo, uv, transfer_model)
        if mask is not None and np.shape(mask) != photo.shape[:2]:
            raise TextureError(f"segmentation {k} is {np.shape(mask)[1]}×{np.shape(mask)[0]}, its photo "
                               f"{photo.shape[1]}×{photo.shape[0]}")
        if surf is None:
            surf = texel_surface(uv, model.triangles, options.size)
            if surf.texels.size == 0:
                raise TextureError("the UV layout covers no texel")
        layers.append(_photo_layer(model, params, photo, surf, transfer_model, options, mask))
    albedo = layers[0]["albedo"]
    stats = {"size": options.size, "texels": int(surf.texels.size), "photos": len(layers)}
    W = np.max([l["weight"] for l in layers], axis=0)
    stats.update(photo_fraction=round(float(W.mean()), 4),
                 visible_fraction=round(float(np.any([l["visible"] for l in layers], axis=0).mean()), 4))
    if any(m is not None for m in masks):
        stats["occluded_fraction"] = round(float(np.mean([l["occluded"] for l in layers], axis=0).mean()), 4)
    stats["highlight_fraction"] = round(float(np.mean([l["highlight"] for l in layers], axis=0).mean()), 4)
    photo_rows = _blend([(l["weight"], l["sample"]) for l in layers], W, layers[0]["rendered"])
    albedo_local, dark_local = _blend_delit(layers, "local", albedo, options, stats)
    albedo_prt = dark_prt = None
    if layers[0]["shading_prt"] is not None:
        albedo_prt, dark_prt = _blend_delit(layers, "prt", albedo, options, stats)
    if len(layers) > 1:
        stats["per_photo_fraction"] = [round(float(l["weight"].mean()), 4) for l in layers]

    def flag(m):
        return surf.image(m[None].astype(np.float64), fill_gutter=False)[..., 0] > 0.5

    for label, rows in (("photo", photo_rows), ("de-lit", albedo_local), ("weight", W[None])):
        if not np.isfinite(rows).all():
            raise TextureError(f"the fit's parameters give no finite {label} texture (a light, colour transform or "
                               "camera beyond what can be rendered)")
    return FaceTextures(
        options.size, surf.image(photo_rows), surf.image(albedo_local),
        surf.image(albedo_prt) if albedo_prt is not None else None, surf.image(albedo),
        surf.image(W[None], fill_gutter=False)[..., 0], flag(dark_local),
        flag(dark_prt) if dark_prt is not None else None, surf.mask(), stats)


def _photo_layer(model, params, photo, surf, transfer_model, options, face_probability=None) -> dict:
    """One photo at every texel: its surface (with its expression), visibility, weight (× the
    segmentation's P(face) at the texel's pixel, given one), sample, linear colour, shadings and
    the model's rendering under its light."""
    points, vals, T = _surface_at_texels(model, params, surf, transfer_model)
    p_model, n_model, albedo = vals[0:3], vals[3:6], vals[6:9]
    n_model = n_model / np.maximum(np.sqrt((n_model * n_model).sum(0)), 1e-12)
    eye, cos, x, y, inside = _camera_view(params, p_model, n_model)
    visible = inside & (cos > 0) & _unoccluded(model, params, points, eye, x, y, options.depth_tolerance)
    weight = _photo_weight(surf, cos, visible, options)
    occluded = np.zeros(weight.shape, bool)
    if face_probability is not None:
        m = np.clip(_bilinear(np.asarray(face_probability, np.float64)[..., None].repeat(3, 2), x, y)[0], 0.0, 1.0)
        occluded = visible & (m < 0.5)
        weight = weight * m
    sample = _bilinear(photo, x, y)
    shading_local, shading_prt = _shading(params, n_model, T, vals[9:])
    ct = params.color_transform
    rendered = apply_color_transform(ct, albedo * (shading_prt if shading_prt is not None else shading_local))
    highlight = np.zeros(weight.shape, bool)
    if options.highlight is not None:
        # against the rendering corrected by the residual's local level: a broad mismatch of the
        # fitted light (a fair skin's excess is nearly white too) is no highlight, a small sharp
        # excess is
        local = rendered + _local_mean(surf, sample - rendered, weight > 0, options.size / HIGHLIGHT_SCALE)
        w_spec = highlight_weight(sample, local, options.highlight)
        highlight = visible & (w_spec < 0.5)
        weight = weight * w_spec
    return {"albedo": albedo, "visible": visible, "weight": weight, "occluded": occluded, "highlight": highlight,
            "sample": sample,
            "rendered": rendered,
            "linear": inverse_color_transform(ct, sample), "shading_local": shading_local,
            "shading_prt": shading_prt}


def _blend(weighted, W, fill):
    """Σ wₖ^s vₖ / Σ wₖ^s where any photo sees the texel, × the largest weight W, + (1 − W) × fill;
    one photo: w v + (1 − w) fill."""
    if len(weighted) == 1:
        w, v = weighted[0]
        return w * v + (1 - w) * fill
    p = np.array([w for w, _ in weighted]) ** BLEND_SHARPNESS
    total = p.sum(0)
    mixed = sum(pk * v for pk, (_, v) in zip(p, weighted)) / np.where(total > 0, total, 1.0)
    return W * mixed + (1 - W) * fill


def _blend_delit(layers, label, albedo, options, stats):
    """Each photo de-lit with its own shading (:func:`_delight`), blended by weight × safe shading."""
    if len(layers) == 1:
        l = layers[0]
        return _delight(l["linear"], l[f"shading_{label}"], l["visible"], l["weight"], albedo, options, stats, label)
    parts, darks = [], []
    for k, l in enumerate(layers):
        raw, w, dark = _delit_photo(l["linear"], l[f"shading_{label}"], l["visible"], l["weight"], options)
        parts.append((w, raw))
        darks.append(dark & l["visible"])
    W = np.max([w for w, _ in parts], axis=0)
    out = _blend(parts, W, albedo)
    dark = np.all([d | ~l["visible"] for d, l in zip(darks, layers)], axis=0) & np.any(darks, axis=0)
    stats[f"dark_fraction_{label}"] = round(float(dark.mean()), 4)
    return out, dark


def _delit_parts(linear, shading, visible, options):
    """The photo's linear colour divided by the shading (unclamped), how safe that is per texel
    (0 at ``dark`` × the median shading over the visible face, 1 at twice that) and where it is dark."""
    lum = 0.3 * shading[0] + 0.59 * shading[1] + 0.11 * shading[2]
    ref = np.median(lum[visible]) if visible.any() else np.median(lum)
    ref = ref if ref > 0 else 1.0
    r = lum / ref
    safe = np.where(shading > 1e-6 * ref, shading, 1e-6 * ref)
    return linear / safe, _smoothstep((r - options.dark) / options.dark), r < options.dark


def _delit_photo(linear, shading, visible, weight, options):
    """One photo's de-lit colour (clamped to [0, 1]), its weight eased out where its shading is
    dark, and where it is dark."""
    raw, ok, dark = _delit_parts(linear, shading, visible, options)
    return np.clip(raw, 0.0, 1.0), weight * ok, dark


def _checked_inputs(model, params, photo, uv, transfer_model):
    """The photo and the UV layout as arrays; one-line errors for what does not fit together."""
    photo = np.asarray(photo)
    if photo.ndim != 3 or photo.shape[2] < 3 or min(photo.shape[:2]) < 2:
        raise TextureError(f"expected an RGB(A) photo, got an array of shape {photo.shape}")
    W, H = params.image_size.width, params.image_size.height
    if (photo.shape[1], photo.shape[0]) != (W, H):
        raise TextureError(f"the photo is {photo.shape[1]}×{photo.shape[0]} but the fit is of a {W}×{H} image "
                           "(use the fit's whole-photo parameters, fit.rps)")
    if params.environment_map.is_empty:
        raise TextureError("the fit has a directional light, no SH environment map: de-lighting needs SH")
    check_fit_for_model(model, params)
    if isinstance(uv, CornerUV):
        if np.asarray(uv.corners).shape != (model.n_triangles, 3):
            raise TextureError(f"UV layout of {len(uv.corners)} triangles for a model of {model.n_triangles}")
    else:
        uv = np.asarray(uv, np.float64)
        if uv.shape != (model.n_vertices, 2):
            raise TextureError(f"UV layout of {uv.shape[0]} vertices for a model of {model.n_vertices}")
    if transfer_model is not None:
        transfer_model.check_model(model)
    return photo, uv


def _surface_at_texels(model, params, surf, transfer_model):
    """The fitted instance's vertices (N, 3), and per texel (columns) the rows position (3),
    normal (3), albedo (3) and, with a transfer model, the transfer (n); the transfer (N, n) or None."""
    momo = params.momo
    expr = (momo.expression or None) if model.has_expression else None
    points = model.shape_points(momo.shape or None, expr)
    rows = [points.T, vertex_normals(points, model.triangles).T, model.colors(momo.color or None).T]
    T = None
    if transfer_model is not None:
        T = transfer_model.predict(momo.shape, momo.expression)
        rows.append(T.T)
    return points, surf.interpolate_rows(np.ascontiguousarray(np.vstack(rows))), T


def _camera_view(params, p_model, n_model):
    """Per texel: eye position (K, 3), view cosine, window x and y, and whether it projects into
    the image in front of the camera."""
    mv = projection.model_view(params)
    eye = projection.transform_points(mv, p_model.T)
    n_eye = mv[:3, :3] @ n_model
    n_eye /= np.maximum(np.sqrt((n_eye * n_eye).sum(0)), 1e-12)
    if np.linalg.det(mv[:3, :3]) < 0:
        n_eye = -n_eye
    if params.camera.orthographic:
        view = np.tile([[0.0], [0.0], [1.0]], (1, eye.shape[0]))
    else:
        view = -eye.T / np.maximum(np.linalg.norm(eye, axis=1), 1e-12)
    cos = (n_eye * view).sum(0)
    win = projection.ndc_to_window(params.image_size, projection.eye_to_ndc(params.camera, eye))
    x, y = win[:, 0], win[:, 1]
    W, H = params.image_size.width, params.image_size.height
    inside = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1) & (eye[:, 2] < 0)
    return eye, cos, x, y, inside


def _unoccluded(model, params, points, eye, x, y, tolerance):
    """Whether each texel's distance is that of the visible surface at its nearest pixel (within
    ``tolerance`` × the distance)."""
    W, H = params.image_size.width, params.image_size.height
    mv = projection.model_view(params)
    vis = MoMoRenderer(model).visibility(params)
    eye_v = projection.transform_points(mv, points)
    depth = np.full(W * H, np.inf)
    depth[vis.pixels] = -vis.interpolate_rows(np.ascontiguousarray(eye_v[:, 2:3].T), model.triangles)[0]
    xi = np.clip(np.rint(x), 0, W - 1).astype(np.int64)
    yi = np.clip(np.rint(y), 0, H - 1).astype(np.int64)
    d = -eye[:, 2]
    return d <= depth[yi * W + xi] + tolerance * np.abs(d)


HIGHLIGHT_SCALE = 24.0     # the residual's local level: a Gaussian of σ = texture size / this (texels)


def _local_mean(surf, rows, valid, sigma):
    """(3, K): the texels' ``rows`` (3, K) averaged over their ``valid`` neighbours in the layout
    with a Gaussian of ``sigma`` texels (0 where none is near)."""
    S = surf.size
    num = np.zeros((3, S * S))
    den = np.zeros(S * S)
    num[:, surf.texels] = rows * valid
    den[surf.texels] = valid
    num = ndimage.gaussian_filter(num.reshape(3, S, S), (0, sigma, sigma), mode="constant").reshape(3, -1)
    den = ndimage.gaussian_filter(den.reshape(S, S), sigma, mode="constant").ravel()
    return num[:, surf.texels] / np.maximum(den[surf.texels], 1e-6) * (den[surf.texels] > 1e-6)


def highlight_weight(sample: np.ndarray, rendered: np.ndarray, excess: float) -> np.ndarray:
    """Per texel, 1 − how surely the photo's colour ``sample`` (3, K) holds a specular highlight
    the fitted model's diffuse rendering ``rendered`` (3, K) does not: the excess sample −
    rendered, where it is brighter (luminance) by more than ``excess`` and white — the same amount
    added to every channel the photo did not clip (smallest at least 0.75 × largest), enough to
    clip the ones it did (a shading error's excess is the skin's colour, red-heavy: 0.6 for a fair
    skin, less for darker ones) —, weighs the photo down to 0 over one more ``excess``. A
    highlight is the light's colour added on the skin's: the diffuse de-lighting would bake it into
    the albedo as a white streak."""
    sample, rendered = np.asarray(sample, np.float64), np.asarray(rendered, np.float64)
    d = sample - rendered
    lum = np.array([0.3, 0.59, 0.11]) @ d
    clipped = sample >= 0.995
    hi = np.where(clipped, -np.inf, d).max(0)
    lo = np.where(clipped, np.inf, d).min(0)
    added = np.where(clipped.all(0), d.max(0), hi)              # the white added, from the unclipped channels
    even = clipped.all(0) | (lo >= 0.75 * np.maximum(hi, 1e-12))
    reaches = np.where(clipped, rendered + 1.25 * added + 0.02 >= 1.0, True).all(0)
    white = even & reaches & (added > 0)
    surety = np.clip((lum - excess) / excess, 0.0, 1.0) * white
    return np.where(np.isfinite(surety), 1.0 - surety, 1.0)


def _photo_weight(surf, cos, visible, options):
    """The photo's weight per texel: the view angle's smoothstep × visibility eased in from the
    occlusion boundaries and the layout's edge."""
    c0, c1 = options.grazing
    w_view = _smoothstep((cos - c0) / (c1 - c0))
    S = options.size
    vis_map = np.zeros(S * S)
    vis_map[surf.texels] = visible
    # outside the layout counts as unseen: the weight also eases out towards the mask's edge,
    # where bilinear samples of the silhouette would take in the background
    soft = ndimage.gaussian_filter(vis_map.reshape(S, S), options.feather_texels, mode="constant").ravel()[surf.texels]
    return w_view * visible * _smoothstep(2.0 * soft - 1.0)


def _shading(params, n_model, T, transfer_rows):
    """Irradiance of albedo 1 per texel (3, K): local (9 SH coefficients, Lambert) and, with a
    transfer model, PRT (the transfer with the light in the model frame; else None)."""
    R = projection.pose_rotation(params.pose) * np.sign(params.pose.scaling or 1.0)
    shading_local = sh.lambert_irradiance_rows(R @ n_model, params.environment_map.array)
    if T is None:
        return shading_local, None
    L = light_in_model_frame(params, T.shape[1])
    return shading_local, L.T @ transfer_rows[:T.shape[1]]


def _delight(linear, shading, visible, weight, albedo, options, stats, label):
    """The photo's linear colour divided by the shading, eased over to the model albedo where the
    photo is not seen or the shading is dark; records the dark and clamped fractions in ``stats``."""
    raw, ok, dark = _delit_parts(linear, shading, visible, options)
    clamped = ((raw < 0) | (raw > 1)).any(0) & (weight * ok > 0)
    w = weight * ok
    out = w * np.clip(raw, 0.0, 1.0) + (1 - w) * albedo
    stats[f"dark_fraction_{label}"] = round(float((dark & visible).mean()), 4)
    stats[f"clamped_fraction_{label}"] = round(float(clamped.mean()), 4)
    return out, dark


def render_textured(model, params: RenderParameter, uv: np.ndarray, texture: np.ndarray, lit: bool = False,
                    transfer_model=None, clear=(0.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """RGBA image (H, W, 4) of the fitted face with ``texture`` (S, S, 3) looked up bilinearly at
    every pixel's interpolated UV. ``lit=False``: the texture as it is (a photo texture carries
    its light); ``lit=True``: texture as albedo × the fitted shading (PRT with a transfer model,
    else local), then the colour transform — the renderers' image with the texture's albedo."""
    renderer = MoMoRenderer(model)
    frag = renderer.fragments(params)
    vis = frag.visibility
    uvs, corners = corner_uvs(uv, model.triangles)
    t_uv = vis.interpolate_rows(np.ascontiguousarray(uvs.T), corners)
    S = texture.shape[0]
    rgb = _bilinear(np.asarray(texture, np.float64), t_uv[0] * S - 0.5, (1.0 - t_uv[1]) * S - 0.5)
    if lit:
        if transfer_model is not None:
            prt = PRTRenderer(model, transfer_model)
            f = prt.fragments(params)
            L = light_in_model_frame(params, f.transfer.shape[0])
            shading = L.T @ f.transfer
        else:
            shading = sh.lambert_irradiance_rows(frag.normals, params.environment_map.array)
        rgb = apply_color_transform(params.color_transform, rgb * shading)
    return vis.compose_rows((rgb[0], rgb[1], rgb[2], 1.0), clear)


__all__ = ["TextureError", "TextureOptions", "TexelSurface", "FaceTextures", "texel_surface", "vertex_texture",
           "dilate_into_gutter", "inverse_color_transform", "check_fit_for_model", "bake", "render_textured"]
