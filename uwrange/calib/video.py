"""Calibration views from two videos of a board waved in front of the rig.

Frames are paired by the synchronisation offset (right frame ``i + offset`` shows left frame
``i``, rounded to a whole frame: hold the board still-ish, or the pair's corners disagree by
its motion over the rounding), the board is detected in both, and the pairs are thinned to a
set Zhang's method can use:

1. **found**: the board (chessboard or ChArUco, as ``calibrate`` detects it) in both frames;
2. **sharp**: the variance of the Laplacian inside the board (:func:`~uwrange.calib.board.sharpness`)
   at least ``BLUR_RATIO`` of the median over the found pairs (motion blur of a waved board);
3. **not redundant**: taken sharpest first, a pair is dropped when its left corners lie within
   ``redundant_px`` (RMS, the whole board projected through each view's homography) of a
   pair already kept: consecutive frames of a slow wave are one view;
4. **spread**: when more than ``max_views`` remain, farthest-point sampling on where the board
   is (centre), how large (distance) and how foreshortened (tilt) keeps the most different.

:func:`coverage_advice` says in words where views are missing.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from uwrange.calib.board import (
    DEFAULT_CORNER_REFINE,
    BoardSpec,
    align_corner_order,
    board_area_fraction,
    coverage,
    detect_corners,
    sharpness,
)
from uwrange.calib.charuco import CharucoSpec, common_corners, detect_charuco
from uwrange.calib.zhang import BLUR_RATIO, StereoViews
from uwrange.errors import BoardNotFoundError, InputError
from uwrange.io.images import to_gray
from uwrange.io.sources import read_video, video_info

__all__ = ["VideoSelection", "views_from_videos", "coverage_advice", "DEFAULT_MAX_VIEWS"]

#: Most views kept from a video.
DEFAULT_MAX_VIEWS = 40


@dataclass(frozen=True)
class VideoSelection:
    """How the views were chosen from the videos.

    Attributes
    ----------
    pairs_read : int
        Frame pairs looked at (after ``every``).
    found : int
        Pairs with the board in both frames.
    blurred, redundant, surplus : int
        Found pairs dropped as blurred, as a pose already kept, or beyond ``max_views``.
    kept : tuple of int
        Left frame indices of the views kept.
    offset_frames : int
        The whole-frame offset used.
    """

    pairs_read: int
    found: int
    blurred: int
    redundant: int
    surplus: int
    kept: tuple[int, ...]
    offset_frames: int

    def as_dict(self) -> dict:
        return {"pairs_read": self.pairs_read, "found": self.found, "blurred": self.blurred,
                "redundant": self.redundant, "surplus": self.surplus, "kept": len(self.kept),
                "kept_frames": list(self.kept), "offset_frames": self.offset_frames}

    def describe(self) -> str:
        """One line: how many were kept and why the others were dropped."""
        return (f"video: kept {len(self.kept)} of {self.pairs_read} frame pairs (board in both "
                f"in {self.found}; dropped {self.blurred} blurred, {self.redundant} redundant "
                f"poses, {self.surplus} beyond the most different); offset "
                f"{self.offset_frames:+d} frames")


def _pairs(left: str, right: str, offset: int, every: int):
    """``(left index, left frame, right frame)`` with right index = left index + offset."""
    want_l = (lambda i: i >= max(0, -offset) and (i - max(0, -offset)) % every == 0)
    want_r = (lambda j: want_l(j - offset))
    lefts = read_video(left, keep=want_l)
    rights = read_video(right, keep=want_r)
    for _ in range(max(0, offset)):
        if next(rights, None) is None:
            return
    for _ in range(max(0, -offset)):
        if next(lefts, None) is None:
            return
    for (i, fl), (_, fr) in zip(lefts, rights):
        if fl is not None and fr is not None:
            yield i, to_gray(fl), to_gray(fr)


def _detect(board: BoardSpec, left: np.ndarray, right: np.ndarray, refine: str):
    """``(left px, right px, ids or None)`` of the board in both frames, or None (a
    chessboard's corners refined by ``refine``)."""
    if isinstance(board, CharucoSpec):
        common = common_corners(board, detect_charuco(left, board), detect_charuco(right, board))
        return None if isinstance(common, str) else (common[1], common[2], common[0])
    dl = detect_corners(left, board.pattern_size, refine=refine)
    dr = detect_corners(right, board.pattern_size, refine=refine)
    if not (dl.found and dr.found):
        return None
    return dl.corners_px, align_corner_order(dl.corners_px, dr.corners_px), None


def _whole_board(board: BoardSpec, corners: np.ndarray, ids: np.ndarray | None) -> np.ndarray:
    """All corners of the board where this view puts them (homography of the seen ones)."""
    import cv2

    if ids is None:
        return corners
    obj = board.object_points(np.float64)[:, :2]
    H, _ = cv2.findHomography(obj[ids], corners)
    return cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)


