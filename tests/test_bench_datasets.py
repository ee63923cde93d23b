"""Dataset accuracy of ``uwrange bench``: truth conversion, harness check, report, bad input."""

import json

import cv2
import numpy as np
import pytest
from conftest import CALIB_DATA, SHARED_DATA, require

from uwrange.bench.evaluate import evaluate_dataset, harness_check
from uwrange.bench.rectified_truth import disparity_range_from_truth, rectified_truth, sample_raw_depth
from uwrange.bench.reference import direct_opencv_sgbm
from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.calib.file import write_calibration
from uwrange.calib.rectification import build_rectification
from uwrange.errors import DatasetError, InputError
from uwrange.io.formats import write_pfm
from uwrange.stereo.matching import MatcherConfig
from uwrange.stereo.ranging import depth_from_disparity
from uwrange.synth.bundle import write_scene
from uwrange.synth.geometry import Plane
from uwrange.synth.render import Scene, render_stereo
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration

SIZE = (320, 240)
WALL_Z_M = 0.9


# --------------------------------------------------------------------------- truth conversion


def _wall_truth(rig):
    """Render a fronto-parallel wall at Z = 0.9 m and derive its rectified truth."""
    wall = Plane(1, "rust", point=[0, 0, WALL_Z_M], normal=[0, 0, -1], is_target=True)
    pair = render_stereo(rig, Scene([wall], water="clear" if rig.in_water else "air"),
                         supersample=1)
    calib = truth_calibration(rig)
    rect = build_rectification(calib)
    return pair, calib, rect, rectified_truth(pair.depth_m, rig, calib, rect, object_ids=pair.ids)


def _wall_closed_form(calib, rect):
    """d(p) = f B (R1 e_z . K^-1 p) / (Z0 + Delta) for the wall e_z . P = Z0.

    The virtual rectified ray of pixel p is r = K^-1 (u, v, 1); its point X_v = s r satisfies
    e_z . (R1^T X_v - Delta e_z) = Z0, so Z_v = s = (Z0 + Delta) / ((R1 e_z) . r).
    """
    w, h = rect.image_size
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(calib.P1[:, :3]).T
    return (rect.focal_px * rect.baseline_m * (rays @ calib.R1[:, 2])
            / (WALL_Z_M + rect.centre_shift_m))


def test_flat_wall_truth_in_air_is_exact():
    rig = default_rig(SIZE, with_ports=False)
    pair, calib, rect, truth = _wall_truth(rig)
    expected = _wall_closed_form(calib, rect)
    assert np.isfinite(truth.disparity_px).mean() > 0.99  # only the rectified border is lost
    # No port: a single-viewpoint camera, so model and correspondence are both exact; the
    # tolerance is float32 remap coordinates (1e-5 px at 320 px) and undistortPoints
    # convergence (measured 1.7e-5 px).
    assert np.nanmax(np.abs(truth.model_disparity_px - expected)) < 1e-4
    assert np.nanmax(np.abs(truth.disparity_px - expected)) < 1e-3
    assert np.nanmax(np.abs(truth.vertical_disparity_px)) < 1e-3
    # Depth truth is Z along the rectified axis: Z = f B / d for the exact disparity.
    z = depth_from_disparity(truth.model_disparity_px, focal_px=rect.focal_px,
                             baseline_m=rect.baseline_m)
    assert np.nanmax(np.abs(z - truth.depth_m)) < 1e-9


