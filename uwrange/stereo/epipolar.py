"""Does the calibration still fit the rig? The vertical residual of the rectification.

After a correct rectification a scene point lies on the same row in both images; SGBM searches
along that row only. A calibration that no longer fits the rig (a camera knocked in its
housing, a file of another rig, an in-air calibration carried into water by hand) leaves a
vertical offset between the rows, and the matcher then picks whatever matches best on the
wrong row: on a repeated texture a confident wrong number (2.8 px of vertical error,
a board at 0.61 m measured at 2.69 m, *reliable*).

The check matches sparse corners of the rectified left image in the rectified right image
over the working range and a few rows up and down (normalised cross-correlation; a corner that
matches as well at a second disparity, as on a checkerboard, is left out rather than guessed),
refines each match to sub-pixel (Lucas-Kanade) and takes a robust median of the vertical
offsets. It runs on the 1/4-size pair ``measure`` already has. Cost on the bundled 1280x960
scene (320x240 at 1/4, disparities 1..85): 7.7 ms (best of 60 calls) on the 2 shared cores
this was written on, under a load of about 5, where the ROI path's whole compute (rectify,
segment, match, range) of the same pair took 457-490 ms (best of 8): about 1.6 %; the
full-frame path adds a 1/4 reduction of the rectified pair (``tests/test_epipolar.py``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.stereo.ranging import TargetMeasurement

__all__ = ["MAX_VERTICAL_ERROR_PX", "MIN_MATCHES", "VerticalResidual", "check_rectification",
           "vertical_residual"]

#: Above this |vertical offset| (full-resolution px) targets are marked unreliable. Measured
#: (tests/test_epipolar.py): a calibration that fits gives |offset| <= 0.11 px on the bundled
#: scenes and <= 0.34 px on OpenCV's real chessboard pairs with their published calibration;
#: SGBM keeps the bundled pipe's depth to 0.02 % up to 2 px of offset, loses 22-35 % of its
#: matches and 0.5-1.1 % of depth at 3 px, 1.3-2.6 % at 4 px, and on a repeated texture 2.8 px
#: gave a depth 4x off. 1.5 px is 4x the largest offset of a right calibration and
#: half the offset where the rendered textures start to fail (finer real textures fail sooner).
MAX_VERTICAL_ERROR_PX = 1.5

#: Fewer tracked corners than this (after the checks) is no evidence: no offset is reported.
MIN_MATCHES = 12

_HALF_PX = 3          # 7x7 patches
_SHIFT_PX = 1         # vertical shifts searched, px at the images' size
_WIDE_SHIFT_PX = 4    # ... when that finds too few matches
_SEPARATION_PX = 3    # disparities this far from the best belong to another minimum
_MIN_NCC = 0.85
_NCC_MARGIN = 0.05


@dataclass(frozen=True)
class VerticalResidual:
    """The vertical offset between the rectified images, right minus left.

    Attributes
    ----------
    offset_px : float or None
        Median of ``v_right - v_left`` over the matched corners, full-resolution px; None when
        fewer than ``MIN_MATCHES`` corners matched (textureless, dark, blurred, repeated).
    spread_px : float or None
        Robust standard deviation of the offsets (1.4826 x their median absolute deviation),
        full-resolution px.
    matches : int
        Corners that passed every check and were used.
    """

    offset_px: float | None
    spread_px: float | None
    matches: int


def vertical_residual(left_gray: np.ndarray, right_gray: np.ndarray, *, scale: int = 1,
                      min_disparity: int = 0, max_disparity: int = 64, max_corners: int = 64,
                      min_matches: int = MIN_MATCHES) -> VerticalResidual:
    """The robust vertical offset between two rectified grey images.

    Parameters
    ----------
    left_gray, right_gray : numpy.ndarray
        Rectified pair ``(H, W)`` uint8, possibly reduced by ``scale``.
    scale : int, optional
        Reduction of the images against the full resolution; offsets are reported in
        full-resolution px (``scale`` times the measured ones).
    min_disparity, max_disparity : int, optional
        Horizontal shifts ``u_left - u_right`` searched, px at the images' size (the working
        range).
    max_corners : int, optional
        Corners tried at most.
    min_matches : int, optional
        Fewer accepted matches give no offset (``offset_px`` None).

    Returns
    -------
    VerticalResidual

    Raises
    ------
    InputError
        Images not ``(H, W)`` uint8 of one shape, ``scale`` < 1 or an empty disparity range.

    Notes
    -----
    1. Corners of the left image: :func:`cv2.goodFeaturesToTrack` (minimum eigenvalue of the
       structure tensor, Shi and Tomasi, CVPR 1994), quality 0.01, 5 px apart.
    2. Each corner's 7x7 patch is compared, by normalised cross-correlation, with the right
       image at every disparity of the range and at vertical shifts of -1, 0 and 1 px; when
       fewer than ``min_matches`` of at least twice as many corners match, again at shifts
       of -4..4 px (with step 3, offsets up to about 8 and 18 full px at 1/4 size are
       measured). A match is kept when its correlation is at least 0.85 and no shift 3 px or
       more away in disparity comes within 0.05 of it: a repeated texture (a checkerboard,
       whose corners a tracker locks one period off) is left out rather than guessed.
    3. Each kept match is refined to sub-pixel by Lucas-Kanade from the integer match
       (:func:`cv2.calcOpticalFlowPyrLK`, 9x9 window, one level), kept when it moves less
       than 1.5 px.
    4. With offsets :math:`\\delta_i = v^R_i - v^L_i`, their median :math:`m` and
       :math:`s = 1.4826\\,\\mathrm{median}|\\delta_i - m|`, offsets farther than
       :math:`\\max(3 s, 0.25)` px from :math:`m` are dropped and the median of the rest is
       reported.
    """
    left, right = np.asarray(left_gray), np.asarray(right_gray)
    if left.ndim != 2 or left.dtype != np.uint8 or right.shape != left.shape or \
            right.dtype != np.uint8:
        raise InputError(f"expected two (H, W) uint8 images of one shape, got {left.shape} "
                         f"{left.dtype} and {right.shape} {right.dtype}")
    if scale < 1:
        raise InputError(f"expected a scale >= 1, got {scale}")
    if max_disparity < min_disparity + 2 * _SEPARATION_PX:
        raise InputError(f"expected max_disparity >= min_disparity + {2 * _SEPARATION_PX}, got "
                         f"{min_disparity}..{max_disparity}")
    corners = cv2.goodFeaturesToTrack(left, maxCorners=max_corners, qualityLevel=0.01,
                                      minDistance=5, blockSize=5)
    if corners is None:
        return VerticalResidual(None, None, 0)
    x, y = np.rint(corners[:, 0]).astype(np.int64).T
    p0, guess = _integer_matches(left, right, x, y, min_disparity, max_disparity, _SHIFT_PX)
    if len(p0) < min_matches and len(x) >= 2 * min_matches:
        # Many corners, few matches: rows farther apart than the first search reaches, or a
        # repeated scene; a wider search (3x the cost, only here) tells which.
        p0, guess = _integer_matches(left, right, x, y, min_disparity, max_disparity,
                                     _WIDE_SHIFT_PX)
    if len(p0) < min_matches:
        return VerticalResidual(None, None, len(p0))
    p1, ok, _ = cv2.calcOpticalFlowPyrLK(
        left, right, p0, guess.copy(), winSize=(9, 9), maxLevel=0,
        flags=cv2.OPTFLOW_USE_INITIAL_FLOW,
        criteria=(cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 20, 0.01))
    moved = np.abs(p1[:, 0] - guess[:, 0]).max(axis=1)
    good = (ok[:, 0] == 1) & (moved < 1.5)
    dv = (p1[good, 0, 1] - p0[good, 0, 1]).astype(np.float64)
    if dv.size < min_matches:
        return VerticalResidual(None, None, int(dv.size))
    m = float(np.median(dv))
    s = 1.4826 * float(np.median(np.abs(dv - m)))
    inliers = dv[np.abs(dv - m) <= max(3 * s, 0.25)]
    if inliers.size < min_matches:
        return VerticalResidual(None, None, int(inliers.size))
    m = float(np.median(inliers))
    s = 1.4826 * float(np.median(np.abs(inliers - m)))
    return VerticalResidual(scale * m, scale * s, int(inliers.size))


def _integer_matches(left: np.ndarray, right: np.ndarray, x: np.ndarray, y: np.ndarray,
                     min_disparity: int, max_disparity: int, shift_px: int
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Corners ``(x, y)`` with one distinct best match in the right image (steps 2 of
    :func:`vertical_residual`): ``(p0, p1)`` float32 ``(M, 1, 2)``, left and right positions."""
    h, w = left.shape
    r = _HALF_PX
    # Every tested right patch must lie inside the image.
    inside = (y - r - shift_px >= 0) & (y + r + shift_px < h) & (x - r >= 0) & (x + r < w) & \
        (x - max_disparity - r >= 0) & (x - min_disparity + r < w)
    x, y = x[inside], y[inside]
    empty = np.zeros((0, 1, 2), np.float32)
    if x.size == 0:
        return empty, empty
    ncc = _ncc_volume(left, right, x, y, min_disparity, max_disparity, shift_px)  # (N, V, D)
    ds = np.arange(max_disparity, min_disparity - 1, -1)  # disparity of each column of ncc
    dys = np.arange(-shift_px, shift_px + 1)
    flat = ncc.reshape(ncc.shape[0], -1)
    best = np.argmax(flat, axis=1)
    bv, bd = np.unravel_index(best, ncc.shape[1:])
    score = flat[np.arange(flat.shape[0]), best]
    far = np.abs(np.arange(ds.size)[None, :] - bd[:, None]) >= _SEPARATION_PX      # (N, D)
    second = np.where(far[:, None, :], ncc, -np.inf).reshape(ncc.shape[0], -1).max(axis=1)
    unique = (score >= _MIN_NCC) & (second < score - _NCC_MARGIN)
    p0 = np.stack([x, y], axis=1)[unique].astype(np.float32).reshape(-1, 1, 2)
    p1 = np.stack([x - ds[bd], y + dys[bv]], axis=1)[unique].astype(np.float32).reshape(-1, 1, 2)
    return p0, p1


