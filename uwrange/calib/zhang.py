"""Zhang stereo calibration: views from image pairs, mono + stereo calibration, outlier pruning.

Steps (:func:`run_calibration` composes them):

1. :func:`find_image_pairs` - left/right files (or side-by-side frames) of a folder;
2. :func:`detect_views` - board corners in both images of each pair, view quality checks;
3. :func:`calibrate_views` - ``cv2.calibrateCamera`` per camera, ``cv2.stereoCalibrate``
   (intrinsics fixed) to measure per-view errors, automatic pruning of views whose error
   exceeds ``k x median``, a final joint ``cv2.stereoCalibrate``, rectification and the
   epipolar (vertical disparity) error;
4. :func:`compare_air_water` - an air and a water calibration of the same rig.

References
----------
Z. Zhang, "A flexible new technique for camera calibration", IEEE TPAMI 22(11), 2000.
"""

from __future__ import annotations

import fnmatch
import math
import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.board import (
    CORNER_REFINEMENTS,
    DEFAULT_CORNER_REFINE,
    BoardSpec,
    Coverage,
    align_corner_order,
    board_area_fraction,
    coverage,
    detect_corners,
    find_duplicate_views,
    sharpness,
    suggest_pattern_size,
)
from uwrange.calib.covariance import stereo_covariance, stereo_parameter_block
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import epipolar_error_px, stereo_rectify
from uwrange.calib.volume import board_depth_range_m
from uwrange.errors import BoardNotFoundError, CalibrationError, ImageError, InputError
from uwrange.io.formats import to_jsonable
from uwrange.io.images import read_image
from uwrange.io.sources import refuse_same_pairs

__all__ = [
    "DISTORTION_MODELS",
    "DEFAULT_PRUNE_K",
    "DEFAULT_MIN_VIEWS",
    "ImagePair",
    "check_calibration_options",
    "RejectedView",
    "StereoViews",
    "CalibrationResult",
    "AirWaterComparison",
    "find_image_pairs",
    "detect_views",
    "calibrate_views",
    "outlier_views",
    "compare_air_water",
    "run_calibration",
]

#: ``standard`` = k1, k2, p1, p2, k3; ``rational`` adds k4, k5, k6 (CALIB_RATIONAL_MODEL).
DISTORTION_MODELS = {"standard": 0, "rational": cv2.CALIB_RATIONAL_MODEL}
#: A view is an outlier when its RMS exceeds this many times the median of all views.
DEFAULT_PRUNE_K = 3.0
#: Views under this RMS are never pruned (noise-free data has tiny, uneven errors).
DEFAULT_PRUNE_FLOOR_PX = 0.25
#: Fewest views (board found in both images) accepted for a stereo calibration.
DEFAULT_MIN_VIEWS = 6
#: Views sharper than this fraction of the median sharpness are flagged as blurred.
BLUR_RATIO = 0.35
#: Boards covering less of the image than this are flagged as small.
SMALL_BOARD_FRACTION = 0.02

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12)

ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class ImagePair:
    """One stereo view on disk: a left and a right file, or one side-by-side frame."""

    name: str
    left_path: Path
    right_path: Path | None = None

    @property
    def side_by_side(self) -> bool:
        """True when both images are halves of ``left_path``."""
        return self.right_path is None


@dataclass(frozen=True)
class RejectedView:
    """A view left out of the calibration, and why."""

    name: str
    reason: str