def test_flat_wall_truth_in_water_through_the_port():
    rig = default_rig(SIZE, medium_index=1.34)
    pair, calib, rect, truth = _wall_truth(rig)
    expected = _wall_closed_form(calib, rect)
    assert rect.centre_shift_m == pytest.approx(0.34 * 0.005 + (1.34 / 1.52 - 1) * 0.008)
    # The model disparity f B / Z_v puts the true point into the virtual camera exactly; the
    # only difference to the closed form is the point's sideways offset from the virtual ray
    # (caustic, < 0.5 mm) times the 0.3 deg tilt of R1: measured 1.5e-4 px.
    assert np.nanmax(np.abs(truth.model_disparity_px - expected)) < 1e-3
    # The true correspondence differs by the viewpoint's movement with field angle
    # (docs/optics.md §1.4): measured median 0.012 px, max 0.082 px at 320x240 and 0.9 m.
    gap = truth.model_gap_px()
    assert 0.003 < gap["median"] < 0.03 and gap["max"] < 0.15
    assert gap["max_vertical"] < 0.1
    z = depth_from_disparity(truth.model_disparity_px, focal_px=rect.focal_px,
                             baseline_m=rect.baseline_m, centre_shift_m=rect.centre_shift_m)
    # Z_v - Delta equals the rectified depth up to Delta (1 - cos 0.3 deg) ~ 1e-8 m.
    assert np.nanmax(np.abs(z - truth.depth_m)) < 1e-7


def test_sample_raw_depth_interpolates_inverse_depth_inside_one_surface():
    h, w = 6, 8
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    depth = 1.0 / (0.5 + 0.03 * u + 0.02 * v)  # a plane: 1/Z affine in (u, v)
    ids = np.ones((h, w), np.uint8)
    ids[:, 6:] = 2
    mx = np.array([[1.25, 4.5, 5.5, -0.1, 7.0]])
    my = np.array([[2.75, 0.0, 3.0, 1.0, 5.0]])
    out = sample_raw_depth(depth, mx, my, object_ids=ids)
    expected = 1.0 / (0.5 + 0.03 * mx + 0.02 * my)
    # bilinear interpolation of an affine function is exact (float64 rounding)
    np.testing.assert_allclose(out[0, :2], expected[0, :2], rtol=1e-12)
    # x = 5.5 mixes ids 1 and 2; x = -0.1 is outside; (7, 5) is the last pixel centre (id 2)
    assert np.isnan(out[0, 2]) and np.isnan(out[0, 3])
    assert out[0, 4] == pytest.approx(depth[5, 7], rel=1e-12)
    # without ids a depth jump > 2 % of 1/Z is a boundary; a NaN neighbour is one too
    stepped = 1.0 / (0.5 + 0.002 * u + 0.001 * v)  # a gentle plane: 1/Z steps < 0.5 %/px
    stepped[:, 5:] *= 2.0
    stepped[0, 0] = np.nan
    out = sample_raw_depth(stepped, np.array([[4.5, 2.5, 0.5]]), np.array([[1.0, 1.0, 0.5]]))
    assert np.isnan(out[0, 0]) and np.isfinite(out[0, 1]) and np.isnan(out[0, 2])
    with pytest.raises(InputError, match="maps of one"):
        sample_raw_depth(depth, mx, my[:, :2])
    with pytest.raises(InputError, match="object ids"):
        sample_raw_depth(depth, mx, my, object_ids=ids[:, :4])


def test_disparity_range_rule():
    truth = np.array([[np.nan, 3.0, 70.0]])
    assert disparity_range_from_truth(truth) == (0, 80)       # 71 values -> 80
    assert disparity_range_from_truth(np.array([[64.0]])) == (0, 80)  # 64 must be inside
    assert disparity_range_from_truth(np.array([[63.5]])) == (0, 80)
    assert disparity_range_from_truth(np.array([[62.2]])) == (0, 64)
    assert disparity_range_from_truth(truth, ndisp=270) == (0, 272)   # Middlebury ndisp
    assert disparity_range_from_truth(truth, width=64) == (0, 48)    # leaves columns to match
    with pytest.raises(InputError, match="disparity_range"):
        disparity_range_from_truth(np.array([[np.nan, 0.0]]))


# --------------------------------------------------------------------------- Middlebury harness


def _plain_truth(sample_dir, name):
    """Truth as stored, read with plain cv2 (independent of uwrange.bench.datasets)."""
    if name == "Cones":
        raw = cv2.imread(str(sample_dir / "Cones_LEFT_GT.tif"), cv2.IMREAD_UNCHANGED)
    else:
        raw = cv2.imread(str(sample_dir / name / "true_disp.png"), cv2.IMREAD_GRAYSCALE)
    return np.where(raw > 0, raw.astype(np.float64), np.nan)