def _ncc_volume(left: np.ndarray, right: np.ndarray, x: np.ndarray, y: np.ndarray,
                min_disparity: int, max_disparity: int, shift_px: int) -> np.ndarray:
    """Normalised cross-correlation of each corner's left patch with the right image.

    ``out[n, i, k]``: the left patch at ``(x_n, y_n)`` against the right patch at
    ``(x_n - max_disparity + k, y_n - shift_px + i)``. Each corner's right strip (its rows
    and the columns of its disparity range) is cut once; the correlation is then one
    multiply-add per patch pixel over all corners and shifts together, and the right patches'
    sums come from cumulative sums of the strips (no patch is ever gathered).
    """
    r, v = _HALF_PX, shift_px
    side = 2 * r + 1
    n_d = max_disparity - min_disparity + 1
    n_v = 2 * v + 1
    off = np.arange(-r, r + 1)
    tmpl = left[(y[:, None] + off)[:, :, None], (x[:, None] + off)[:, None, :]].astype(np.float32)
    tmpl -= tmpl.mean(axis=(1, 2), keepdims=True)
    t_norm = np.sqrt((tmpl * tmpl).sum(axis=(1, 2)))                      # (N,)
    rows = y[:, None] + np.arange(-r - v, r + v + 1)                          # (N, side + 2v)
    cols = x[:, None] - max_disparity + np.arange(-r, n_d + r)                # (N, n_d + 2r)
    strip = right[rows[:, :, None], cols[:, None, :]].astype(np.float32)
    corr = np.zeros((x.size, n_v, n_d), np.float32)
    for a in range(side):
        for b in range(side):
            corr += tmpl[:, a, b, None, None] * strip[:, a:a + n_v, b:b + n_d]
    # Box sums of the strip and its square over every patch position (2-D cumulative sums).
    def box(img):
        c = np.zeros((img.shape[0], img.shape[1] + 1, img.shape[2] + 1), np.float32)
        c[:, 1:, 1:] = img.cumsum(axis=1).cumsum(axis=2)
        return c[:, side:, side:] - c[:, :-side, side:] - c[:, side:, :-side] + c[:, :-side, :-side]
    s1, s2 = box(strip), box(strip * strip)
    r_norm = np.sqrt(np.maximum(s2 - s1 * s1 / side**2, 0.0))
    return corr / np.maximum(t_norm[:, None, None] * r_norm, 1e-3)