def _descriptor(board: BoardSpec, full: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Where (centre), how large and how foreshortened the board is, each about 0..1."""
    w, h = size
    c = full.mean(axis=0) / [w, h]
    area = math.sqrt(max(board_area_fraction(full, size), 0.0))
    grid = full.reshape(board.rows, board.cols, 2)
    top, bottom = np.linalg.norm(grid[0, -1] - grid[0, 0]), np.linalg.norm(grid[-1, -1] - grid[-1, 0])
    left, right = np.linalg.norm(grid[-1, 0] - grid[0, 0]), np.linalg.norm(grid[-1, -1] - grid[0, -1])
    tilt = (abs(math.log(max(top, 1e-6) / max(bottom, 1e-6))),
            abs(math.log(max(left, 1e-6) / max(right, 1e-6))))
    return np.array([c[0], c[1], area, *tilt])


def views_from_videos(left: str | os.PathLike, right: str | os.PathLike, board: BoardSpec, *,
                      offset_frames: float = 0.0, every: int = 1,
                      max_views: int = DEFAULT_MAX_VIEWS, redundant_px: float | None = None,
                      progress=None, corner_refine: str = DEFAULT_CORNER_REFINE
                      ) -> tuple[StereoViews, VideoSelection]:
    """The calibration views of two videos (module docstring).

    Parameters
    ----------
    left, right : str or path-like
        The videos.
    board : BoardSpec or CharucoSpec
    offset_frames : float, optional
        ``uwrange sync``'s offset; rounded to a whole frame.
    every : int, optional
        Look at every N-th left frame.
    max_views : int, optional
        Most views kept.
    redundant_px : float, optional
        RMS corner distance under which two views are one pose; default 2 % of the image
        diagonal.
    progress : callable, optional
        ``progress(done, total)`` per frame pair.
    corner_refine : str, optional
        A chessboard's corner refinement (``board.CORNER_REFINEMENTS``; ChArUco corners are
        OpenCV's own).

    Returns
    -------
    (StereoViews, VideoSelection)

    Raises
    ------
    InputError
        Bad ``every``/``max_views``, videos of different frame sizes.
    ImageError
        A file that is not a video OpenCV can open.
    BoardNotFoundError
        The board in no frame pair.
    """
    if every < 1 or max_views < 6:
        raise InputError(f"expected --every >= 1 and at most >= 6 views, got {every} and "
                         f"{max_views}")
    (n_l, _, size), (_, _, size_r) = video_info(left), video_info(right)
    if size != size_r:
        raise InputError(f"expected two videos of one frame size, got {size[0]}x{size[1]} and "
                         f"{size_r[0]}x{size_r[1]}")
    offset = int(round(offset_frames))
    tol = redundant_px if redundant_px is not None else 0.02 * math.hypot(*size)
    found, read = [], 0
    total = None if n_l is None else max(0, (n_l - max(0, -offset)) // every)
    for i, fl, fr in _pairs(os.fspath(left), os.fspath(right), offset, every):
        read += 1
        det = _detect(board, fl, fr, corner_refine)
        if det is not None:
            pl, pr, ids = det
            found.append((i, pl, pr, ids, min(sharpness(fl, pl), sharpness(fr, pr))))
        if progress is not None:
            progress(read, total)
    if not found:
        raise BoardNotFoundError(
            f"expected the board in both videos, got it in no frame pair of {read} (offset "
            f"{offset:+d}); check the board spec, the offset and that both cameras see it")
    med = float(np.median([f[4] for f in found]))
    sharp = [f for f in found if f[4] >= BLUR_RATIO * med]
    kept, fulls = [], []
    for f in sorted(sharp, key=lambda f: -f[4]):
        full = _whole_board(board, f[1], f[3])
        if all(np.sqrt(np.mean(np.sum((full - g) ** 2, axis=1))) >= tol for g in fulls):
            kept.append(f)
            fulls.append(full)
    redundant = len(sharp) - len(kept)
    surplus = 0
    if len(kept) > max_views:
        desc = np.array([_descriptor(board, g, size) for g in fulls])
        chosen = [int(np.argmin(desc[:, 2]))]  # start from the farthest board
        dist = np.linalg.norm(desc - desc[chosen[0]], axis=1)
        while len(chosen) < max_views:
            k = int(np.argmax(dist))
            chosen.append(k)
            dist = np.minimum(dist, np.linalg.norm(desc - desc[k], axis=1))
        surplus = len(kept) - max_views
        kept = [kept[k] for k in sorted(chosen)]
    kept.sort(key=lambda f: f[0])
    ids = tuple(f[3] for f in kept) if isinstance(board, CharucoSpec) else None
    partial = 0 if ids is None else sum(len(x) < board.n_corners for x in ids)
    views = StereoViews(tuple(f"frame{f[0]:06d}" for f in kept), tuple(f[1] for f in kept),
                        tuple(f[2] for f in kept),
                        ("video",) * len(kept), size, board, ids=ids, partial_views=partial)
    selection = VideoSelection(read, len(found), len(found) - len(sharp), redundant, surplus,
                               tuple(f[0] for f in kept), offset)
    return views, selection


_ZONES = {(0, 0): "top-left corner", (1, 0): "top edge", (2, 0): "top-right corner",
          (0, 1): "left edge", (1, 1): "centre", (2, 1): "right edge",
          (0, 2): "bottom-left corner", (1, 2): "bottom edge", (2, 2): "bottom-right corner"}


def coverage_advice(views: StereoViews, board_rvecs=()) -> list[str]:
    """Where views are missing, in words a diver can act on (image zones, distance, tilt).

    Zones: the left image in 3 x 3; one whose cells of an 8 x 6 grid hold corners in fewer
    than half is missing. Distance: the board should fill 30 % of the image in some views
    and 5 % or less in others. Tilt (with the calibrated board poses ``board_rvecs``): some
    views should be tilted by 30 degrees or more.
    """
    if not views.names:
        return []
    size = views.image_size
    occ = coverage(list(views.left_px), size).occupied
    advice = []
    rows, cols = occ.shape
    for (zx, zy), name in _ZONES.items():
        cells = occ[zy * rows // 3:(zy + 1) * rows // 3, zx * cols // 3:(zx + 1) * cols // 3]
        if cells.size and cells.mean() < 0.5:
            advice.append(f"no board in the {name} of the image: hold it there")
    fulls = [_whole_board(views.board, p, None if views.ids is None else views.ids[k])
             for k, p in enumerate(views.left_px)]
    areas = [board_area_fraction(g, size) for g in fulls]
    if max(areas) < 0.3:
        advice.append(f"the board fills at most {max(areas):.0%} of the image: bring it closer "
                      "in a few views (about a third of the image)")
    if min(areas) > 0.05:
        advice.append(f"the board fills at least {min(areas):.0%} of the image: hold it farther "
                      "away in a few views (the working distance)")
    import cv2

    tilts = [math.degrees(math.acos(min(1.0, abs(float(cv2.Rodrigues(np.asarray(r, float))[0][2, 2])))))
             for r in board_rvecs]
    if tilts and max(tilts) < 30:
        advice.append(f"the board is tilted by at most {max(tilts):.0f} degrees: tilt it 30-45 "
                      "degrees towards each side in a few views")
    return advice