@pytest.mark.parametrize("folder", ["middlebury2006", "middlebury2003-cones"])
def test_bench_sgbm_equals_direct_opencv_on_middlebury(folder):
    root = require(SHARED_DATA / folder)
    report = evaluate_dataset(root)
    assert report.layout in ("middlebury2006", "middlebury2003")
    for row in report.samples:
        truth = _plain_truth(root, row.name)
        images = [cv2.imread(str(p)) for p in (
            (root / "Cones_LEFT.tif", root / "Cones_RIGHT.tif") if row.name == "Cones"
            else (root / row.name / "left.png", root / row.name / "right.png"))]
        m = row.matcher
        assert (m.mode, m.block_size, m.min_disparity, m.lr_check) == ("sgbm3way", 5, 0, False)
        # range = max truth disparity rounded up to 16 (70 -> 80 for Aloe)
        assert m.num_disparities == 16 * int(np.ceil((np.ceil(np.nanmax(truth)) + 1) / 16))
        direct = direct_opencv_sgbm(*images, num_disparities=m.num_disparities)
        ok = np.isfinite(direct) & np.isfinite(truth)
        err = np.abs(direct[ok] - truth[ok])
        got = row.disparity["all"]
        # The harness adds no error: same pixels, same numbers, to float rounding.
        assert got.n_valid == ok.sum()
        assert got.median_abs_error_px == pytest.approx(np.median(err), abs=1e-12)
        assert got.bad_2px == pytest.approx(np.mean(err > 2.0), abs=1e-12)
        # docs/costs.md §8: plain SGBM on these pairs, median 0.12-0.44 px, bad-2 5-9 %;
        # measured 0.125-0.375 px and 3.9-5.0 %.
        assert 0.1 <= got.median_abs_error_px <= 0.45 and 0.03 < got.bad_2px < 0.09
    for check in harness_check(root):
        assert check.max_abs_difference_px == 0.0 and check.same_valid_pixels
        assert check.bench_median_px == check.direct_median_px
        assert check.bench_bad_2px == pytest.approx(check.direct_bad_2px, abs=1e-12)


def test_report_means_json_table_and_progress():
    root = require(SHARED_DATA / "middlebury2006")
    calls = []
    report = evaluate_dataset(root, progress=lambda k, n, name: calls.append((k, n, name)))
    assert calls == [(1, 3, "Aloe"), (2, 3, "Baby"), (3, 3, "Bowling")]
    mean = report.mean_disparity("all")
    epes = [s.disparity["all"].epe_px for s in report.samples]
    assert mean["epe_px"] == pytest.approx(np.mean(epes), rel=1e-12)
    assert mean["n_valid"] == sum(s.disparity["all"].n_valid for s in report.samples)
    assert report.mean_disparity("target") == {} and report.mean_depth("all") == {}
    data = json.loads(json.dumps(report.to_dict(), allow_nan=False))  # NaN became null
    assert [s["name"] for s in data["samples"]] == ["Aloe", "Baby", "Bowling"]
    assert data["samples"][0]["depth"] == {} and set(data["mean"]) == {"all"}
    table = report.format_table()
    assert "Bowling" in table and "mean" in table
    aloe = report.samples[0].disparity["all"]
    assert f"{100 * aloe.bad_2px:6.2f}" in table.splitlines()[3]