def check_rectification(residual: VerticalResidual, targets: list[TargetMeasurement], *,
                        max_error_px: float = MAX_VERTICAL_ERROR_PX
                        ) -> tuple[list[TargetMeasurement], list[str]]:
    """The targets, marked unreliable when the rectified rows do not line up, and the warnings.

    Parameters
    ----------
    residual : VerticalResidual
        From :func:`vertical_residual`.
    targets : list of TargetMeasurement
    max_error_px : float, optional
        Largest ``|offset_px|`` accepted (:data:`MAX_VERTICAL_ERROR_PX`).

    Returns
    -------
    targets : list of TargetMeasurement
        Unchanged when the offset is within ``max_error_px`` or unknown; else each with
        ``reliable=False`` and the reason (appended to a reason it already had).
    warnings : list of str
        One warning when the offset is too large, one note when it could not be measured.
    """
    if residual.offset_px is None:
        note = (f"the vertical alignment of the rectified images could not be checked (only "
                f"{residual.matches} distinct corners matched, at least {MIN_MATCHES} needed: a "
                "textureless or repeated scene); depths rely on the calibration alone")
        return targets, [note]
    off = residual.offset_px
    if abs(off) <= max_error_px:
        return targets, []
    reason = (f"the rectified images are {off:+.1f} px apart vertically (more than "
              f"{max_error_px:g} px): the calibration does not fit this rig; recalibrate, or check "
              "that the calibration belongs to this rig and resolution")
    marked = [replace(t, reliable=False, reason=f"{t.reason}; {reason}" if t.reason else reason)
              for t in targets]
    warning = (f"{reason} (median of {residual.matches} matched corners, spread "
               f"{residual.spread_px:.1f} px); depths can be wrong by far more than their "
               "uncertainty")
    return marked, [warning]