@dataclass(frozen=True)
class StereoViews:
    """Corners of the views whose board was found in both images.

    Attributes
    ----------
    names : tuple of str
    left_px, right_px : tuple of ndarray, shape (N, 2)
        Corners, the right ones in the left ones' order.
    methods : tuple of str
        ``"sb+sb"``, ``"sb+classic"``, ... detector used for (left, right).
    image_size : tuple of int
        ``(width, height)``.
    board : BoardSpec
    rejected : tuple of RejectedView
        Views dropped during detection (not found, duplicate).
    warnings : tuple of str
        Quality remarks (blur, small boards, coverage).
    ids : tuple of ndarray or None
        Per view, the board corner index of each corner (ChArUco views show a subset of the
        board's corners); None: every view holds all corners in order.
    partial_views : int
        Views that show only part of the board (ChArUco: a chessboard detector needs it all).
    """

    names: tuple[str, ...]
    left_px: tuple[np.ndarray, ...]
    right_px: tuple[np.ndarray, ...]
    methods: tuple[str, ...]
    image_size: tuple[int, int]
    board: BoardSpec
    rejected: tuple[RejectedView, ...] = ()
    warnings: tuple[str, ...] = ()
    ids: tuple[np.ndarray, ...] | None = None
    partial_views: int = 0

    def subset(self, keep: list[int]) -> "StereoViews":
        """The views at indices ``keep``."""
        return StereoViews(tuple(self.names[i] for i in keep), tuple(self.left_px[i] for i in keep),
                           tuple(self.right_px[i] for i in keep),
                           tuple(self.methods[i] for i in keep), self.image_size, self.board,
                           self.rejected, self.warnings,
                           None if self.ids is None else tuple(self.ids[i] for i in keep),
                           self.partial_views)

    def object_points(self, k: int, dtype: type = np.float32) -> np.ndarray:
        """Board-frame points (N, 3) of view ``k``'s corners, in their order."""
        obj = self.board.object_points(dtype)
        return obj if self.ids is None else obj[self.ids[k]]


@dataclass(frozen=True)
class CalibrationResult:
    """A stereo calibration and everything its quality report shows.

    Attributes
    ----------
    calibration : StereoCalibration
    views : StereoViews
        The views used.
    rejected : tuple of RejectedView
        All views not used (detection and pruning), with reasons.
    pruned : dict
        ``{name: (left, right, stereo) RMS px}`` of the pruned views when they were dropped.
    warnings : tuple of str
    coverage_left, coverage_right : Coverage
    epipolar_max_px : float
    distortion_model : str
    board_rvecs, board_tvecs : tuple of ndarray, shape (3,)
        Board pose of each used view in the left camera frame (``x_left = R(rvec) X + tvec``,
        metres) from the final ``cv2.stereoCalibrate``: the report draws and reprojects them.
    std_intrinsics_left, std_intrinsics_right : ndarray or None
        Standard deviations of ``fx, fy, cx, cy`` and the distortion coefficients from the
        per-camera ``cv2.calibrateCameraExtended`` on the used views (px and unitless).
    """

    calibration: StereoCalibration
    views: StereoViews
    rejected: tuple[RejectedView, ...]
    pruned: dict
    warnings: tuple[str, ...]
    coverage_left: Coverage
    coverage_right: Coverage
    epipolar_max_px: float
    distortion_model: str
    board_rvecs: tuple[np.ndarray, ...] = ()
    board_tvecs: tuple[np.ndarray, ...] = ()
    std_intrinsics_left: np.ndarray | None = None
    std_intrinsics_right: np.ndarray | None = None

    def summary(self, output: str | os.PathLike | None = None) -> dict:
        """Machine-readable summary: the documented ``uwrange calibrate --json`` schema."""
        c = self.calibration

        def cam(K, dist):
            return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]),
                    "cy": float(K[1, 2]), "dist": [float(v) for v in dist]}

        return {
            "views_used": len(self.views.names),
            "views_rejected": [{"view": r.name, "reason": r.reason} for r in self.rejected],
            "rms_px": {k: float(v) for k, v in c.rms_px.items()},
            "per_view_rms_px": [
                {"view": n, "left": float(e[0]), "right": float(e[1]), "stereo": float(e[2])}
                for n, e in zip(c.view_names, c.per_view_rms_px)],
            "left": cam(c.K_left, c.dist_left),
            "right": cam(c.K_right, c.dist_right),
            "baseline_m": c.baseline_m,
            "epipolar_error_px": float(c.epipolar_error_px),
            "epipolar_max_px": float(self.epipolar_max_px),
            "medium": c.medium,
            "water_index": c.water_index,
            "refraction_model": c.refraction_model,
            "distortion_model": self.distortion_model,
            "image_size": list(c.image_size),
            "board_depth_m": None if c.board_depth_m is None else list(c.board_depth_m),
            "coverage": {"left": self.coverage_left.grid_fraction,
                         "right": self.coverage_right.grid_fraction,
                         "left_edges": self.coverage_left.edge_fraction,
                         "right_edges": self.coverage_right.edge_fraction},
            "warnings": list(self.warnings),
            "partial_views": self.views.partial_views,
            "output": None if output is None else str(output),
        }


