"""Stereo calibration on real data (OpenCV's set) and on the bundled calib_data renders."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange.calib.board import BoardSpec, align_corner_order
from uwrange.calib.report import format_summary, write_report
from uwrange.calib.water_models import derive_water_calibration, resolve_water_index
from uwrange.calib.zhang import (
    StereoViews,
    calibrate_views,
    compare_air_water,
    detect_views,
    find_image_pairs,
)
from uwrange.errors import BoardNotFoundError, CalibrationError, InputError

ROOT = Path(__file__).resolve().parents[1]
OPENCV_SET = ROOT / ".." / "shared" / "data" / "opencv-stereo-chessboard"
CALIB_DATA = ROOT / "calib_data"
needs_opencv = pytest.mark.skipif(not OPENCV_SET.is_dir(),
                                  reason="../shared/data/opencv-stereo-chessboard absent")


@pytest.fixture(scope="session")
def opencv_views():
    if not OPENCV_SET.is_dir():
        pytest.skip("../shared/data/opencv-stereo-chessboard absent")
    return detect_views(find_image_pairs(OPENCV_SET), BoardSpec(9, 6, 1.0), workers=2)


@pytest.fixture(scope="session")
def opencv_result(opencv_views):
    return calibrate_views(opencv_views)


@needs_opencv
def test_opencv_set_uses_12_of_13_pairs_under_035px(opencv_result):
    # Issue 3 target: >= 12 of 13 pairs at stereo RMS <= 0.35 px (plain OpenCV: 10 pairs at
    # 0.28 px with SB, 13 at 0.45 px classic). SB's 180-degree corner-order ambiguity between
    # the two images of a pair is what breaks plain OpenCV; align_corner_order fixes it.
    calib = opencv_result.calibration
    assert len(opencv_result.views.names) >= 12
    assert calib.rms_px["stereo"] <= 0.35
    assert calib.rms_px["left"] <= 0.35 and calib.rms_px["right"] <= 0.35
    assert calib.epipolar_error_px < 0.25          # ROS "acceptable"
    assert calib.per_view_rms_px.shape == (len(opencv_result.views.names), 3)
    # Square size 1: T in squares. A third party's stereo_calib run (intrinsics.yml) gives
    # fx = 534.0 px with another distortion model; 1 % covers the model difference.
    assert calib.K_left[0, 0] == pytest.approx(534.0, rel=0.01)
    assert calib.baseline_m == pytest.approx(3.32, rel=0.02)   # their |T| = 3.32 squares


@needs_opencv
def test_corrupted_pairing_is_pruned(opencv_views):
    right = list(opencv_views.right_px)
    right[2] = align_corner_order(opencv_views.left_px[2], opencv_views.right_px[6])
    bad = StereoViews(opencv_views.names, opencv_views.left_px, tuple(right),
                      opencv_views.methods, opencv_views.image_size, opencv_views.board)
    unpruned = calibrate_views(bad, prune_k=None)
    assert unpruned.calibration.rms_px["stereo"] > 5.0    # the wrong pair ruins the solution
    result = calibrate_views(bad)
    assert [r.name for r in result.rejected] == [opencv_views.names[2]]
    assert "outlier" in result.rejected[0].reason
    assert opencv_views.names[2] in result.pruned
    assert result.calibration.rms_px["stereo"] <= 0.35


@needs_opencv
def test_too_few_views_and_bad_options(opencv_views):
    few = opencv_views.subset([0, 1, 2, 3])
    with pytest.raises(CalibrationError, match="at least 6 views"):
        calibrate_views(few)
    with pytest.raises(InputError, match="distortion model"):
        calibrate_views(opencv_views, distortion_model="fisheye")
    with pytest.raises(InputError, match="medium"):
        calibrate_views(opencv_views, medium="space")
    with pytest.raises(InputError, match="prune k"):
        calibrate_views(opencv_views, prune_k=0.5)
    with pytest.raises(InputError, match="min_views"):
        calibrate_views(opencv_views, min_views=2)


@needs_opencv
def test_rational_model_and_report(opencv_views, opencv_result, tmp_path):
    rational = calibrate_views(opencv_views, distortion_model="rational")
    assert rational.calibration.dist_left.size == 8
    assert rational.calibration.rms_px["stereo"] <= 0.35
    paths = write_report(opencv_result, tmp_path / "rep")
    assert [p.name for p in paths][:4] == ["summary.txt", "per_view_errors.png",
                                           "coverage_left.png", "coverage_right.png"]
    assert cv2.imread(str(paths[2])).shape[1] == 900     # matplotlib chart (tests/test_report.py)
    text = format_summary(opencv_result)
    assert "views used: 13" in text and "epipolar" in text
    summary = opencv_result.summary("x.yaml")
    assert summary["views_used"] == 13 and summary["output"] == "x.yaml"
    assert set(summary["rms_px"]) == {"left", "right", "stereo"}
    json.dumps(summary)                             # JSON-serialisable


@needs_opencv
def test_compare_air_water_paraxial(opencv_result):
    air = opencv_result.calibration
    water = derive_water_calibration(air, model="paraxial", water_index=1.344)
    cmp = compare_air_water(air, water)
    assert cmp.focal_ratio_left == pytest.approx(1.344, rel=1e-12)
    assert cmp.baseline_change == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="one image size"):
        compare_air_water(air, water.replace(image_size=(320, 240)))
    with pytest.raises(InputError, match="in-air calibration"):
        derive_water_calibration(water, model="radial", water_index=1.34)
    with pytest.raises(InputError, match="refraction model"):
        derive_water_calibration(air, model="dome", water_index=1.34)


def test_resolve_water_index():
    assert resolve_water_index(water_index=1.34) == 1.34
    # docs/optics.md §3.1 table: S = 35, T = 20, 532 nm -> 1.34151.
    assert resolve_water_index(salinity_psu=35, temperature_c=20, wavelength_nm=532) == \
        pytest.approx(1.34151, abs=1e-5)
    assert 1.33 < resolve_water_index(preset="fresh") < 1.34
    with pytest.raises(InputError, match="exactly one"):
        resolve_water_index()
    with pytest.raises(InputError, match="exactly one"):
        resolve_water_index(water_index=1.34, preset="sea")
    with pytest.raises(InputError, match="only one"):
        resolve_water_index(salinity_psu=35)
    with pytest.raises(InputError, match="1.30-1.40"):
        resolve_water_index(water_index=1.5)


def test_board_never_found_message(tmp_path):
    blank = np.full((120, 160), 128, np.uint8)
    for i in range(2):
        cv2.imwrite(str(tmp_path / f"left{i}.png"), blank)
        cv2.imwrite(str(tmp_path / f"right{i}.png"), blank - 1)  # not the left bytes again
    with pytest.raises(BoardNotFoundError, match="inner corners"):
        detect_views(find_image_pairs(tmp_path), BoardSpec(7, 5, 0.02))


# --- calib_data (rendered by uwrange synth; truth.json holds the true rig) -------------------

def _truth(folder: Path) -> dict:
    data = json.loads((folder / "truth.json").read_text())

    def find(d):
        if isinstance(d, dict):
            if isinstance(d.get("left"), dict) and "K" in d["left"] and "T" in d:
                return d
            for v in d.values():
                got = find(v)
                if got is not None:
                    return got
        return None

    rig = find(data)
    if rig is None:
        pytest.skip(f"{folder}/truth.json has no rig (left.K, T) in a known layout")
    return rig


def _calib_data(medium: str):
    folder = CALIB_DATA / medium
    if not (folder / "truth.json").is_file():
        pytest.skip(f"calib_data/{medium} not rendered yet (make data)")
    views = detect_views(find_image_pairs(folder, left_glob="left_*", right_glob="right_*"),
                         BoardSpec(10, 7, 0.022), workers=2)
    return calibrate_views(views, medium=medium), _truth(folder)


@pytest.fixture(scope="session")
def air_data():
    return _calib_data("air")


@pytest.fixture(scope="session")
def water_data():
    return _calib_data("water")


@pytest.mark.slow
def test_calib_data_air_against_truth(air_data):
    result, rig = air_data
    calib = result.calibration
    for side, K in (("left", calib.K_left), ("right", calib.K_right)):
        K_true = np.asarray(rig[side]["K"])
        # Issue 3 target: intrinsics within 0.3 % of the truth (fx, fy, cx, cy).
        for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
            assert K[i, j] == pytest.approx(K_true[i, j], rel=3e-3)
    assert calib.rms_px["stereo"] < 0.3
    assert calib.baseline_m == pytest.approx(np.linalg.norm(rig["T"]), rel=5e-3)


@pytest.mark.slow
def test_calib_data_water_focal_ratio(air_data, water_data):
    (air, _), (water, wrig) = air_data, water_data
    n_w = float(wrig.get("medium_index", 1.34))
    cmp = compare_air_water(air.calibration, water.calibration)
    # Issue 3 target: f_water / f_air within 0.5 % of the water index (docs/optics.md §2c:
    # 1.3397-1.3426 for n = 1.34 with d = 0-20 mm).
    assert cmp.focal_ratio_left == pytest.approx(n_w, rel=5e-3)
    assert cmp.focal_ratio_right == pytest.approx(n_w, rel=5e-3)
    assert water.calibration.rms_px["stereo"] < 0.3
    # Refraction leaves the baseline of a parallel rig unchanged (docs/optics.md §1.6).
    assert abs(cmp.baseline_change) < 5e-3
