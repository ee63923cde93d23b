"""Find the right-image point of a left-image point: a search along the rectified epipolar line.

For a left pixel, the scene point lies on one row of the rectified right image, at a disparity
that the working range (``--min-distance`` .. ``--max-distance``) bounds. The finder

1. cuts a square patch centred exactly on the (fractional) rectified left point, sampled from
   the raw image through the rectification tables (no full-frame remap);
2. computes the zero-mean normalised cross-correlation (NCC) of that patch with the right row
   at every integer disparity of the range;
3. tests the best peak against the runner-up (the highest other local maximum at least
   ``_SEPARATION_PX`` away): on a periodic texture (a checkerboard, a grating, fish scales)
   both are nearly as high and the match is *ambiguous*;
4. refines the peak to sub-pixel: a parabola through the NCC at the peak and its neighbours,
   then a Gauss-Newton fit of the normalised patches' 2-D shift and horizontal warp (the
   disparity's gradient on a slanted surface; Lucas-Kanade, Baker & Matthews 2004) with
   bicubic sampling, which also gives the match's covariance;
5. matches the found right patch back along the left row (left-right consistency).

A textureless patch (water, a flat painted surface) has no match at all. Everything is in
rectified pixels; :mod:`uwrange.points.api` maps to and from raw pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.calib.rectification import Rectification
from uwrange.errors import InputError
from uwrange.io.images import to_gray

__all__ = ["DEFAULT_PATCH_PX", "MATCH_FLOOR_PX", "RightMatch", "find_right_point",
           "sample_rectified"]

#: Side of the correlation patch, px (odd). 15 px holds enough texture on the rendered
#: scenes and real chessboard pairs at 1280x960; ends of thin objects may need less.
DEFAULT_PATCH_PX = 15

#: What a found match's own covariance does not see (bicubic interpolation, compression,
#: the renderer's or the sensor's sampling), one sigma per axis, rectified px: chosen so
#: that 95 % of the found ends of the rendered development set lie within 1.96 sigma of
#: their truth along the row (docs/lengths-accuracy.md).
MATCH_FLOOR_PX = 0.07

#: Disparities closer than this to the best peak belong to it (not a runner-up), px.
_SEPARATION_PX = 2

#: Gauss-Newton iterations of the sub-pixel fit and the step that counts as converged, px.
_ITERATIONS = 10
_CONVERGED_PX = 1e-3

#: The sub-pixel fit may move this far from the parabola's estimate, px; farther, it diverged.
_MAX_REFINE_PX = 1.0

#: Largest lag-one correlation of the fit's residuals that widens its covariance (a
#: residual made of one smooth pattern: at most 19x the variance per axis).
_MAX_RHO = 0.9

#: Largest disparity gradient across the patch the fit may reach, px per px (0.5: a surface
#: at about 80 degrees to the image at 0.6 m with the bundled rig; beyond, it diverged).
_MAX_WARP = 0.5


@dataclass(frozen=True)
class RightMatch:
    """The best match of a left patch in the rectified right image.

    Attributes
    ----------
    right_rect_uv : tuple of float
        The match, rectified right pixels; NaN when there is none (``reason`` says why).
    score : float
        NCC at the refined match, in [-1, 1] (NaN when none).
    ambiguity : float
        Runner-up NCC / peak NCC (0 when there is no runner-up; NaN when no match).
    lr_error_px : float
        ``|u_back - u_left|`` of the left-right check, px (NaN when not run).
    cov_px2 : tuple of tuple of float
        2x2 covariance of ``(u, v)`` of the match, rectified px^2: the fit's
        :math:`s^2 (G^T G)^{-1}`, widened where its residuals are correlated
        (:func:`_correlation_inflation`), plus the interpolation floor
        :data:`MATCH_FLOOR_PX` squared on each axis.
    texture_dn : float
        Standard deviation of the left patch, grey levels.
    reason : str or None
        Why no match was found (textureless, the peak at the end of the search range, the
        patch outside the image); None when found.
    """

    right_rect_uv: tuple[float, float]
    score: float
    ambiguity: float
    lr_error_px: float
    cov_px2: tuple[tuple[float, float], tuple[float, float]]
    texture_dn: float
    reason: str | None = None

    @property
    def found(self) -> bool:
        return self.reason is None


_NAN2 = ((float("nan"), float("nan")), (float("nan"), float("nan")))


def _none(reason: str, texture: float = float("nan")) -> RightMatch:
    return RightMatch((float("nan"), float("nan")), float("nan"), float("nan"), float("nan"),
                      _NAN2, texture, reason)


def sample_rectified(gray: np.ndarray, maps: tuple[np.ndarray, np.ndarray] | None,
                     u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
    """Grey values of the rectified image at fractional rectified pixels, from the raw image.

    Parameters
    ----------
    gray : ndarray, shape (H, W), float32
        Raw grey image.
    maps : tuple of ndarray or None
        The rectification tables (rectified pixel -> raw pixel); None for a prerectified pair.
    u_px, v_px : ndarray, float32, same shape (h, w)
        Rectified pixel positions.

    Returns
    -------
    ndarray, shape (h, w), float32
        Bicubic samples; NaN where a position maps outside the raw image.

    Notes
    -----
    The tables are smooth, so they are interpolated bilinearly at the fractional positions;
    the image itself bicubically (bilinear sampling biases a sub-pixel fit by up to 0.04 px,
    :mod:`uwrange.stereo.subpixel`).
    """
    u = np.ascontiguousarray(u_px, np.float32)
    v = np.ascontiguousarray(v_px, np.float32)
    if maps is None:
        mx, my = u, v
    else:
        mx = cv2.remap(maps[0], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=-1.0e6)
        my = cv2.remap(maps[1], u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                       borderValue=-1.0e6)
    h, w = gray.shape
    out = cv2.remap(gray, mx, my, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    inside = (mx >= 1) & (mx <= w - 2) & (my >= 1) & (my <= h - 2)
    return np.where(inside, out, np.nan).astype(np.float32)


def _normalised(patch: np.ndarray) -> np.ndarray:
    z = patch - patch.mean(axis=(-2, -1), keepdims=True)
    n = np.sqrt((z * z).sum(axis=(-2, -1), keepdims=True))
    return z / np.maximum(n, 1e-9)


def _ncc_row(template: np.ndarray, strip: np.ndarray) -> np.ndarray:
    """NCC of a (P, P) template with every (P, P) window of a (P, W) strip -> (W - P + 1,)."""
    p = template.shape[1]
    windows = np.lib.stride_tricks.sliding_window_view(strip, p, axis=1)   # (P, K, P)
    windows = np.moveaxis(windows, 1, 0)                                   # (K, P, P)
    return (_normalised(windows) * _normalised(template)[None]).sum(axis=(1, 2))


def _parabola(c_minus: float, c0: float, c_plus: float) -> float:
    den = c_minus - 2.0 * c0 + c_plus
    return 0.0 if den >= 0 else float(np.clip(0.5 * (c_minus - c_plus) / den, -0.5, 0.5))


def _ncc_curve(template: np.ndarray, strip: np.ndarray) -> np.ndarray:
    """:func:`_ncc_row` with -inf at windows that reach outside the image (NaN samples)."""
    p = template.shape[1]
    valid = np.isfinite(strip).all(axis=0).astype(np.int64)
    inside = np.convolve(valid, np.ones(p, np.int64), mode="valid") == p
    ncc = _ncc_row(template, np.nan_to_num(strip))
    return np.where(inside, ncc, -np.inf)


def _runner_up(ncc: np.ndarray, best: int) -> float:
    """Highest local maximum of the NCC curve at least _SEPARATION_PX from the best."""
    inner = np.arange(1, ncc.size - 1)
    local = inner[(ncc[inner] >= ncc[inner - 1]) & (ncc[inner] >= ncc[inner + 1])]
    ends = [i for i in (0, ncc.size - 1) if ncc.size > 1 and
            ncc[i] >= ncc[1 if i == 0 else ncc.size - 2]]
    cand = np.concatenate([local, np.array(ends, int)])
    cand = cand[np.abs(cand - best) >= _SEPARATION_PX]
    return float(ncc[cand].max()) if cand.size else float("-inf")


def _refine(gray_r: np.ndarray, maps_r, template: np.ndarray, offs: np.ndarray,
            u0: float, v0: float, *, warp: bool = True
            ) -> tuple[float, float, float, np.ndarray] | None:
    """Gauss-Newton fit of the right patch's position and horizontal warp onto the left one.

    The right patch is sampled at ``(u + x (1 + a) + y b, v + y)`` for the left patch's
    offsets ``(x, y)``: a shift ``(u, v)`` and the disparity's gradient across the patch
    ``(a, b)`` (a slanted surface: without it a patch whose texture is not centred is matched
    at the disparity of its texture's centroid, measured 0.4 % of depth at 30 degrees). The
    residual is that of the normalised patches (zero mean, unit norm: gain and offset free);
    the Jacobian by central differences.

    Returns ``(u, v, ncc, cov (2, 2))``, the covariance of ``(u, v)``
    (:math:`s^2 (G^T G)^{-1}`, its upper-left block), or None when the patch leaves the image,
    the fit is singular or it runs away. ``warp=False`` fits the shift alone (a, b = 0).
    """
    free = 4 if warp else 2
    t = _normalised(template).ravel()
    p = np.array([u0, v0, 0.0, 0.0])
    steps = np.array([0.25, 0.25, 0.02, 0.02])
    gu, gv = offs[None, :].repeat(offs.size, 0), offs[:, None].repeat(offs.size, 1)

    def patch(q):
        return sample_rectified(gray_r, maps_r, (q[0] + gu * (1 + q[2]) + gv * q[3])
                                .astype(np.float32), (q[1] + gv).astype(np.float32))

    def jacobian(q):
        cols = []
        for k in range(free):
            dq = np.zeros(4)
            dq[k] = steps[k]
            hi, lo = patch(q + dq), patch(q - dq)
            if not (np.all(np.isfinite(hi)) and np.all(np.isfinite(lo))):
                return None
            cols.append((_normalised(hi).ravel() - _normalised(lo).ravel()) / (2 * steps[k]))
        return np.stack(cols, axis=1)

    for _ in range(_ITERATIONS):
        r0 = patch(p)
        G = jacobian(p)
        if G is None or not np.all(np.isfinite(r0)):
            return None
        JtJ = G.T @ G
        if np.linalg.cond(JtJ) > 1e10:
            return None
        step = np.zeros(4)
        step[:free] = np.linalg.solve(JtJ, G.T @ (t - _normalised(r0).ravel()))
        p = p + step
        if abs(p[0] - u0) > _MAX_REFINE_PX or abs(p[1] - v0) > _MAX_REFINE_PX or \
                max(abs(p[2]), abs(p[3])) > _MAX_WARP:
            return None
        if float(np.hypot(step[0], step[1])) < _CONVERGED_PX:
            break
    r = patch(p)
    G = jacobian(p)
    if G is None or not np.all(np.isfinite(r)):
        return None
    rn = _normalised(r).ravel()
    e = t - rn
    dof = max(t.size - free - 2, 1)          # position, warp, gain and offset
    cov = float(e @ e) / dof * np.linalg.inv(G.T @ G) * _correlation_inflation(
        e.reshape(offs.size, offs.size))
    return float(p[0]), float(p[1]), float(rn @ t), cov[:2, :2]


def _lag_one(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    den = float(np.sqrt((a * a).sum() * (b * b).sum()))
    return float((a * b).sum()) / den if den > 0 else 0.0


def _correlation_inflation(residual: np.ndarray) -> float:
    """How much more the fit's variance is when its residuals are correlated, >= 1.

    The fit's :math:`s^2 (G^T G)^{-1}` counts every pixel of the patch as an independent
    sample. Where the two views of the patch differ by more than a shift and a horizontal
    warp (a curved surface seen obliquely, a foreshortened texture) the residual is a smooth
    pattern, not noise, and neighbouring pixels carry the same information. For residuals
    with lag-one correlations :math:`\\rho_x, \\rho_y` along the patch's rows and columns
    (separable first-order autoregressive) the effective number of samples is
    :math:`n (1 - \\rho_x)(1 - \\rho_y) / ((1 + \\rho_x)(1 + \\rho_y))`, so the variance
    grows by the inverse of that factor (Bayley & Hammersley, J. R. Stat. Soc. B 8, 1946;
    the correlations are taken in [0, :data:`_MAX_RHO`]).
    """
    rx = min(max(_lag_one(residual[:, 1:], residual[:, :-1]), 0.0), _MAX_RHO)
    ry = min(max(_lag_one(residual[1:, :], residual[:-1, :]), 0.0), _MAX_RHO)
    return (1 + rx) * (1 + ry) / ((1 - rx) * (1 - ry))


def find_right_point(left: np.ndarray, right: np.ndarray, rect: Rectification,
                     left_rect_uv: tuple[float, float], disparity_range_px: tuple[float, float],
                     *, patch_px: int = DEFAULT_PATCH_PX, min_texture_dn: float = 2.0,
                     sign: float = 1.0) -> RightMatch:
    """Search the rectified right row for the match of a rectified left point.

    Parameters
    ----------
    left, right : ndarray
        Raw images, (H, W) grey or (H, W, 3) BGR, uint8 (:func:`uwrange.io.images.to_gray`),
        or (H, W) float32 grey.
    rect : Rectification
        Of the calibration (:func:`uwrange.calib.rectification.build_rectification`).
    left_rect_uv : tuple of float
        The left point, rectified pixels.
    disparity_range_px : tuple of float
        ``(d_min, d_max)`` of ``u_left - u_right`` (rectified) to search, from the working
        range (:func:`uwrange.stereo.matching.disparity_search_range`).
    patch_px : int, optional
        Side of the correlation patch (odd, >= 5).
    min_texture_dn : float, optional
        A left patch whose grey levels spread less than this (standard deviation) is
        textureless: no match is searched.
    sign : float, optional
        -1 for a rig whose right camera lies left of the left one (negative disparities):
        the range is then searched at ``u_left + d``.

    Returns
    -------
    RightMatch

    Raises
    ------
    InputError
        An even or too small patch, an empty disparity range, or images of other sizes than
        the calibration's.
    """
    if patch_px < 5 or patch_px % 2 == 0:
        raise InputError(f"expected an odd patch_px >= 5, got {patch_px}")
    d_lo, d_hi = (float(x) for x in disparity_range_px)
    if not (np.isfinite(d_lo) and np.isfinite(d_hi) and d_hi - d_lo >= 2 * _SEPARATION_PX + 1):
        raise InputError(f"expected a disparity range of at least {2 * _SEPARATION_PX + 1} px, "
                         f"got {d_lo:g}..{d_hi:g}")
    gl = _gray32(left, rect, "left")
    gr = _gray32(right, rect, "right")
    ml, mr = rect.map_left, rect.map_right
    ul, vl = (float(x) for x in left_rect_uv)
    r = patch_px // 2
    offs = np.arange(-r, r + 1, dtype=np.float64)
    gu, gv = np.meshgrid(offs, offs)
    template = sample_rectified(gl, ml, (gu + ul).astype(np.float32), (gv + vl).astype(np.float32))
    if not np.all(np.isfinite(template)):
        return _none(f"the {patch_px} px patch around the left point leaves the rectified image")
    texture = float(template.std())
    if texture < min_texture_dn:
        return _none(f"textureless: the left patch's grey levels spread {texture:.1f} "
                     f"(standard deviation), less than {min_texture_dn:g}; no match possible",
                     texture)
    # The right row at u_left - sign d for integer d (the template's own sub-pixel phase).
    ds = np.arange(np.floor(d_lo), np.ceil(d_hi) + 1)
    centres = ul - sign * ds                                   # right u of each disparity
    order = np.argsort(centres)
    cu = centres[order]
    su = (cu[0] + np.arange(-r, cu.size + r)).astype(np.float32)
    strip = sample_rectified(gr, mr, np.broadcast_to(su, (offs.size, su.size)).copy(),
                             np.broadcast_to((offs + vl)[:, None], (offs.size, su.size))
                             .astype(np.float32).copy())
    ncc = _ncc_curve(template, strip)
    if np.isfinite(ncc).sum() < 2 * _SEPARATION_PX + 1:
        return _none("the search range along the right row lies outside the right image",
                     texture)
    best = int(np.argmax(ncc))
    if best == 0 or best == cu.size - 1 or not np.isfinite(ncc[best - 1] + ncc[best + 1]):
        return _none(f"the best match lies at the end of the searched range ({d_lo:.0f}-"
                     f"{d_hi:.0f} px of disparity): the point is outside --min-distance/"
                     "--max-distance, or occluded in the right image", texture)
    runner = _runner_up(ncc, best)
    peak = float(ncc[best])
    ambiguity = max(runner, 0.0) / peak if peak > 0 else 1.0
    u0 = cu[best] + _parabola(ncc[best - 1], peak, ncc[best + 1])
    # The warp is what a slanted surface needs; where it cannot be fitted (a corner of a
    # checkerboard, a single edge) the shift alone is.
    refined = _refine(gr, mr, template, offs, u0, vl) or \
        _refine(gr, mr, template, offs, u0, vl, warp=False)
    if refined is None:
        return _none("the sub-pixel fit of the match did not converge (too little texture "
                     "across the patch, or the patch leaves the right image)", texture)
    ur, vr, score, cov = refined
    cov = cov + np.eye(2) * MATCH_FLOOR_PX ** 2
    lr = _left_right(gl, ml, gr, mr, offs, ur, vr, ul, ds, sign)
    return RightMatch((ur, vr), score, ambiguity, lr,
                      tuple(tuple(float(x) for x in row) for row in cov), texture)


def _left_right(gl, ml, gr, mr, offs, ur, vr, ul, ds, sign) -> float:
    """Match the found right patch back along the left row; ``|u_back - u_left|`` px."""
    gu, gv = np.meshgrid(offs, offs)
    tmpl = sample_rectified(gr, mr, (gu + ur).astype(np.float32), (gv + vr).astype(np.float32))
    centres = np.sort(ur + sign * ds)
    r = offs.size // 2
    su = (centres[0] + np.arange(-r, centres.size + r)).astype(np.float32)
    strip = sample_rectified(gl, ml, np.broadcast_to(su, (offs.size, su.size)).copy(),
                             np.broadcast_to((offs + vr)[:, None], (offs.size, su.size))
                             .astype(np.float32).copy())
    if not np.all(np.isfinite(tmpl)):
        return float("nan")
    ncc = _ncc_curve(tmpl, strip)
    best = int(np.argmax(ncc))
    u_back = centres[best]
    if 0 < best < centres.size - 1 and np.isfinite(ncc[best - 1] + ncc[best + 1]):
        u_back += _parabola(ncc[best - 1], ncc[best], ncc[best + 1])
    return float(abs(u_back - ul))


def _gray32(image: np.ndarray, rect: Rectification, side: str) -> np.ndarray:
    img = np.asarray(image)
    w, h = rect.image_size
    if img.shape[:2] != (h, w):
        raise InputError(f"expected a {side} image of {w}x{h} px (the calibrated size), got "
                         f"{img.shape[1]}x{img.shape[0]}")
    if img.dtype == np.float32 and img.ndim == 2:
        return img
    return to_gray(img).astype(np.float32)
