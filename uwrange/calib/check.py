"""Does a calibration still hold? The vertical residual of features matched in the footage.

After a rectification that fits the rig, a scene point lies on the same row of both rectified
images. A camera that moved in its housing after calibration breaks that, and the footage
shows it with no board: features matched between the raw left and right images (SIFT, Lowe's
ratio test, both ways, then a fundamental matrix fitted to the matches themselves, so that
only geometrically consistent matches remain whatever the calibration) are carried into the
rectified frame by the calibration's own exact law (:func:`rectify_points`, refraction
included), and their row difference ``dv = v_right - v_left`` is the evidence.

A small turn ``omega`` of the right camera moves its rectified rows by (normalised
coordinates ``x = (u - c_x)/f``, ``y = (v - c_y)/f``; Longuet-Higgins and Prazdny, 1980)

.. math::

    \\frac{dv}{f} \\approx \\omega_x (1 + y^2) - \\omega_y\\, x y - \\omega_z\\, x

so a pitch (about x) shifts every row by ``f omega_x``, a roll (about z) tilts them by
``f omega_z x``, and a yaw (about y) moves rows only by ``f omega_y x y``, weakly: a yaw is
mostly a change of disparity, which the rows cannot show (docs/check.md). The check reports
the residual's median, spread and RMS, the turn of the right camera that explains it (least
squares of the model above) and a verdict: *recalibrate* when the rows that turn explains
exceed :data:`MAX_TURN_RMS_PX` or the whole residual exceeds :data:`MAX_RMS_PX`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import rectify_points
from uwrange.errors import InputError, NoTargetError
from uwrange.io.images import to_gray

__all__ = ["MAX_RMS_PX", "MAX_TURN_RMS_PX", "MIN_MATCHES", "MIN_FRAME_MATCHES",
           "CalibrationCheck",
           "match_features", "match_frames", "judge_matches", "check_calibration"]

#: Above this RMS of the row shift that a turn of the right camera explains (px, the fitted
#: small-turn field at the matches) the verdict is *recalibrate*. Measured (docs/check.md,
#: SIFT on single bundled scenes): the true calibration leaves 0.014-0.023 px, files made by
#: ``uwrange calibrate`` from the bundled board sets 0.007-0.049 px; a right camera turned by
#: 0.1 deg about x gives 1.7-2.6 px, about z 0.49-0.52 px, about y (yaw, nearly invisible in
#: rows) 0.11-0.21 px. 0.1 px is twice the worst calibrated file and below every 0.1 deg turn.
MAX_TURN_RMS_PX = 0.1
#: Above this RMS of the whole vertical residual (px) the verdict is *recalibrate* too (an
#: error no turn explains: a lens that changed, a file of another rig). Matching noise alone
#: gives 0.18-0.27 px with SIFT on the bundled scenes (true or calibrated file); SGBM loses
#: matches from about 2 px of row error and ``measure`` marks targets unreliable at 1.5 px
#: (stereo/epipolar.py): 0.5 px is twice the noise and a third of that limit.
MAX_RMS_PX = 0.5
#: Fewer matches than this over all the footage is no evidence: exit 1, no verdict.
MIN_MATCHES = 50
#: A frame with fewer consistent matches than this adds nothing (the fundamental matrix that
#: screens its matches needs many more than its 8 points to be trusted).
MIN_FRAME_MATCHES = 15
_RATIO = 0.75
#: SIFT's contrast threshold: OpenCV's 0.04 finds 150 keypoints on the bundled water scene at
#: 0.8 m (underwater contrast is low), 0.01 finds the 3000 asked for (1160 matches kept).
_CONTRAST = 0.01
_F_THRESHOLD_PX = 1.0


@dataclass(frozen=True)
class CalibrationCheck:
    """The verdict of :func:`check_calibration` and its numbers.

    Attributes
    ----------
    verdict : str
        ``"holds"`` or ``"recalibrate"``.
    rms_px, median_px, spread_px, p95_px : float
        RMS, median, robust spread (1.4826 x median absolute deviation) and 95th percentile of
        ``|dv|`` of the kept matches, px.
    matches : int
        Matches kept over all frames (after the 5-spread trim of the residual).
    frames, frames_used : int
        Frames read and frames that gave at least :data:`MIN_FRAME_MATCHES` matches.
    turn_rms_px : float
        RMS over the matches of the row shift the fitted turn explains, px (the systematic part
        of the residual; matching noise averages out of it).
    turn_deg : dict
        The right camera's turn that explains the rows, ``{"pitch", "yaw", "roll"}`` (about
        x, y, z of the rectified frame, degrees) and their standard errors ``*_sigma``.
    thresholds_px : dict
        ``{"turn_rms", "rms"}``: the limits of the verdict.
    per_frame : list of dict
        ``{"index", "matches", "median_px", "rms_px"}`` per used frame.
    points : ndarray, shape (M, 3)
        ``(u, v, dv)`` of the kept matches in the rectified left image (for the chart).
    """

    verdict: str
    rms_px: float
    median_px: float
    spread_px: float
    p95_px: float
    matches: int
    frames: int
    frames_used: int
    turn_rms_px: float
    turn_deg: dict
    thresholds_px: dict
    per_frame: list = field(default_factory=list)
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def to_dict(self) -> dict:
        """The JSON document (without the points)."""
        return {"verdict": self.verdict, "rms_px": self.rms_px, "median_px": self.median_px,
                "spread_px": self.spread_px, "p95_px": self.p95_px, "matches": self.matches,
                "frames": self.frames, "frames_used": self.frames_used,
                "turn_rms_px": self.turn_rms_px, "turn_deg": self.turn_deg,
                "thresholds_px": self.thresholds_px,
                "per_frame": self.per_frame}


def match_features(left_gray: np.ndarray, right_gray: np.ndarray, *, max_features: int = 3000
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Geometrically consistent feature matches between two raw images.

    Parameters
    ----------
    left_gray, right_gray : ndarray
        Grey images (H, W) uint8.
    max_features : int, optional
        SIFT keypoints per image at most.

    Returns
    -------
    left_px, right_px : ndarray, shape (M, 2)
        Matched raw pixel positions (M may be 0).

    Notes
    -----
    SIFT (Lowe, IJCV 2004) keypoints at a contrast threshold of 0.01 (underwater images are
    of low contrast), descriptors matched both ways and kept when mutual and when the
    best distance is below 0.75 of the second best; then
    ``cv2.findFundamentalMat(USAC_MAGSAC)`` with a 1 px threshold keeps the matches that one
    epipolar geometry explains. That geometry is the data's own, so a wrong calibration does
    not remove the matches that show it is wrong.
    """
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=_CONTRAST)
    kl, dl = sift.detectAndCompute(left_gray, None)
    kr, dr = sift.detectAndCompute(right_gray, None)
    empty = np.zeros((0, 2))
    if dl is None or dr is None or len(kl) < 8 or len(kr) < 8:
        return empty, empty
    bf = cv2.BFMatcher(cv2.NORM_L2)
    fwd = bf.knnMatch(dl, dr, k=2)
    back = {m[0].queryIdx: m[0].trainIdx for m in bf.knnMatch(dr, dl, k=2)
            if len(m) == 2 and m[0].distance < _RATIO * m[1].distance}
    pairs = [(m[0].queryIdx, m[0].trainIdx) for m in fwd
             if len(m) == 2 and m[0].distance < _RATIO * m[1].distance
             and back.get(m[0].trainIdx) == m[0].queryIdx]
    if len(pairs) < MIN_FRAME_MATCHES:
        return empty, empty
    pl = np.array([kl[i].pt for i, _ in pairs], np.float64)
    pr = np.array([kr[j].pt for _, j in pairs], np.float64)
    _, inl = cv2.findFundamentalMat(pl, pr, cv2.USAC_MAGSAC, _F_THRESHOLD_PX, 0.999, 10000)
    if inl is None:
        return empty, empty
    keep = inl.ravel().astype(bool)
    return pl[keep], pr[keep]


