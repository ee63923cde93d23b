"""``uwrange calibrate`` as one call: find the pairs, detect corners, calibrate, write the file and report.

The steps live in :mod:`uwrange.calib.zhang` (algorithm), :mod:`uwrange.calib.file` (the file)
and :mod:`uwrange.calib.report` (the charts); this module only composes them, so that the
algorithm does not depend on its report.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from uwrange.calib.board import DEFAULT_CORNER_REFINE, BoardSpec
from uwrange.calib.file import write_calibration
from uwrange.calib.report import write_report
from uwrange.calib.zhang import (
    DEFAULT_MIN_VIEWS,
    DEFAULT_PRUNE_K,
    CalibrationResult,
    ProgressFn,
    calibrate_views,
    check_calibration_options,
    detect_views,
    find_image_pairs,
)

__all__ = ["run_calibration", "run_video_calibration"]


def run_calibration(folder: str | os.PathLike, board: BoardSpec, *,
                    output: str | os.PathLike, medium: str = "air", left_glob: str = "left*",
                    right_glob: str = "right*", side_by_side: bool = False,
                    frame_glob: str = "*", distortion_model: str = "standard",
                    prune_k: float | None = DEFAULT_PRUNE_K,
                    min_views: int = DEFAULT_MIN_VIEWS, water_index: float | None = None,
                    report_dir: str | os.PathLike | None = None,
                    progress: ProgressFn | None = None, workers: int = 1,
                    through_port_glass_m: float | None = None,
                    glass_index: float = 1.52,
                    corner_refine: str = DEFAULT_CORNER_REFINE) -> CalibrationResult:
    """Calibrate a stereo rig from a folder and write the calibration file (and report).

    Everything is computed before anything is written; the file is written atomically, so a
    failure leaves no output behind.

    Parameters
    ----------
    folder : str or path-like
    board : BoardSpec
    output : str or path-like
        Calibration file to write (``.yaml``).
    medium, left_glob, right_glob, side_by_side, frame_glob, distortion_model, prune_k, min_views, water_index
        See :func:`find_image_pairs` and :func:`calibrate_views`.
    report_dir : str or path-like, optional
        Where to write the PNG report (per-view errors, coverage) and ``summary.txt``.
    progress : callable, optional
        ``progress(done, total)`` during corner detection.
    workers : int, optional
        Detection threads.
    through_port_glass_m : float, optional
        The air views were taken through flat ports of this glass thickness (m): the plate is
        taken out of the lens models (:func:`uwrange.calib.through_port.remove_port_plate`)
        and the file holds the bare lenses.
    glass_index : float, optional
        The ports' n_g, with ``through_port_glass_m``.
    corner_refine : str, optional
        ``"none"`` or ``"saddle"`` (:func:`~uwrange.calib.board.detect_corners`).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    InputError, ImageError, BoardNotFoundError, CalibrationError
        See the steps.
    """
    check_calibration_options(distortion_model=distortion_model, medium=medium,
                              prune_k=prune_k, min_views=min_views)
    pairs = find_image_pairs(folder, left_glob=left_glob, right_glob=right_glob,
                             side_by_side=side_by_side, frame_glob=frame_glob)
    views = detect_views(pairs, board, progress=progress, workers=workers, refine=corner_refine)
    result = calibrate_views(views, distortion_model=distortion_model, prune_k=prune_k,
                             min_views=min_views, medium=medium, water_index=water_index,
                             source=f"uwrange calibrate {Path(folder).name} "
                                    + (board.describe() if hasattr(board, "describe") else
                                       f"({board.cols}x{board.rows}, {board.square_m * 1e3:g} mm)"))
    if through_port_glass_m is not None:
        # Imported here: scipy loads only for this.
        from uwrange.calib.through_port import remove_port_plate

        calib, _ = remove_port_plate(result, glass_thickness_m=through_port_glass_m,
                                     glass_index=glass_index)
        note = (f"the ports' {through_port_glass_m * 1e3:g} mm glass plate was taken out of "
                "the lens models: this file holds the bare lenses")
        result = dataclasses.replace(result, calibration=calib, warnings=(*result.warnings, note))
    write_calibration(result.calibration, output)
    if report_dir is not None:
        write_report(result, report_dir, pairs=pairs)
    return result


def run_video_calibration(left_video: str | os.PathLike, right_video: str | os.PathLike,
                          board: BoardSpec, *, output: str | os.PathLike,
                          offset_frames: float = 0.0, every: int = 1, max_views: int = 40,
                          medium: str = "air", distortion_model: str = "standard",
                          prune_k: float | None = DEFAULT_PRUNE_K,
                          min_views: int = DEFAULT_MIN_VIEWS, water_index: float | None = None,
                          report_dir: str | os.PathLike | None = None,
                          progress: ProgressFn | None = None,
                          corner_refine: str = DEFAULT_CORNER_REFINE):
    """Calibrate from two videos of a waved board (:mod:`uwrange.calib.video`) and write the file.

    ``corner_refine``: the chessboard corners' refinement (``board.CORNER_REFINEMENTS``).

    Returns
    -------
    (CalibrationResult, VideoSelection, list of str)
        The calibration, how its views were chosen, and the coverage advice.

    Raises
    ------
    InputError, ImageError, BoardNotFoundError, CalibrationError
        See :func:`~uwrange.calib.video.views_from_videos` and :func:`calibrate_views`.
    """
    from uwrange.calib.video import coverage_advice, views_from_videos

    views, selection = views_from_videos(left_video, right_video, board,
                                         offset_frames=offset_frames, every=every,
                                         max_views=max_views, progress=progress,
                                         corner_refine=corner_refine)
    result = calibrate_views(views, distortion_model=distortion_model, prune_k=prune_k,
                             min_views=min_views, medium=medium, water_index=water_index,
                             source=f"uwrange calibrate {Path(left_video).name} "
                                    f"{Path(right_video).name} (offset {selection.offset_frames:+d})")
    advice = coverage_advice(result.views, result.board_rvecs)
    result = dataclasses.replace(result, warnings=(*result.warnings, *advice))
    write_calibration(result.calibration, output)
    if report_dir is not None:
        write_report(result, report_dir, pairs=None)
    return result, selection, advice