def test_middlebury2014_layout_gets_depth_metrics(tmp_path):
    """A Middlebury 2014 folder made from Cones with a calib.txt: depth errors follow from
    Z = f B / (d + doffs) on both sides, so AbsRel = mean(|d_est - d*| / (d_est + doffs))."""
    cones = require(SHARED_DATA / "middlebury2003-cones")
    folder = tmp_path / "Cones-2014"
    folder.mkdir()
    left = cv2.imread(str(cones / "Cones_LEFT.tif"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(cones / "Cones_RIGHT.tif"), cv2.IMREAD_GRAYSCALE)
    cv2.imwrite(str(folder / "im0.png"), left)
    cv2.imwrite(str(folder / "im1.png"), right)
    truth = _plain_truth(cones, "Cones").astype(np.float32)
    write_pfm(folder / "disp0GT.pfm", truth)
    (folder / "calib.txt").write_text(
        "cam0=[700 0 225; 0 700 187; 0 0 1]\ncam1=[700 0 235; 0 700 187; 0 0 1]\n"
        "doffs=10\nbaseline=160\nwidth=450\nheight=375\nndisp=70\n")
    (row,) = evaluate_dataset(folder).samples
    assert row.matcher.num_disparities == 80  # ndisp 70 rounded up to 16
    direct = direct_opencv_sgbm(left, right, num_disparities=80).astype(np.float64)
    ok = np.isfinite(direct) & np.isfinite(truth) & (direct + 10 > 0)
    abs_rel = np.mean(np.abs(direct[ok] - truth[ok]) / (direct[ok] + 10))
    depth = row.depth["all"]
    assert depth.n_valid == ok.sum()
    assert depth.abs_rel == pytest.approx(abs_rel, rel=1e-9)
    z_true = 700 * 0.160 / (truth[ok].astype(np.float64) + 10)  # float32 sum loses 1e-7
    z_est = 700 * 0.160 / (direct[ok] + 10)
    assert depth.mae_m == pytest.approx(np.mean(np.abs(z_est - z_true)), rel=1e-9)


# --------------------------------------------------------------------------- rendered layout


@pytest.fixture(scope="module")
def small_scene(tmp_path_factory):
    """A 320x240 water pipe scene at 0.8 m, rendered with its truth (about 1 s)."""
    root = tmp_path_factory.mktemp("bench_scene")
    rig = default_rig(SIZE, medium_index=1.34)
    write_scene(root / "water_0.80", rig, PipeSceneSpec(0.8, "clear", seed=4), supersample=1)
    return root, rig


def test_rendered_scene_end_to_end(small_scene, tmp_path):
    root, rig = small_scene
    report = evaluate_dataset(root)
    (row,) = report.samples
    assert report.layout == "rendered" and set(row.disparity) == {"all", "target"}
    assert set(row.timing_ms) >= {"rectify", "truth", "match", "score", "total"}
    target = row.disparity["target"]
    # At 320x240 (f_v = 306 px) the pipe at 0.8 m has d ~ 23 px; the truth is exact to the
    # caustic gap (<= 0.1 px here), so what is measured is SGBM's own error on a textured pipe.
    assert row.model_gap_px["target"]["max"] < 0.1
    assert target.density > 0.8 and target.median_abs_error_px < 0.3 and target.bad_2px < 0.05
    depth = row.depth["target"]
    # Median-like accuracy of a 23 px disparity: 0.1 px is 0.4 % of depth.
    assert depth.abs_rel < 0.01 and depth.n_valid == target.n_valid
    # Rectifying with the same calibration read from a file gives the same numbers.
    path = write_calibration(truth_water_calibration(rig), tmp_path / "calib.yaml")
    again = evaluate_dataset(root, calibration=path).samples[0]
    assert again.disparity["target"] == target
    assert "calibration" in again.truth


@pytest.mark.slow
def test_bundled_water_scene_truth_and_accuracy():
    """One bundled 1280x960 scene (about 30 s on a loaded 2-core machine)."""
    scene = require(CALIB_DATA / "scenes" / "water_0.80")
    (row,) = evaluate_dataset(scene).samples
    # Port d = 5 mm, t = 8 mm: the radial model's viewpoint error on the pipe at the image
    # centre is a few hundredths of a px (measured max 0.059 px; flat wall at 0.9 m: 0.33 px
    # in the corners).
    assert row.model_gap_px["target"]["max"] < 0.2
    assert row.disparity["target"].density > 0.95  # measured 1.00
    # d ~ 92 px on the pipe; measured median |error| 0.11 px, AbsRel 0.14 %.
    assert row.disparity["target"].median_abs_error_px < 0.25
    assert row.depth["target"].abs_rel < 0.005


# --------------------------------------------------------------------------- bad input


def test_bad_dataset_folders_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match="no such folder"):
        evaluate_dataset(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="layouts"):
        evaluate_dataset(tmp_path / "empty")
    scene = tmp_path / "mb"
    scene.mkdir()
    cv2.imwrite(str(scene / "im0.png"), np.zeros((8, 8), np.uint8))
    with pytest.raises(DatasetError, match=r"im1\.png"):
        evaluate_dataset(scene)
    rendered = tmp_path / "r"
    rendered.mkdir()
    (rendered / "truth.json").write_text("{}")
    with pytest.raises(DatasetError, match=r"left\.png"):
        evaluate_dataset(rendered)