def _turn(calib: StereoCalibration, pts: np.ndarray) -> tuple[dict, float]:
    """Least squares of the small-turn model (module docstring) on ``(u, v, dv)``: the turn
    (degrees, with standard errors) and the RMS of the row shifts it explains at the matches."""
    f, cx, cy = calib.P1[0, 0], calib.P1[0, 2], calib.P1[1, 2]
    x, y = (pts[:, 0] - cx) / f, (pts[:, 1] - cy) / f
    A = np.stack([1 + y * y, -x * y, -x], axis=1)
    b = pts[:, 2] / f
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    dof = max(1, len(b) - 3)
    s2 = float(np.sum((A @ coef - b) ** 2)) / dof
    cov = s2 * np.linalg.pinv(A.T @ A)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    out = {}
    for k, name in enumerate(("pitch", "yaw", "roll")):
        out[name] = math.degrees(coef[k])
        out[f"{name}_sigma"] = math.degrees(sig[k])
    return out, float(np.sqrt(np.mean((f * (A @ coef)) ** 2)))


def match_frames(calib: StereoCalibration, frames, *, progress=None
                 ) -> tuple[list[tuple[int, np.ndarray, np.ndarray]], int]:
    """The geometrically consistent matches of each raw pair (:func:`match_features`).

    Parameters
    ----------
    calib : StereoCalibration
        Only its image size is used (each frame must have it).
    frames : iterable
        :class:`~uwrange.io.sources.Frame` objects or ``(left, right)`` tuples.
    progress : callable, optional
        Called with no argument after each frame.

    Returns
    -------
    matches : list of tuple
        ``(frame index, left_px (M, 2), right_px (M, 2))`` of the frames with at least
        :data:`MIN_FRAME_MATCHES` matches.
    frames_read : int

    Raises
    ------
    InputError
        An image not of the calibrated size.
    """
    w, h = calib.image_size
    out, n = [], 0
    for k, item in enumerate(frames):
        if hasattr(item, "left"):
            left, right, index = item.left, item.right, item.index
        else:
            (left, right), index = item, k
        n += 1
        for name, img in (("left", left), ("right", right)):
            if img.shape[:2] != (h, w):
                raise InputError(f"expected {name} images of {w}x{h} px (the calibrated size), "
                                 f"got {img.shape[1]}x{img.shape[0]} in frame {index}")
        pl, pr = match_features(to_gray(left), to_gray(right))
        if progress is not None:
            progress()
        if len(pl) >= MIN_FRAME_MATCHES:
            out.append((int(index), pl, pr))
    return out, n