def find_image_pairs(folder: str | os.PathLike, *, left_glob: str = "left*",
                     right_glob: str = "right*", side_by_side: bool = False,
                     frame_glob: str = "*") -> list[ImagePair]:
    """List the stereo views of a folder, paired in sorted file-name order.

    Parameters
    ----------
    folder : str or path-like
        Folder with the images.
    left_glob, right_glob : str, optional
        Patterns of the left and right image names (image extensions only).
    side_by_side : bool, optional
        Each frame of ``frame_glob`` holds left | right halves of one sensor.
    frame_glob : str, optional
        Pattern of the side-by-side frames.

    Returns
    -------
    list of ImagePair

    Raises
    ------
    InputError
        If the folder does not exist, has no matching images, the left and right counts
        differ, or a pair's two images are one file or identical
        (:func:`uwrange.io.sources.refuse_same_pairs`).
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError(f"expected a folder of calibration images, got {str(root)!r} (no such folder)")
    files = sorted(p for p in root.iterdir() if p.is_file() and p.suffix.lower() in _IMAGE_EXT)

    def match(pattern: str) -> list[Path]:
        return [p for p in files if fnmatch.fnmatch(p.name, pattern)]

    if side_by_side:
        frames = match(frame_glob)
        if not frames:
            raise InputError(f"expected side-by-side frames matching {frame_glob!r} in {root}, got none")
        return [ImagePair(p.stem, p) for p in frames]
    lefts, rights = match(left_glob), match(right_glob)
    if not lefts and not rights:
        raise InputError(f"expected images matching {left_glob!r} and {right_glob!r} in {root}, got "
                         "none; set --left-glob/--right-glob or --side-by-side")
    if len(lefts) != len(rights):
        raise InputError(f"expected as many left as right images in {root}, got {len(lefts)} "
                         f"{left_glob!r} and {len(rights)} {right_glob!r}")
    pairs = list(zip(lefts, rights))
    refuse_same_pairs(pairs, hint=f"--left-glob {left_glob!r} and --right-glob {right_glob!r} "
                                  "must pick different files")
    return [ImagePair(lp.stem, lp, rp) for lp, rp in pairs]


def _read_pair(pair: ImagePair) -> tuple[np.ndarray, np.ndarray]:
    if pair.side_by_side:
        frame = read_image(pair.left_path, mode="gray", what="a side-by-side calibration frame")
        h, w = frame.shape
        if w % 2:
            raise ImageError(f"expected a side-by-side frame of even width, got {w} px in "
                             f"{pair.left_path.name}")
        return frame[:, : w // 2], frame[:, w // 2:]
    left, right = (read_image(p, mode="gray", what="a calibration image")
                   for p in (pair.left_path, pair.right_path))
    if left.shape != right.shape:
        raise ImageError(f"expected left and right images of one size, got "
                         f"{left.shape[1]}x{left.shape[0]} ({pair.left_path.name}) and "
                         f"{right.shape[1]}x{right.shape[0]} ({pair.right_path.name})")
    return left, right


def _detect_pair(pair: ImagePair, board: BoardSpec, refine: str = DEFAULT_CORNER_REFINE):
    left, right = _read_pair(pair)
    return left, right, detect_corners(left, board.pattern_size, refine=refine), detect_corners(
        right, board.pattern_size, refine=refine)


def detect_views(pairs: list[ImagePair], board: BoardSpec, *,
                 progress: ProgressFn | None = None, workers: int = 1,
                 refine: str = DEFAULT_CORNER_REFINE) -> StereoViews:
    """Detect the board in both images of every pair and check view quality.

    Parameters
    ----------
    pairs : list of ImagePair
    board : BoardSpec
    progress : callable, optional
        Called as ``progress(done, total)`` after each pair.
    workers : int, optional
        Threads detecting pairs in parallel (OpenCV releases the GIL).
    refine : str, optional
        Chessboard corner refinement, ``"none"`` or ``"saddle"``
        (:func:`~uwrange.calib.board.detect_corners`); a ChArUco board keeps its own.

    Returns
    -------
    StereoViews
        Views with the board in both images (duplicates removed).

    Raises
    ------
    InputError
        If ``pairs`` is empty, or ``refine`` is unknown.
    ImageError
        If an image is unreadable or the image sizes differ.
    BoardNotFoundError
        If the board is found in no image; suggests a nearby size when one is found.
    """
    if not pairs:
        raise InputError("expected at least one image pair, got none")
    if workers < 1:
        raise InputError(f"expected at least 1 worker, got {workers}")
    if refine not in CORNER_REFINEMENTS:
        raise InputError(f"expected a corner refinement in {', '.join(CORNER_REFINEMENTS)}, got "
                         f"{refine!r}")
    from uwrange.calib.charuco import CharucoSpec

    if isinstance(board, CharucoSpec):
        return _charuco_views(pairs, board, progress=progress, workers=workers)
    size = None
    names, lefts, rights, methods, sharp, rejected = [], [], [], [], [], []
    first_images = []
    found_any = False
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results = pool.map(lambda p: _detect_pair(p, board, refine), pairs)
        detected = []
        for k, res in enumerate(results):
            detected.append(res)
            if progress is not None:
                progress(k + 1, len(pairs))
    for pair, (left, right, dl, dr) in zip(pairs, detected):
        this_size = (left.shape[1], left.shape[0])
        if size is None:
            size = this_size
        elif this_size != size:
            raise ImageError(f"expected all images of {size[0]}x{size[1]} px, got "
                             f"{this_size[0]}x{this_size[1]} in {pair.name}")
        if len(first_images) < 2:
            first_images.append(left)
        found_any = found_any or dl.found or dr.found
        if dl.found and dr.found:
            names.append(pair.name)
            lefts.append(dl.corners_px)
            rights.append(align_corner_order(dl.corners_px, dr.corners_px))
            methods.append(f"{dl.method}+{dr.method}")
            sharp.append(min(sharpness(left, dl.corners_px), sharpness(right, dr.corners_px)))
        else:
            where = "either image" if not (dl.found or dr.found) else (
                "the right image" if dl.found else "the left image")
            rejected.append(RejectedView(pair.name, f"board not found in {where}"))
    if not found_any:
        hint = suggest_pattern_size(first_images, board.pattern_size)
        msg = (f"expected a {board.cols}x{board.rows} board (inner corners), got none in "
               f"{len(pairs)} pairs")
        if hint:
            msg += f"; found a {hint[0]}x{hint[1]} board: did you mean --corners {hint[0]}x{hint[1]}?"
        msg += " (count inner corners, not squares; check focus and lighting)"
        raise BoardNotFoundError(msg)
    return _checked_views(names, lefts, rights, methods, sharp, rejected, size, board)


def _charuco_views(pairs, board, *, progress, workers) -> StereoViews:
    from uwrange.calib.charuco import detect_charuco_views

    names, lefts, rights, ids, sharp, rejected, partial, size = detect_charuco_views(
        pairs, board, read_pair=_read_pair, progress=progress, workers=workers)
    return _checked_views(names, lefts, rights, ["charuco+charuco"] * len(names), sharp,
                          [RejectedView(*r) for r in rejected], size, board, ids=ids,
                          partial=partial)


def _checked_views(names, lefts, rights, methods, sharp, rejected, size, board, *, ids=None,
                   partial=0) -> StereoViews:
    """Duplicates dropped, blur and small boards flagged: the views of :func:`detect_views`."""
    warnings = []
    if ids is None:
        dups = find_duplicate_views(lefts)
    else:  # views of different corner subsets: compared on the full board's projection
        dups = find_duplicate_views([_full_projection(p, i, board) for p, i in zip(lefts, ids)])
    keep = [i for i in range(len(names)) if i not in dups]
    for i, j in sorted(dups.items()):
        rejected.append(RejectedView(names[i], f"duplicate of view {names[j]} (same board pose)"))
    if keep:
        med = float(np.median([sharp[i] for i in keep]))
        for i in keep:
            if sharp[i] < BLUR_RATIO * med:
                warnings.append(f"view {names[i]} looks blurred (sharpness {sharp[i]:.0f} vs "
                                f"median {med:.0f})")
            area = board_area_fraction(lefts[i], size)
            if area < SMALL_BOARD_FRACTION:
                warnings.append(f"view {names[i]}: board covers only {area:.1%} of the image; "
                                "move it closer")
    views = StereoViews(tuple(names), tuple(lefts), tuple(rights), tuple(methods), size, board,
                        ids=None if ids is None else tuple(ids))
    views = views.subset(keep)
    partial = partial - sum(1 for i in dups if ids is not None and len(ids[i]) < board.n_corners)
    return StereoViews(views.names, views.left_px, views.right_px, views.methods, size, board,
                       tuple(rejected), tuple(warnings), views.ids, partial)


def _full_projection(corners_px: np.ndarray, ids: np.ndarray, board: BoardSpec) -> np.ndarray:
    """All board corners of a partial view, through the homography of the seen ones."""
    obj = board.object_points(np.float64)[:, :2]
    H, _ = cv2.findHomography(obj[ids], np.asarray(corners_px, np.float64))
    if H is None:
        return np.full((board.n_corners, 2), np.nan)
    return cv2.perspectiveTransform(obj.reshape(-1, 1, 2), H).reshape(-1, 2)


def _obj(views: StereoViews) -> list[np.ndarray]:
    return [views.object_points(k) for k in range(len(views.names))]


def _pts(corners: tuple[np.ndarray, ...]) -> list[np.ndarray]:
    return [np.asarray(c, np.float32).reshape(-1, 1, 2) for c in corners]


def _mono(views: StereoViews, corners, flags: int):
    rms, K, D, _, _, std, _, per_view = cv2.calibrateCameraExtended(
        _obj(views), _pts(corners), views.image_size, None, None, flags=flags, criteria=_CRITERIA)
    return rms, K, D.ravel(), per_view.ravel(), std.ravel()


def _stereo(views: StereoViews, K1, D1, K2, D2, flags: int):
    out = cv2.stereoCalibrateExtended(
        _obj(views), _pts(views.left_px), _pts(views.right_px), K1, D1, K2, D2, views.image_size,
        None, None, flags=flags, criteria=_CRITERIA)
    rms, K1, D1, K2, D2, R, T, _, _, rvecs, tvecs, per_view = out
    return (rms, K1, D1.ravel(), K2, D2.ravel(), R, T.ravel(), per_view.reshape(-1, 2),
            tuple(np.ravel(v).copy() for v in rvecs), tuple(np.ravel(v).copy() for v in tvecs))


def _stereo_view_rms(per_view_lr: np.ndarray) -> np.ndarray:
    return np.sqrt(0.5 * (per_view_lr[:, 0] ** 2 + per_view_lr[:, 1] ** 2))


def check_calibration_options(*, distortion_model: str, medium: str, prune_k: float | None,
                              min_views: int) -> None:
    """Refuse calibration options that cannot work, before any corner is detected.

    Raises
    ------
    InputError
        An unknown distortion model or medium, a prune factor that is not a finite number
        above 1 (a NaN passes every ``<=`` test), or fewer than 3 minimum views.
    """
    if distortion_model not in DISTORTION_MODELS:
        raise InputError(f"expected a distortion model in {sorted(DISTORTION_MODELS)}, got "
                         f"{distortion_model!r}")
    if medium not in ("air", "water"):
        raise InputError(f"expected medium 'air' or 'water', got {medium!r}")
    if prune_k is not None and not (math.isfinite(prune_k) and prune_k > 1.0):
        raise InputError(f"expected prune k > 1 (times the median view error), got {prune_k}")
    if min_views < 3:
        raise InputError(f"expected min_views >= 3 (Zhang needs 3 views), got {min_views}")


def outlier_views(per_view_rms_px, prune_k: float = DEFAULT_PRUNE_K,
                  prune_floor_px: float = DEFAULT_PRUNE_FLOOR_PX) -> np.ndarray:
    """Which views are outliers: RMS above ``prune_k`` x the median in any of the columns.

    Parameters
    ----------
    per_view_rms_px : sequence of ndarray, each shape (V,)
        Per-view RMS, px (e.g. left, right, stereo).
    prune_k : float
        Multiple of each column's median above which a view is an outlier.
    prune_floor_px : float
        Views under this RMS are never outliers.

    Returns
    -------
    ndarray of bool, shape (V,)
    """
    bad = np.zeros(len(per_view_rms_px[0]), bool)
    for err in per_view_rms_px:
        bad |= np.asarray(err) > max(prune_k * float(np.median(err)), prune_floor_px)
    return bad


def calibrate_views(views: StereoViews, *, distortion_model: str = "standard",
                    prune_k: float | None = DEFAULT_PRUNE_K,
                    prune_floor_px: float = DEFAULT_PRUNE_FLOOR_PX,
                    min_views: int = DEFAULT_MIN_VIEWS, medium: str = "air",
                    water_index: float | None = None, alpha: float = 0.0,
                    source: str = "uwrange calibrate") -> CalibrationResult:
    """Stereo-calibrate from detected views, pruning outlier views.

    Parameters
    ----------
    views : StereoViews
    distortion_model : str, optional
        ``"standard"`` (k1, k2, p1, p2, k3) or ``"rational"`` (+ k4, k5, k6).
    prune_k : float or None, optional
        Drop views whose mono or stereo RMS exceeds ``prune_k x median`` (and
        ``prune_floor_px``), then recalibrate; repeated until none is left. None disables.
    prune_floor_px : float, optional
        Views under this RMS are never pruned.
    min_views : int, optional
        Fewest views to calibrate from; pruning never goes below it.
    medium : str, optional
        ``"air"`` (model ``none``) or ``"water"`` (calibrated in water: model ``watercal``).
    water_index : float, optional
        Recorded with a water calibration.
    alpha : float, optional
        Rectification free scaling (0: valid pixels only).
    source : str, optional
        Recorded in the calibration file.

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError
        For an unknown distortion model, medium or a bad ``prune_k``.
    CalibrationError
        If fewer than ``min_views`` views are available.

    Notes
    -----
    The per-view RMS of a view is over its N corners, ``sqrt(sum |e|^2 / N)``; the stereo
    RMS of a view combines both cameras, ``sqrt((e_l^2 + e_r^2) / 2)``. Per-view errors for
    pruning come from ``cv2.stereoCalibrate`` with the mono intrinsics fixed, so that one bad
    view (e.g. a wrong left/right pairing) cannot drag the intrinsics before it is caught; the
    final solution refines intrinsics and extrinsics jointly (``CALIB_USE_INTRINSIC_GUESS``).
    """
    check_calibration_options(distortion_model=distortion_model, medium=medium,
                              prune_k=prune_k, min_views=min_views)
    rejected = list(views.rejected)
    if len(views.names) < min_views:
        raise CalibrationError(
            f"expected at least {min_views} views with the board seen by both cameras, got "
            f"{len(views.names)} ({len(views.rejected)} rejected); take more views")
    mflags = DISTORTION_MODELS[distortion_model]
    pruned: dict[str, tuple[float, float, float]] = {}
    current = views
    while True:
        _, K1, D1, e1, std1 = _mono(current, current.left_px, mflags)
        _, K2, D2, e2, std2 = _mono(current, current.right_px, mflags)
        pv = _stereo(current, K1, D1, K2, D2, cv2.CALIB_FIX_INTRINSIC | mflags)[7]
        es = _stereo_view_rms(pv)
        if prune_k is None:
            break
        bad = outlier_views((e1, e2, es), prune_k, prune_floor_px)
        if not bad.any():
            break
        order = [i for i in np.argsort(-es) if bad[i]]
        room = len(es) - min_views
        if room <= 0:
            break
        drop = set(order[:room])
        for i in sorted(drop):
            thr_s = max(prune_k * float(np.median(es)), prune_floor_px)
            pruned[current.names[i]] = (float(e1[i]), float(e2[i]), float(es[i]))
            rejected.append(RejectedView(
                current.names[i],
                f"outlier: RMS left {e1[i]:.2f} / right {e2[i]:.2f} / stereo {es[i]:.2f} px > "
                f"{prune_k:g} x median (stereo threshold {thr_s:.2f} px)"))
        current = current.subset([i for i in range(len(es)) if i not in drop])
    rms_s, K1, D1, K2, D2, R, T, pv, rvecs, tvecs = _stereo(
        current, K1, D1, K2, D2, cv2.CALIB_USE_INTRINSIC_GUESS | mflags)
    n_coef = 8 if mflags & cv2.CALIB_RATIONAL_MODEL else 5   # OpenCV pads to 14 coefficients
    D1, D2 = D1[:n_coef], D2[:n_coef]
    per_view = np.column_stack([pv, _stereo_view_rms(pv)])
    _check_left_is_left(R, T)
    R1, R2, P1, P2, Q = stereo_rectify(K1, D1, K2, D2, R, T, current.image_size,
                                       refraction_model="none", alpha=alpha)
    model = "none" if medium == "air" else "watercal"
    calib = StereoCalibration(
        K_left=K1, dist_left=D1, K_right=K2, dist_right=D2, R=R, T=T,
        image_size=current.image_size, medium=medium, refraction_model=model,
        R1=R1, R2=R2, P1=P1, P2=P2, Q=Q, calibrated_in=medium,
        water_index=water_index if medium == "water" else None,
        rms_px={"left": float(np.sqrt(np.mean(pv[:, 0] ** 2))),
                "right": float(np.sqrt(np.mean(pv[:, 1] ** 2))), "stereo": float(rms_s)},
        per_view_rms_px=per_view, view_names=current.names, source=source)
    epi_rms, epi_max = epipolar_error_px(list(current.left_px), list(current.right_px), calib)
    # The parameters' covariance goes into the file: the points' and lengths' intervals
    # propagate it (uwrange.points.precision) instead of a rule-of-thumb scale error.
    objects = [current.object_points(k, np.float64) for k in range(len(current.names))]
    cov, n_lens, _ = stereo_covariance(
        calib, objects, list(current.left_px), list(current.right_px), list(rvecs), list(tvecs),
        cluster_robust=True)
    names, block = stereo_parameter_block(cov, n_lens)
    calib = calib.replace(epipolar_error_px=epi_rms, parameter_names=names,
                          parameter_covariance=block,
                          board_depth_m=board_depth_range_m(objects, rvecs, tvecs))
    cov_l = coverage(list(current.left_px), current.image_size)
    cov_r = coverage(list(current.right_px), current.image_size)
    warnings = list(views.warnings)
    for side, cov in (("left", cov_l), ("right", cov_r)):
        if cov.edge_fraction < 0.5:
            warnings.append(f"{side} camera: corners cover only {cov.edge_fraction:.0%} of the image "
                            "edges, where distortion is largest; add views near the edges/corners")
    if epi_rms >= 0.25:
        warnings.append(f"epipolar error {epi_rms:.2f} px is above the 0.25 px ROS threshold")
    return CalibrationResult(calib, current, tuple(rejected), pruned, tuple(warnings), cov_l, cov_r,
                             epi_max, distortion_model, rvecs, tvecs,
                             std1[:4 + n_coef].copy(), std2[:4 + n_coef].copy())


@dataclass(frozen=True)
class AirWaterComparison:
    """An air and a water calibration of the same rig (docs/optics.md §2k).

    Attributes
    ----------
    focal_ratio_left, focal_ratio_right : float
        ``mean(fx, fy)_water / mean(fx, fy)_air`` per camera (the effective ``n_w f_air`` for a
        ``paraxial``/``radial`` model derived from air) (about n_w for a flat port; the
        paper measured 1.344).
    baseline_air_m, baseline_water_m : float
    baseline_change : float
        ``B_water / B_air - 1`` (0 for an ideal parallel rig behind flat ports).
    focal_baseline_ratio : float
        ``(f B)_water / (f B)_air`` with the left focal: what sets depth.
    """

    focal_ratio_left: float
    focal_ratio_right: float
    baseline_air_m: float
    baseline_water_m: float
    baseline_change: float
    focal_baseline_ratio: float

    def as_dict(self) -> dict:
        """Plain dict (JSON); a non-finite ratio becomes ``None``."""
        return to_jsonable(self)


#: The largest relative baseline change between the air and the water calibration of one rig
#: that ``calib-compare`` accepts. Water moves the effective centres by the port's shift
#: (mm against a baseline of cm: a few per cent, docs/refraction.md); a doubled or halved
#: baseline is another rig or a unit slip.
SAME_RIG_BASELINE_CHANGE = 0.25


def compare_air_water(air: StereoCalibration, water: StereoCalibration) -> AirWaterComparison:
    """Compare an in-air and an in-water calibration of the same rig.

    Raises
    ------
    InputError
        If either is pre-rectified, the media are not air then water (swapped, or one medium
        twice), the image sizes differ, or the baselines differ by more than
        :data:`SAME_RIG_BASELINE_CHANGE` (two rigs).
    """
    for calib, what in ((air, "AIR_CALIB"), (water, "WATER_CALIB")):
        if calib.prerectified:
            raise InputError(f"expected {what} to be a calibration of the lenses, got a "
                             "pre-rectified one (a Middlebury calib.txt: no lens model, no "
                             "medium); pass the files uwrange calibrate wrote")
    if air.medium == "water" and water.medium == "air":
        raise InputError("expected the air calibration first and the water one second, got them "
                         "swapped (AIR_CALIB is for water, WATER_CALIB for air); swap the two")
    if air.medium != "air" or water.medium != "water":
        raise InputError(f"expected an air and a water calibration, got {air.medium} and "
                         f"{water.medium}: one medium given twice")
    if tuple(air.image_size) != tuple(water.image_size):
        raise InputError(f"expected calibrations of one image size, got {air.image_size} (air) "
                         f"and {water.image_size} (water)")
    change = water.baseline_m / air.baseline_m - 1.0
    if not abs(change) <= SAME_RIG_BASELINE_CHANGE:
        raise InputError(f"expected two calibrations of one rig (baselines within "
                         f"{SAME_RIG_BASELINE_CHANGE:.0%}), got {1e3 * air.baseline_m:.2f} mm in "
                         f"air and {1e3 * water.baseline_m:.2f} mm in water ({change:+.0%}): two "
                         "different rigs, or a calibration in other units")

    def f(calib: StereoCalibration, K: np.ndarray) -> float:
        # A model derived from air keeps the air K; its effective focal is n_w times it.
        scale = calib.water_index if calib.refraction_model in ("paraxial", "radial") else 1.0
        return 0.5 * (K[0, 0] + K[1, 1]) * scale

    rl = f(water, water.K_left) / f(air, air.K_left)
    rr = f(water, water.K_right) / f(air, air.K_right)
    return AirWaterComparison(rl, rr, air.baseline_m, water.baseline_m,
                              water.baseline_m / air.baseline_m - 1.0,
                              rl * water.baseline_m / air.baseline_m)


def _check_left_is_left(R: np.ndarray, T: np.ndarray) -> None:
    """Refuse a horizontal rig whose "left" camera sits to the right of the "right" one.

    With ``x_right = R x_left + T`` the right camera's centre in the left camera's frame is
    ``C = -R^T T``; for a side-by-side rig with the left camera on the left, ``C_x > 0``
    (``T_x < 0``). Swapped images calibrate just as well (same RMS) but every disparity
    changes sign: measured depths are then wrong, not missing (0.601 m for 0.809 m).
    Vertical rigs (``|C_y| > |C_x|``) are not checked.

    Raises
    ------
    CalibrationError
        ``C_x < 0`` on a horizontal rig.
    """
    C = -np.asarray(R, np.float64).T @ np.asarray(T, np.float64).reshape(3)
    if abs(C[0]) > abs(C[1]) and C[0] < 0:
        raise CalibrationError(
            f"expected the right camera to the right of the left one (x of its centre > 0), got "
            f"{1000 * C[0]:.1f} mm: left and right look swapped; swap --left-glob and "
            "--right-glob (or the halves of --side-by-side frames)")