def test_bad_options_and_truth(small_scene, tmp_path):
    root, rig = small_scene
    cones = SHARED_DATA / "middlebury2003-cones"
    if cones.exists():
        with pytest.raises(InputError, match="already rectified"):
            evaluate_dataset(cones, calibration=truth_water_calibration(rig))
    with pytest.raises(InputError, match="prerectified dataset"):
        harness_check(root)
    with pytest.raises(InputError, match="lr_check"):
        harness_check(root, matcher=MatcherConfig())
    # a Middlebury folder without disp0GT.pfm has nothing to score
    folder = tmp_path / "nogt"
    folder.mkdir()
    for name in ("im0.png", "im1.png"):
        cv2.imwrite(str(folder / name), np.zeros((20, 120), np.uint8))
    (folder / "calib.txt").write_text("cam0=[100 0 60; 0 100 10; 0 0 1]\ncam1=[100 0 60; "
                                      "0 100 10; 0 0 1]\ndoffs=0\nbaseline=100\nwidth=120\n"
                                      "height=20\n")
    with pytest.raises(InputError, match="truth disparity"):
        evaluate_dataset(folder)
    # the rig record of truth.json
    truth = json.loads((root / "water_0.80" / "truth.json").read_text())
    assert rig_from_truth(truth).to_dict() == rig.to_dict()
    del truth["rig"]["T"]
    with pytest.raises(DatasetError, match="rig record"):
        rig_from_truth(truth, source="x/truth.json")
    # truth conversion needs remap tables and the calibrated size
    calib = truth_calibration(rig)
    rect = build_rectification(calib)
    with pytest.raises(InputError, match="calibrated size"):
        rectified_truth(np.ones((10, 10)), rig, calib, rect)
    pre = calib.replace(prerectified=True)
    with pytest.raises(InputError, match="prerectified"):
        rectified_truth(np.ones((240, 320)), rig, pre, build_rectification(pre))


def test_read_truth_is_the_one_reader(tmp_path):
    record = {"medium": "water", "target": {"median_depth_m": 0.8, "nominal_distance_m": 0.75}}
    (tmp_path / "truth.json").write_text(json.dumps(record))
    # A folder or the file itself; the dataset loader and the bench read the same record.
    assert read_truth(tmp_path) == read_truth(tmp_path / "truth.json") == record
    assert read_truth(tmp_path, require=("medium", "target.median_depth_m")) == record
    with pytest.raises(DatasetError, match=r"key 'target\.depth_m' in .*truth\.json.*'depth_m'"):
        read_truth(tmp_path, require=("target.depth_m",))
    with pytest.raises(DatasetError, match=r"key 'medium\.x'"):
        read_truth(tmp_path, require=("medium.x",))
    (tmp_path / "truth.json").write_text("[1, 2]")
    with pytest.raises(DatasetError, match="JSON object .* got a list"):
        read_truth(tmp_path)
    (tmp_path / "truth.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"expected JSON in .*truth\.json"):
        read_truth(tmp_path)
    with pytest.raises(DatasetError, match=r"truth\.json at .*missing.*no such file"):
        read_truth(tmp_path / "missing")


def test_direct_opencv_sgbm_checks_its_input():
    img = np.zeros((20, 100), np.uint8)
    with pytest.raises(InputError, match="mode"):
        direct_opencv_sgbm(img, img, num_disparities=16, mode="bm")
    with pytest.raises(InputError, match="multiple of 16"):
        direct_opencv_sgbm(img, img, num_disparities=20)
    with pytest.raises(InputError, match="uint8"):
        direct_opencv_sgbm(img.astype(np.float32), img, num_disparities=16)
    with pytest.raises(InputError, match="one shape"):
        direct_opencv_sgbm(img, img[:, :90], num_disparities=16)