def judge_matches(calib: StereoCalibration, matches, frames_read: int, *,
                  max_rms_px: float = MAX_RMS_PX, max_turn_rms_px: float = MAX_TURN_RMS_PX,
                  min_matches: int = MIN_MATCHES) -> CalibrationCheck:
    """The verdict on a calibration from raw matches (:func:`match_frames`).

    Parameters
    ----------
    calib : StereoCalibration
    matches : list of tuple
        ``(frame index, left_px, right_px)``.
    frames_read : int
    max_rms_px, max_turn_rms_px : float, optional
        The verdict's limits (:data:`MAX_RMS_PX`, :data:`MAX_TURN_RMS_PX`).
    min_matches : int, optional
        Fewer kept matches is no evidence.

    Returns
    -------
    CalibrationCheck

    Raises
    ------
    NoTargetError
        Fewer than ``min_matches`` matches over the footage (textureless, dark, turbid or
        blurred water, or left and right that do not overlap): exit 1, no verdict.
    """
    parts, per_frame = [], []
    for index, pl, pr in matches:
        rl, rr = rectify_points(pl, calib, "left"), rectify_points(pr, calib, "right")
        ok = np.all(np.isfinite(rl), axis=1) & np.all(np.isfinite(rr), axis=1)
        pts = np.stack([rl[ok, 0], rl[ok, 1], rr[ok, 1] - rl[ok, 1]], axis=1)
        parts.append(pts)
        per_frame.append({"index": int(index), "matches": int(len(pts)),
                          "median_px": float(np.median(pts[:, 2])) if len(pts) else None,
                          "rms_px": float(np.sqrt(np.mean(pts[:, 2] ** 2))) if len(pts) else None})
    pts = np.concatenate(parts) if parts else np.zeros((0, 3))
    if len(pts) >= min_matches:
        dv = pts[:, 2]
        m = float(np.median(dv))
        s = 1.4826 * float(np.median(np.abs(dv - m)))
        # a match the fundamental matrix let through 1 px off its row is not the calibration's
        pts = pts[np.abs(dv - m) <= max(5 * s, 0.5)]
    if len(pts) < min_matches:
        raise NoTargetError(
            f"expected at least {min_matches} matched features to judge the calibration, got "
            f"{len(pts)} over {frames_read} frame(s); use footage with texture in view of both "
            "cameras (seabed, structure), not open or turbid water")
    dv = pts[:, 2]
    med = float(np.median(dv))
    rms = float(np.sqrt(np.mean(dv ** 2)))
    turn, turn_rms = _turn(calib, pts)
    holds = rms <= max_rms_px and turn_rms <= max_turn_rms_px
    return CalibrationCheck(
        verdict="holds" if holds else "recalibrate", rms_px=rms, median_px=med,
        spread_px=1.4826 * float(np.median(np.abs(dv - med))),
        p95_px=float(np.percentile(np.abs(dv), 95)), matches=int(len(pts)), frames=frames_read,
        frames_used=len(per_frame), turn_rms_px=turn_rms, turn_deg=turn,
        thresholds_px={"turn_rms": float(max_turn_rms_px), "rms": float(max_rms_px)},
        per_frame=per_frame, points=pts)


def check_calibration(calib: StereoCalibration, frames, *, progress=None, **limits
                      ) -> CalibrationCheck:
    """Judge a calibration on footage: :func:`match_frames`, then :func:`judge_matches`.

    Parameters
    ----------
    calib : StereoCalibration
    frames : iterable
        Raw stereo pairs (:class:`~uwrange.io.sources.Frame` or ``(left, right)``).
    progress : callable, optional
        Called after each frame.
    **limits
        ``max_rms_px``, ``max_turn_rms_px``, ``min_matches`` of :func:`judge_matches`.

    Returns
    -------
    CalibrationCheck

    Raises
    ------
    NoTargetError
        Too few matches to judge (exit 1).
    InputError
        Images of another size than the calibration's.
    """
    matches, n = match_frames(calib, frames, progress=progress)
    return judge_matches(calib, matches, n, **limits)
