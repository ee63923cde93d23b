"""The geometric check of an offset: moving features have no vertical residual after rectification.

For a left frame ``i`` and an offset ``o``, the right image that shows the same instant lies
between right frames ``j0 = floor(i + o)`` and ``j0 + 1`` (``a = i + o - j0``). A feature
that moves is tracked from the left frame into both right frames (pyramidal Lucas-Kanade,
forward-backward checked), both positions are rectified (:func:`rectify_points`, the
calibration's own model) and its vertical disparity at ``o`` is interpolated in time:

    dv(o) = (1 - a) (v_R(j0) - v_L(i)) + a (v_R(j0 + 1) - v_L(i)).

At the right offset ``dv`` is the calibration's epipolar error (a fraction of a pixel); a
wrong offset adds the feature's vertical motion over the time error. Static features carry no
information and are left out (they move less than ``MIN_MOTION_PX`` between left frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import rectify_points
from uwrange.errors import InputError
from uwrange.io.images import to_gray
from uwrange.io.sources import read_video

__all__ = ["GeometryCheck", "vertical_residuals", "MIN_MOTION_PX"]

#: Features moving less than this between consecutive left frames are static.
MIN_MOTION_PX = 0.3
#: Forward-backward tracking error above which a track is dropped.
_FB_MAX_PX = 0.5
_LK = dict(winSize=(15, 15), maxLevel=3,
           criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3))


@dataclass(frozen=True)
class GeometryCheck:
    """Vertical residuals of moving features at several offsets.

    Attributes
    ----------
    offsets_frames : tuple of float
        The offsets checked (the chosen one and its neighbours one frame away).
    vertical_rms_px : tuple of float
        RMS of ``dv`` over the moving features at each offset (NaN where none).
    features : int
        Moving features used (summed over the sampled frames).
    frames : tuple of int
        The left frames sampled.
    """

    offsets_frames: tuple[float, ...]
    vertical_rms_px: tuple[float, ...]
    features: int
    frames: tuple[int, ...]

    @property
    def best_offset_frames(self) -> float:
        """The checked offset with the smallest residual."""
        return self.offsets_frames[int(np.nanargmin(self.vertical_rms_px))]

    def accepts(self, offset_frames: float) -> bool:
        """True when ``offset_frames`` has a smaller residual than every other offset checked."""
        rms = np.asarray(self.vertical_rms_px)
        if not np.isfinite(rms).any():
            return False
        return math.isclose(self.best_offset_frames, offset_frames, abs_tol=1e-9)

    def as_dict(self) -> dict:
        return {"offsets_frames": list(self.offsets_frames),
                "vertical_rms_px": list(self.vertical_rms_px), "features": self.features,
                "frames": list(self.frames)}


def _track(a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions of ``pts`` (N, 2) of image ``a`` in image ``b`` and which are reliable."""
    p0 = pts.astype(np.float32).reshape(-1, 1, 2)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(a, b, p0, None, **_LK)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(b, a, p1, None, **_LK)
    fb = np.linalg.norm((back - p0).reshape(-1, 2), axis=1)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < _FB_MAX_PX)
    return p1.reshape(-1, 2).astype(np.float64), ok


def _frames_of(path: str, wanted: set[int]) -> dict[int, np.ndarray]:
    got = {}
    for index, frame in read_video(path, keep=lambda i: i in wanted):
        if frame is not None:
            got[index] = to_gray(frame)
        if index >= max(wanted):
            break
    return got


def vertical_residuals(left_path: str, right_path: str, calib: StereoCalibration,
                       offsets_frames: list[float], left_frames: list[int], *,
                       drift_per_frame: float = 0.0) -> GeometryCheck:
    """The RMS vertical residual of moving features at each offset (module docstring).

    Parameters
    ----------
    left_path, right_path : str
        The two videos.
    calib : StereoCalibration
        The rig's calibration (image size of the videos).
    offsets_frames : list of float
        Offsets to check (right frame ``i + o`` shows left frame ``i``).
    left_frames : list of int
        Left frames to sample (those with motion; each needs frame ``i + 1`` too).
    drift_per_frame : float, optional
        The clocks' drift: at left frame ``i`` the offset checked is ``o + drift i``.

    Returns
    -------
    GeometryCheck

    Raises
    ------
    InputError
        The videos' frames are not of the calibrated size.
    """
    def at(i: int, o: float) -> float:
        return i + o + drift_per_frame * i

    need_right = {int(math.floor(at(i, o))) + d for i in left_frames for o in offsets_frames
                  for d in (0, 1)}
    need_right = {j for j in need_right if j >= 0}
    lefts = _frames_of(left_path, {i + d for i in left_frames for d in (0, 1)})
    rights = _frames_of(right_path, need_right) if need_right else {}
    w, h = calib.image_size
    for name, frames in (("left", lefts), ("right", rights)):
        for frame in frames.values():
            if frame.shape != (h, w):
                raise InputError(f"expected {name} video frames of {w}x{h} px (the calibrated "
                                 f"size), got {frame.shape[1]}x{frame.shape[0]}; give the "
                                 "calibration of this rig at this resolution")
            break
    dv_sets: list[list[np.ndarray]] = [[] for _ in offsets_frames]
    used_frames, total = [], 0
    for i in left_frames:
        if i not in lefts or i + 1 not in lefts:
            continue
        a = lefts[i]
        pts = cv2.goodFeaturesToTrack(a, maxCorners=300, qualityLevel=0.01, minDistance=4)
        if pts is None:
            continue
        pts = pts.reshape(-1, 2).astype(np.float64)
        nxt, ok = _track(a, lefts[i + 1], pts)
        moving = ok & (np.linalg.norm(nxt - pts, axis=1) > MIN_MOTION_PX)
        pts = pts[moving]
        if not len(pts):
            continue
        v_left = rectify_points(pts, calib, "left")[:, 1]
        dv_right: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for j in sorted({int(math.floor(at(i, o))) + d for o in offsets_frames for d in (0, 1)}):
            if j in rights:
                pos, okj = _track(a, rights[j], pts)
                dv_right[j] = (rectify_points(pos, calib, "right")[:, 1] - v_left, okj)
        counted = False
        for k, o in enumerate(offsets_frames):
            j0 = int(math.floor(at(i, o)))
            if j0 not in dv_right or j0 + 1 not in dv_right:
                continue
            frac = at(i, o) - j0
            (d0, ok0), (d1, ok1) = dv_right[j0], dv_right[j0 + 1]
            both = ok0 & ok1
            dv_sets[k].append((1 - frac) * d0[both] + frac * d1[both])
            counted = True
        if counted:
            used_frames.append(i)
            total += len(pts)
    rms = tuple(float(np.sqrt(np.mean(np.concatenate(s) ** 2))) if s and
                np.concatenate(s).size else float("nan") for s in dv_sets)
    return GeometryCheck(tuple(float(o) for o in offsets_frames), rms, total, tuple(used_frames))
