"""Calibration report: charts, parameter standard deviations, coverage gaps, depth error, files.

The rig is synthetic (exact corners from a known camera pair plus Gaussian noise), so the
numbers the report shows have known answers.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uwrange.calib.board import BoardSpec
from uwrange.calib.report import (
    coverage_gaps,
    depth_sigma_m,
    draw_per_view_errors,
    format_summary,
    reprojection,
    stereo_parameter_std,
    write_report,
)
from uwrange.calib.zhang import StereoViews, calibrate_views
from uwrange.errors import InputError

SIZE = (640, 480)
K_TRUE = np.array([[520.0, 0, 322.0], [0, 518.0, 243.0], [0, 0, 1]])
D_TRUE = np.array([-0.12, 0.05, 0.0005, -0.0003, 0.0])
R_TRUE = cv2.Rodrigues(np.array([0.01, -0.02, 0.005]))[0]
T_TRUE = np.array([-0.060, 0.0004, 0.0008])        # 60 mm baseline
BOARD = BoardSpec(9, 6, 0.025)


def synthetic_views(noise_px: float, seed: int, n_views: int = 12) -> StereoViews:
    """Board views seen by both cameras of the true rig, corners with Gaussian noise."""
    rng = np.random.default_rng(seed)
    obj = BOARD.object_points().astype(np.float64)
    centre = obj.mean(axis=0)
    names, lefts, rights = [], [], []
    pose_rng = np.random.default_rng(1)                   # same poses for every noise draw
    while len(names) < n_views:
        rvec = pose_rng.uniform(-0.5, 0.5, 3)
        z = pose_rng.uniform(0.35, 0.7)
        xy = pose_rng.uniform(-0.08, 0.08, 2)
        Rb = cv2.Rodrigues(rvec)[0]
        tvec = np.array([xy[0], xy[1], z]) - Rb @ centre
        l = cv2.projectPoints(obj, rvec, tvec, K_TRUE, D_TRUE)[0].reshape(-1, 2)
        r2, t2 = cv2.composeRT(rvec.reshape(3, 1), tvec.reshape(3, 1), cv2.Rodrigues(R_TRUE)[0],
                               T_TRUE.reshape(3, 1))[:2]
        r = cv2.projectPoints(obj, r2, t2, K_TRUE, D_TRUE)[0].reshape(-1, 2)
        inside = all(((p >= 5) & (p <= np.array(SIZE) - 5)).all() for p in (l, r))
        if inside:
            names.append(f"view{len(names) + 1:02d}")
            lefts.append(l + rng.normal(0, noise_px, l.shape))
            rights.append(r + rng.normal(0, noise_px, r.shape))
    return StereoViews(tuple(names), tuple(lefts), tuple(rights), ("sb+sb",) * len(names), SIZE,
                       BOARD)


@pytest.fixture(scope="module")
def result():
    return calibrate_views(synthetic_views(0.2, seed=0), prune_k=None)


def test_result_keeps_board_poses_and_std(result):
    n = len(result.views.names)
    assert len(result.board_rvecs) == n and len(result.board_tvecs) == n
    assert result.std_intrinsics_left.shape == (9,)        # fx fy cx cy k1 k2 p1 p2 k3
    # Reprojection at the kept poses reproduces the calibrated per-view RMS (same solution).
    rep = reprojection(result)
    for k in range(n):
        rms_l = np.sqrt(np.mean(np.sum((result.views.left_px[k] - rep["left"][k]) ** 2, axis=1)))
        assert rms_l == pytest.approx(result.calibration.per_view_rms_px[k, 0], rel=1e-3)


def test_parameter_std_matches_the_noise(result):
    std = stereo_parameter_std(result)
    # Residual sigma: 0.2 px of noise per coordinate, less the fitted degrees of freedom
    # (m = 2592 residuals, n = 96 parameters): within 5 %.
    assert std["sigma_px"] == pytest.approx(0.2, rel=0.05)
    # The joint fit is at least as well constrained as the per-camera fit (+15 % for the
    # different sigma estimates).
    assert std["left"][0] <= 1.15 * result.std_intrinsics_left[0]
    # The truth lies within 4 sigma of the estimate.
    c = result.calibration
    assert abs(c.baseline_m - np.linalg.norm(T_TRUE)) < 4 * std["baseline_m"]
    assert abs(c.K_left[0, 0] - K_TRUE[0, 0]) < 4 * std["left"][0]


def test_parameter_std_predicts_the_spread():
    # Monte Carlo: 12 noise draws on the same 8 poses; the spread of the calibrated baseline
    # and fx must agree with the predicted std within the sampling error of 12 draws (the
    # sample std over sigma lies in 0.49..1.56 with 99 % probability: chi with 11 dof).
    base, fx, pred_b, pred_f = [], [], [], []
    for seed in range(12):
        r = calibrate_views(synthetic_views(0.3, seed=100 + seed, n_views=8), prune_k=None)
        base.append(r.calibration.baseline_m)
        fx.append(r.calibration.K_left[0, 0])
        s = stereo_parameter_std(r)
        pred_b.append(s["baseline_m"])
        pred_f.append(s["left"][0])
    assert 0.49 < np.std(base, ddof=1) / np.mean(pred_b) < 1.56
    assert 0.49 < np.std(fx, ddof=1) / np.mean(pred_f) < 1.56


def test_coverage_gaps():
    w, h = SIZE
    full = [np.array([[5, 5], [w - 5, h - 5]], float)]
    assert coverage_gaps(full, SIZE) == []
    left_only = [np.array([[5, 5], [0.7 * w, h - 5]], float)]
    gaps = coverage_gaps(left_only, SIZE)
    assert len(gaps) == 1 and "right 25 %" in gaps[0] and "u > 480 px" in gaps[0]
    assert len(coverage_gaps([], SIZE)) == 4
    with pytest.raises(InputError, match="band fraction"):
        coverage_gaps(full, SIZE, fraction=0.5)


def test_depth_sigma_formula():
    # sigma_Z = Z^2 / (f B) sigma_d: 1 m, f = 500 px, B = 0.1 m, 0.25 px -> 5 mm.
    assert depth_sigma_m(1.0, focal_px=500.0, baseline_m=0.1, disparity_sigma_px=0.25) == \
        pytest.approx(0.005, rel=1e-12)
    # Check against the exact difference of Z = f B / d at d = 50 px.
    d = 50.0
    exact = 500 * 0.1 / (d - 0.01) - 500 * 0.1 / d
    assert depth_sigma_m(1.0, focal_px=500.0, baseline_m=0.1, disparity_sigma_px=0.01) == \
        pytest.approx(exact, rel=3e-4)


def test_per_view_chart_shows_the_pruning_error():
    views = synthetic_views(0.2, seed=3)
    right = list(views.right_px)
    right[4] = views.right_px[7]                          # a wrong pairing
    bad = StereoViews(views.names, views.left_px, tuple(right), views.methods, SIZE, BOARD)
    res = calibrate_views(bad)
    assert list(res.pruned) == ["view05"]
    stereo_err = res.pruned["view05"][2]
    assert stereo_err > 10.0                              # the stereo error that pruned it
    img = draw_per_view_errors(res)
    assert img.shape == (460, 1000, 3)
    # The pruned view's bars are hatched outlines in the Okabe-Ito vermillion for its
    # tick label: some pure red-dominant pixels exist on the right part of the chart.
    b, g, r = (img[..., k].astype(int) for k in range(3))
    red = (r > 180) & (g < 120) & (b < 60)
    assert red[:, 500:].any()
    assert "view05" in format_summary(res) and "outlier" in format_summary(res)


def test_write_report_files(result, tmp_path):
    paths = write_report(result, tmp_path / "rep")
    names = [p.name for p in paths]
    assert names[:4] == ["summary.txt", "per_view_errors.png", "coverage_left.png",
                         "coverage_right.png"]
    assert names[-1] == "report.html"
    assert {"residuals.png", "board_poses.png", "corners_worst.png", "corners_best.png",
            "parameters.png", "depth_error.png"} <= set(names)
    assert "rectified_pair.png" not in names               # needs the images
    for p in paths:
        assert p.stat().st_size > 0
        if p.suffix == ".png":
            assert cv2.imread(str(p)) is not None
    assert sorted(q.name for q in (tmp_path / "rep").iterdir()) == sorted(names)  # no temp files
    page = (tmp_path / "rep" / "report.html").read_text(encoding="utf-8")
    # Every chart inline except parameters.png, which the page shows as an HTML table.
    assert page.count("data:image/png;base64,") == len(names) - 3
    assert "<td>baseline |T| (mm)</td>" in page
    assert f"{1e3 * result.calibration.baseline_m:.3f}" in page


def test_write_report_below_a_file_writes_nothing(result, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(InputError, match="below the file"):
        write_report(result, blocker / "rep")
    assert blocker.read_text() == "x" and sorted(tmp_path.iterdir()) == [blocker]
