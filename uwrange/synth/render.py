"""The ray tracer: render a stereo pair of a scene through flat ports, with ground truth.

Per pixel (and per sub-pixel sample, for anti-aliasing) a ray is built from the in-air lens
model (``cv2.undistortPointsIter`` with convergence criteria), refracted through the port by
vector Snell (``uwrange.optics.refraction``), intersected with analytic objects, shaded, attenuated and
back-scattered by the water, blurred by forward scatter, and quantised with sensor noise.
Everything is vectorised numpy, processed in chunks of rays to bound memory.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.synth.geometry import SceneObject
from uwrange.synth.medium import (
    WaterOptics,
    apply_forward_scatter,
    attenuate,
    to_8bit_bgr,
    water_optics,
)
from uwrange.synth.rig import StereoRig, subpixel_offsets
from uwrange.synth.textures import checkerboard_albedo, material_albedo

__all__ = ["Scene", "BoardTexture", "StereoRender", "render_stereo", "render_view", "render_truth",
           "trace_nearest"]

_CHUNK = 600_000


@dataclass(frozen=True)
class BoardTexture:
    """Checkerboard print on a :class:`~uwrange.synth.geometry.Plane` (material 'checker').

    ``print_image``: another print of the same squares (a ChArUco board), grey (H, W) in
    [0, 1], spanning exactly the ``(cols + 1) x (rows + 1)`` squares (its top-left at board
    coordinates ``(-square_m, -square_m)``); the border stays white.
    """

    cols: int
    rows: int
    square_m: float
    border_m: float
    print_image: np.ndarray | None = field(default=None, repr=False, compare=False)


@dataclass
class Scene:
    """Objects, medium and light.

    Parameters
    ----------
    objects : list of SceneObject
        Ids must be unique and in 1..254 (0 = nothing hit).
    water : str
        Medium preset name (``air``, ``clear``, ``coastal``, ``turbid``).
    light_dir : tuple
        Unit vector *towards* the main (sun / down-welling) light, world frame.
    ambient : float
        Ambient fraction of the illumination.
    lamp : float
        Strength of a lamp at the camera (0 = off): irradiance ``lamp / r^2``, attenuated both ways.
    board : BoardTexture or None
        Texture of objects whose material is ``checker``.
    """

    objects: list[SceneObject]
    water: str = "clear"
    light_dir: tuple[float, float, float] = (-0.25, -1.0, -0.45)
    ambient: float = 0.45
    lamp: float = 0.0
    exposure: float = 1.0
    board: BoardTexture | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        ids = [o.object_id for o in self.objects]
        if len(set(ids)) != len(ids) or any(not 1 <= i <= 254 for i in ids):
            raise InputError(f"expected unique object ids in 1..254, got {ids}")
        self.optics: WaterOptics = water_optics(self.water)

    def describe(self) -> dict:
        return {"water": self.water, "light_dir": list(self.light_dir), "ambient": self.ambient,
                "lamp": self.lamp, "exposure": self.exposure,
                "objects": [o.describe() for o in self.objects], **self.meta}


@dataclass
class StereoRender:
    """A rendered pair with ground truth for the left camera.

    Attributes
    ----------
    left, right : ndarray (H, W, 3) uint8
        BGR images.
    depth_m : ndarray (H, W) float32
        Truth depth Z (m) in the physical left camera frame at each pixel centre; NaN = no hit.
    ids : ndarray (H, W) uint8
        Object id hit by the pixel-centre ray (0 = none).
    target_mask : ndarray (H, W) bool
        Pixels whose centre ray hits a target object.
    """

    left: np.ndarray
    right: np.ndarray
    depth_m: np.ndarray
    ids: np.ndarray
    target_mask: np.ndarray


def print_albedo(uv_m: np.ndarray, board: BoardTexture, *, black: float = 0.06,
                 white: float = 0.86) -> np.ndarray:
    """Albedo (N, 3) of a board's ``print_image`` at board coordinates (bilinear; white outside)."""
    img = board.print_image
    h, w = img.shape
    px_per_m = w / ((board.cols + 1) * board.square_m)
    xy = ((np.asarray(uv_m, np.float64) + board.square_m) * px_per_m - 0.5).astype(np.float32)
    count, width = xy.shape[0], 4096
    pad = (-count) % width
    maps = np.pad(xy, ((0, pad), (0, 0)), constant_values=-10).reshape(-1, width, 2)
    value = cv2.remap(img.astype(np.float32), maps[..., 0], maps[..., 1], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=1.0).reshape(-1)[:count]
    return np.repeat((black + (white - black) * value.astype(np.float64))[:, None], 3, axis=1)


def trace_nearest(objects: list[SceneObject], o: np.ndarray, w: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Nearest hit distance ``t`` (inf = miss) and the index into ``objects`` (-1 = miss)."""
    best_t = np.full(o.shape[0], np.inf)
    best_i = np.full(o.shape[0], -1, dtype=np.int64)
    for k, obj in enumerate(objects):
        bound = obj.bounding_sphere()
        if bound is None:
            t = obj.intersect(o, w)
        else:
            # Cheap ray-vs-bounding-sphere cull; exact intersection only for candidates.
            oc = o - bound[0]
            b = np.einsum("ij,ij->i", oc, w)
            c = np.einsum("ij,ij->i", oc, oc) - bound[1] ** 2
            cand = np.flatnonzero((b * b - c >= 0) & ((b < 0) | (c < 0)))
            t = np.full(o.shape[0], np.inf)
            if cand.size:
                t[cand] = obj.intersect(o[cand], w[cand])
        closer = t < best_t
        best_t = np.where(closer, t, best_t)
        best_i = np.where(closer, k, best_i)
    return best_t, best_i


def _shade(scene: Scene, o, w, t, idx) -> np.ndarray:
    """Radiance (N, 3) at the hits; zeros for misses."""
    radiance = np.zeros((o.shape[0], 3))
    light = np.asarray(scene.light_dir, dtype=np.float64)
    light /= np.linalg.norm(light)
    for k, obj in enumerate(scene.objects):
        sel = idx == k
        if not np.any(sel):
            continue
        p = o[sel] + t[sel, None] * w[sel]
        normal, uv = obj.surface(p)
        # Two-sided surfaces (planes): shade the side that faces the ray.
        facing = np.sum(normal * w[sel], axis=1) > 0
        normal = np.where(facing[:, None], -normal, normal)
        if obj.material == "checker":
            if scene.board is None:
                raise InputError("expected a BoardTexture for an object with material 'checker'")
            b = scene.board
            # The plane's uv origin is the rectangle centre; the board's is inner corner (0, 0).
            centre_uv = np.array([(b.cols - 1) * b.square_m / 2, (b.rows - 1) * b.square_m / 2])
            if b.print_image is None:
                albedo = checkerboard_albedo(uv + centre_uv, square_m=b.square_m, cols=b.cols,
                                             rows=b.rows, border_m=b.border_m)
            else:
                albedo = print_albedo(uv + centre_uv, b)
        else:
            albedo = material_albedo(obj.material, uv)
        lambert = np.clip(normal @ light, 0.0, None)
        illum = scene.ambient + (1.0 - scene.ambient) * lambert
        if scene.lamp > 0:
            cos_lamp = np.clip(-np.sum(normal * w[sel], axis=1), 0.0, None)
            two_way = np.exp(-np.asarray(scene.optics.beta_per_m)[None, :] * t[sel, None])
            illum = illum[:, None] + scene.lamp * (cos_lamp / np.maximum(t[sel], 0.05) ** 2)[:, None] * two_way
            radiance[sel] = albedo * illum
        else:
            radiance[sel] = albedo * illum[:, None]
    return radiance


def _rig_key(rig: StereoRig, side: str) -> tuple:
    cam, port, R_cw, t_cw = rig.camera(side)
    return (side, cam.image_size, np.asarray(cam.K).tobytes(), np.asarray(cam.dist).tobytes(),
            np.asarray(R_cw).tobytes(), np.asarray(t_cw).tobytes(), port, float(rig.medium_index))


_BUNDLES: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}


def _ray_bundle(rig: StereoRig, side: str, offsets: np.ndarray, rows: slice
                ) -> tuple[np.ndarray, np.ndarray]:
    """World rays of a block of rows, cached: every view of a calibration set reuses them.

    Undistortion and the port trace cost far more than intersecting a few analytic objects,
    and they depend only on the camera, the port and the medium, not on the scene.
    """
    key = (_rig_key(rig, side), offsets.tobytes(), rows.start, rows.stop)
    if key not in _BUNDLES:
        if len(_BUNDLES) > 96:  # bounded: about one rig (two cameras) of 1280x960 x 9 samples
            _BUNDLES.clear()
        cam, _, _, _ = rig.camera(side)
        o, w, _ = rig.world_rays(side, _pixel_grid(cam.image_size, offsets, rows))
        _BUNDLES[key] = (o, w)
    return _BUNDLES[key]


def _pixel_grid(size_wh: tuple[int, int], offsets: np.ndarray, rows: slice) -> np.ndarray:
    w = size_wh[0]
    v, u = np.mgrid[rows, 0:w]
    base = np.stack([u.ravel(), v.ravel()], axis=1).astype(np.float64)
    return (base[:, None, :] + offsets[None, :, :]).reshape(-1, 2)


def _render_camera(rig: StereoRig, scene: Scene, side: str, supersample: int
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Linear RGB image (H, W, 3) and mean in-water path (H, W) of one camera."""
    cam, _, _, _ = rig.camera(side)
    w_px, h_px = cam.image_size
    offsets = subpixel_offsets(supersample)
    s2 = offsets.shape[0]
    rows_per_chunk = max(1, _CHUNK // (w_px * s2))
    direct = np.zeros((h_px, w_px, 3))
    back = np.zeros((h_px, w_px, 3))
    path = np.zeros((h_px, w_px))
    for r0 in range(0, h_px, rows_per_chunk):
        rows = slice(r0, min(h_px, r0 + rows_per_chunk))
        o, wd = _ray_bundle(rig, side, offsets, rows)
        t, idx = trace_nearest(scene.objects, o, wd)
        rad = _shade(scene, o, wd, np.where(np.isfinite(t), t, 0.0), idx)
        d, b = attenuate(rad, t, scene.optics)
        n_rows = rows.stop - rows.start
        direct[rows] = d.reshape(n_rows, w_px, s2, 3).mean(axis=2)
        back[rows] = b.reshape(n_rows, w_px, s2, 3).mean(axis=2)
        tt = t.reshape(n_rows, w_px, s2)
        hits = np.isfinite(tt)
        n_hit = hits.sum(axis=2)
        mean_t = np.where(hits, tt, 0.0).sum(axis=2) / np.maximum(n_hit, 1)
        path[rows] = np.where(n_hit > 0, mean_t, np.inf)
    direct = apply_forward_scatter(direct, path, scene.optics, scale=w_px / 1280.0)
    return direct + back, path


def _truth(rig: StereoRig, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Depth Z (m, physical left camera frame) and object ids at left pixel centres."""
    w_px, h_px = rig.left.image_size
    depth = np.full((h_px, w_px), np.nan, dtype=np.float32)
    ids = np.zeros((h_px, w_px), dtype=np.uint8)
    obj_ids = np.array([o.object_id for o in scene.objects], dtype=np.uint8)
    rows_per_chunk = max(1, _CHUNK // w_px)
    for r0 in range(0, h_px, rows_per_chunk):
        rows = slice(r0, min(h_px, r0 + rows_per_chunk))
        o, wd = _ray_bundle(rig, "left", np.zeros((1, 2)), rows)
        t, idx = trace_nearest(scene.objects, o, wd)
        hit = np.isfinite(t)
        p = o + np.where(hit, t, 0.0)[:, None] * wd
        depth[rows] = np.where(hit, p[:, 2], np.nan).reshape(-1, w_px)
        ids[rows] = np.where(hit, obj_ids[np.maximum(idx, 0)], 0).reshape(-1, w_px)
    return depth, ids


def _check_medium(rig: StereoRig, scene: Scene) -> None:
    if (scene.water == "air") != (not rig.in_water):
        raise InputError(f"expected the rig medium (index {rig.medium_index:g}) to match the scene "
                         f"water type {scene.water!r}: use rig.in_medium(1.0) in air, n_w in water")


def render_view(rig: StereoRig, scene: Scene, side: str = "left", *, supersample: int = 2,
                noise_sigma: float = 1.5, rng: np.random.Generator | None = None) -> np.ndarray:
    """Render one camera's BGR uint8 image (H, W, 3); see :func:`render_stereo`."""
    _check_medium(rig, scene)
    linear, _ = _render_camera(rig, scene, side, supersample)
    rng = np.random.default_rng(0) if rng is None else rng
    return to_8bit_bgr(linear, noise_sigma=noise_sigma, rng=rng, exposure=scene.exposure)


def render_truth(rig: StereoRig, scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """Truth depth Z (m, NaN = no hit) and object ids (uint8) at the left pixel centres (H, W)."""
    return _truth(rig, scene)


def render_stereo(rig: StereoRig, scene: Scene, *, supersample: int = 2, noise_sigma: float = 1.5,
                  seed: int = 0) -> StereoRender:
    """Render a stereo pair of ``scene`` seen by ``rig``, with truth for the left camera.

    Parameters
    ----------
    rig : StereoRig
        Cameras, ports and medium index. Its ``medium_index`` must match the scene's medium
        (1.0 for ``water='air'``, > 1 otherwise).
    scene : Scene
    supersample : int, optional
        Samples per pixel axis (2 -> 4 rays per pixel).
    noise_sigma : float, optional
        Sensor noise in 8-bit DN (read noise; shot noise scales with the signal).
    seed : int, optional
        Seed of the sensor noise.

    Returns
    -------
    StereoRender

    Raises
    ------
    InputError
        If the rig's medium and the scene's water type disagree, or an object is inside the
        housing.
    """
    rng = np.random.default_rng(seed)
    images = [render_view(rig, scene, side, supersample=supersample, noise_sigma=noise_sigma,
                          rng=rng) for side in ("left", "right")]
    depth, ids = _truth(rig, scene)
    target_ids = [o.object_id for o in scene.objects if o.is_target]
    return StereoRender(images[0], images[1], depth, ids, np.isin(ids, target_ids))
