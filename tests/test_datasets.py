"""Tests of uwrange.bench.datasets: PFM, layout detection and readers, on tiny files and real data."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange.bench.datasets import (
    detect_layout,
    open_dataset,
    read_depth_png,
    read_kitti_disparity,
)
from uwrange.errors import DatasetError, InputError
from uwrange.io.formats import read_pfm, write_pfm

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
NAN = float("nan")


# --------------------------------------------------------------------------- PFM


def test_read_pfm_hand_made_big_and_little_endian(tmp_path):
    # 2 x 2 grey map; PFM stores the bottom row first: (3, 4) then (1, 2).
    for scale, fmt in ((1.0, ">4f"), (-1.0, "<4f")):
        path = tmp_path / f"m{scale}.pfm"
        path.write_bytes(f"Pf\n2 2\n{scale}\n".encode() + struct.pack(fmt, 3, 4, 1, 2))
        np.testing.assert_array_equal(read_pfm(path), [[1, 2], [3, 4]])
    # inf is Middlebury's "unknown" and becomes NaN; size tokens may share a line with "Pf".
    path = tmp_path / "inf.pfm"
    path.write_bytes(b"Pf 2 1 -1.0\n" + struct.pack("<2f", float("inf"), 7.5))
    out = read_pfm(path)
    assert out.dtype == np.float32 and np.isnan(out[0, 0]) and out[0, 1] == 7.5


@pytest.mark.parametrize("little_endian", [True, False])
@pytest.mark.parametrize("shape", [(3, 5), (4, 2, 3)])
def test_pfm_round_trip(tmp_path, little_endian, shape):
    rng = np.random.default_rng(1)
    image = rng.normal(size=shape).astype(np.float32)
    image[0, 1] = np.nan
    path = write_pfm(tmp_path / "x.pfm", image, little_endian=little_endian)
    assert path.read_bytes()[:2] == (b"PF" if len(shape) == 3 else b"Pf")
    np.testing.assert_array_equal(read_pfm(path), image)  # float32 in, float32 out: exact


@pytest.mark.parametrize(
    "content, match",
    [
        (b"P6\n2 2\n255\n", "PFM header"),
        (b"Pf\n2 2\n-1.0\n" + b"\x00" * 12, "16 bytes of PFM data"),
        (b"Pf\n2 2\n0\n" + b"\x00" * 16, "non-zero PFM scale"),
    ],
)
def test_read_pfm_bad_file(tmp_path, content, match):
    path = tmp_path / "bad.pfm"
    path.write_bytes(content)
    with pytest.raises(DatasetError, match=match):
        read_pfm(path)


def test_read_pfm_missing_and_write_bad_shape(tmp_path):
    with pytest.raises(DatasetError, match="nope.pfm"):
        read_pfm(tmp_path / "nope.pfm")
    with pytest.raises(InputError, match=r"\(H, W\) or \(H, W, 3\)"):
        write_pfm(tmp_path / "x.pfm", np.zeros((2, 2, 2)))


# --------------------------------------------------------------------------- tiny layouts


def _png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def _pair(h=6, w=8, seed=0):
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 255, (h, w, 3), dtype=np.uint8),
            rng.integers(0, 255, (h, w, 3), dtype=np.uint8))


CALIB_TXT = """cam0=[1000.5 0 3.5; 0 1000.5 2.5; 0 0 1]
cam1=[1000.5 0 5.0; 0 1000.5 2.5; 0 0 1]
doffs=1.5
baseline=193.001
width=8
height=6
ndisp=64
"""


def _middlebury_scene(folder: Path, calib: str = CALIB_TXT) -> np.ndarray:
    left, right = _pair()
    _png(folder / "im0.png", left)
    _png(folder / "im1.png", right)
    (folder / "calib.txt").write_text(calib)
    disparity = np.full((6, 8), 20.25, np.float32)
    disparity[0, 0] = np.nan
    write_pfm(folder / "disp0GT.pfm", disparity)
    nonocc = np.full((6, 8), 255, np.uint8)
    nonocc[1, :] = 128  # Middlebury v3: 128 = occluded
    _png(folder / "mask0nocc.png", nonocc)
    return disparity


def test_middlebury_layout(tmp_path):
    truth = _middlebury_scene(tmp_path / "Toy-perfect")
    ds = open_dataset(tmp_path / "Toy-perfect")
    assert (ds.layout, ds.names, len(ds)) == ("middlebury", ("Toy-perfect",), 1)
    s = ds[0]
    np.testing.assert_array_equal(s.disparity_gt, truth)
    assert s.left.shape == (6, 8, 3) and s.depth_gt is None
    c = s.calibration
    assert c.rectified_focal_px == 1000.5
    assert c.baseline_m == pytest.approx(0.193001, rel=1e-12)  # mm -> m
    assert c.doffs_px == 1.5 and c.prerectified
    assert s.meta["ndisp"] == 64 and s.meta["layout"] == "middlebury"
    assert s.nonoccluded_mask.sum() == 6 * 8 - 8  # row 1 occluded


def test_middlebury_collection_and_name_lookup(tmp_path):
    _middlebury_scene(tmp_path / "B")
    _middlebury_scene(tmp_path / "A")
    (tmp_path / "notes").mkdir()  # a folder without a layout is ignored
    ds = open_dataset(tmp_path)
    assert ds.names == ("A", "B")
    assert ds["B"].name == "B"
    assert [s.name for s in ds] == ["A", "B"]
    with pytest.raises(DatasetError, match="sample name in"):
        ds["C"]
    with pytest.raises(DatasetError, match="sample index in 0..1"):
        ds[5]


def test_middlebury_missing_file_named(tmp_path):
    _middlebury_scene(tmp_path)
    (tmp_path / "im1.png").unlink()
    with pytest.raises(DatasetError, match=r"im1\.png"):
        open_dataset(tmp_path)


def test_middlebury_calib_size_mismatch_and_bad_calib(tmp_path):
    _middlebury_scene(tmp_path, CALIB_TXT.replace("width=8", "width=16"))
    with pytest.raises(DatasetError, match="image size 8x6 .* got 16x6"):
        open_dataset(tmp_path)[0]
    (tmp_path / "calib.txt").write_text(CALIB_TXT.replace("doffs=1.5\n", ""))
    with pytest.raises(DatasetError, match="calib.txt"):
        open_dataset(tmp_path)[0]


def test_left_right_size_mismatch(tmp_path):
    _middlebury_scene(tmp_path)
    _png(tmp_path / "im1.png", np.zeros((6, 9, 3), np.uint8))
    with pytest.raises(DatasetError, match=r"im1\.png to have the left image's size 8x6"):
        open_dataset(tmp_path)[0]


def test_unreadable_image(tmp_path):
    _middlebury_scene(tmp_path)
    (tmp_path / "im0.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=r"im0\.png readable by OpenCV"):
        open_dataset(tmp_path)[0]


# KITTI 2015 000000 calibration (P_rect_02 / P_rect_03), from calib_cam_to_cam/000000.txt.
KITTI_CALIB = """calib_time: 09-Jan-2012 13:57:47
P_rect_02: 7.215377e+02 0.000000e+00 6.095593e+02 4.485728e+01 0.000000e+00 7.215377e+02 1.728540e+02 2.163791e-01 0.000000e+00 0.000000e+00 1.000000e+00 2.745884e-03
P_rect_03: 7.215377e+02 0.000000e+00 6.095593e+02 -3.395242e+02 0.000000e+00 7.215377e+02 1.728540e+02 2.199936e+00 0.000000e+00 0.000000e+00 1.000000e+00 2.729905e-03
"""


def _kitti(root: Path) -> None:
    for frame in ("000000_10", "000000_11", "000001_10"):
        left, right = _pair(seed=len(frame))
        _png(root / "image_2" / f"{frame}.png", left)
        _png(root / "image_3" / f"{frame}.png", right)
    for frame in ("000000_10", "000001_10"):
        raw = np.full((6, 8), 3200, np.uint16)  # 3200 / 256 = 12.5 px
        raw[2, 3] = 0  # invalid
        _png(root / "disp_occ_0" / f"{frame}.png", raw)
    (root / "calib_cam_to_cam").mkdir()
    (root / "calib_cam_to_cam" / "000000.txt").write_text(KITTI_CALIB)


def test_kitti_layout(tmp_path):
    _kitti(tmp_path / "training")
    ds = open_dataset(tmp_path / "training")
    # only frames with truth are samples (the _11 frames have none)
    assert ds.layout == "kitti" and ds.names == ("000000_10", "000001_10")
    s = ds["000000_10"]
    assert s.disparity_gt[0, 0] == 12.5 and np.isnan(s.disparity_gt[2, 3])
    # B = (P2[0,3] - P3[0,3]) / f = (44.85728 + 339.5242) / 721.5377 = 0.532726 m
    assert s.calibration.baseline_m == pytest.approx(0.532726, abs=1e-6)
    assert s.calibration.rectified_focal_px == pytest.approx(721.5377)
    assert s.calibration.doffs_px == 0.0
    assert ds["000001_10"].calibration is None  # no calib file for frame 000001
    # a folder of KITTI splits: names carry the split
    assert open_dataset(tmp_path).names == ("training/000000_10", "training/000001_10")


def test_kitti_missing_right_image_named(tmp_path):
    _kitti(tmp_path)
    (tmp_path / "image_3" / "000001_10.png").unlink()
    with pytest.raises(DatasetError, match=r"image_3/000001_10\.png"):
        open_dataset(tmp_path)


def test_kitti_bad_calib_and_bad_disparity(tmp_path):
    _kitti(tmp_path)
    (tmp_path / "calib_cam_to_cam" / "000000.txt").write_text("P_rect_02: 1 2 3\n")
    with pytest.raises(DatasetError, match="P_rect_02/P_rect_03 or P2/P3"):
        open_dataset(tmp_path)[0]
    _png(tmp_path / "disp_occ_0" / "000001_10.png", np.zeros((6, 8), np.uint8))
    with pytest.raises(DatasetError, match="uint16 KITTI disparity"):
        read_kitti_disparity(tmp_path / "disp_occ_0" / "000001_10.png")


def _rendered_scene(folder: Path, *, suffix: str = ".png") -> None:
    left, right = _pair()
    _png(folder / f"left{suffix}", left)
    _png(folder / f"right{suffix}", right)
    depth = np.zeros((6, 8), np.uint16)
    depth[2:5, 3:6] = 12345  # 12345 x 0.1 mm = 1.2345 m
    _png(folder / "depth.png", depth)
    ids = (depth > 0).astype(np.uint8) * 3
    _png(folder / "ids.png", ids)
    _png(folder / "target_mask.png", ids * 85)
    (folder / "truth.json").write_text(json.dumps({"targets": [{"id": 3, "distance_m": 1.2}]}))


def test_rendered_layout(tmp_path):
    _rendered_scene(tmp_path / "scenes" / "water_0p5m")
    _rendered_scene(tmp_path / "scenes" / "air_1m", suffix=".jpg")
    ds = open_dataset(tmp_path / "scenes")
    assert ds.layout == "rendered" and ds.names == ("air_1m", "water_0p5m")
    s = ds["water_0p5m"]
    assert s.disparity_gt is None and s.calibration is None
    # uint16 12345 * 1e-4 m, float32: exact to float32 rounding (~1e-7 m)
    assert s.depth_gt[3, 4] == pytest.approx(1.2345, abs=1e-6)
    assert np.isnan(s.depth_gt[0, 0])
    assert s.target_mask.sum() == 9 and s.target_mask.dtype == bool
    assert s.meta["object_ids"][3, 4] == 3
    assert s.meta["truth"]["targets"][0]["distance_m"] == 1.2
    assert ds["air_1m"].meta["files"]["left"].suffix == ".jpg"


def test_rendered_missing_truth_and_bad_json(tmp_path):
    _rendered_scene(tmp_path)
    (tmp_path / "truth.json").write_text("{not json")
    with pytest.raises(DatasetError, match=r"JSON in .*truth\.json"):
        open_dataset(tmp_path)[0]
    (tmp_path / "truth.json").unlink()
    with pytest.raises(DatasetError, match=r"truth\.json in the rendered layout"):
        open_dataset(tmp_path)


def test_middlebury2006_channels_must_agree(tmp_path):
    left, right = _pair()
    _png(tmp_path / "left.png", left)
    _png(tmp_path / "right.png", right)
    disp = np.zeros((6, 8, 3), np.uint8)
    disp[..., 0] = 9
    _png(tmp_path / "true_disp.png", disp)
    with pytest.raises(DatasetError, match="single-channel map"):
        open_dataset(tmp_path)[0]
    _png(tmp_path / "true_disp.png", np.full((6, 8), 9, np.uint8))
    s = open_dataset(tmp_path)[0]
    assert s.disparity_gt[0, 0] == 9.0


def test_middlebury2003_gt_must_be_float(tmp_path):
    left, right = _pair()
    _png(tmp_path / "Toy_LEFT.tif", left[..., 0])
    _png(tmp_path / "Toy_RIGHT.tif", right[..., 0])
    _png(tmp_path / "Toy_LEFT_GT.tif", np.zeros((6, 8), np.uint8))
    assert detect_layout(tmp_path) == "middlebury2003"
    with pytest.raises(DatasetError, match="float32 disparity TIFF"):
        open_dataset(tmp_path)[0]
    (tmp_path / "Toy_RIGHT.tif").unlink()
    with pytest.raises(DatasetError, match=r"Toy_RIGHT\.tif"):
        open_dataset(tmp_path)


def test_unknown_layout_missing_folder_and_mixed_layouts(tmp_path):
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(DatasetError, match="expected a dataset in one of the layouts"):
        open_dataset(tmp_path)
    with pytest.raises(DatasetError, match="no such folder"):
        open_dataset(tmp_path / "missing")
    with pytest.raises(DatasetError, match="got a file"):
        open_dataset(tmp_path / "a.txt")
    _middlebury_scene(tmp_path / "m")
    _rendered_scene(tmp_path / "r")
    with pytest.raises(DatasetError, match="one layout in the sub-folders"):
        open_dataset(tmp_path)


def test_read_depth_png_checks(tmp_path):
    _png(tmp_path / "d8.png", np.ones((2, 2), np.uint8))
    with pytest.raises(DatasetError, match="uint16 depth PNG"):
        read_depth_png(tmp_path / "d8.png", metres_per_unit=1e-3)
    with pytest.raises(InputError, match="metres_per_unit > 0"):
        read_depth_png(tmp_path / "d8.png", metres_per_unit=0)
    with pytest.raises(DatasetError, match="no such file"):
        read_depth_png(tmp_path / "none.png", metres_per_unit=1e-3)


# --------------------------------------------------------------------------- real data


def _shared(sub: str) -> Path:
    path = SHARED / sub
    if not path.is_dir():
        pytest.skip(f"shared data {path} not present")
    return path


def test_shared_middlebury_layouts_are_detected():
    ds2006 = open_dataset(_shared("middlebury2006"))
    assert ds2006.layout == "middlebury2006" and ds2006.names == ("Aloe", "Baby", "Bowling")
    s = ds2006["Aloe"]
    assert s.left.shape == (370, 427, 3) and s.disparity_gt.shape == (370, 427)
    # README: 8-bit disparity at third size, max 70 px for Aloe; 0 = unknown (about 3 %)
    assert np.nanmax(s.disparity_gt) == 70.0
    assert 0.95 < np.isfinite(s.disparity_gt).mean() < 1.0
    cones = open_dataset(_shared("middlebury2003-cones"))
    assert cones.layout == "middlebury2003" and cones.names == ("Cones",)
    c = cones[0]
    assert c.left.shape == (375, 450) and c.nonoccluded_mask.shape == (375, 450)
    # quarter-pixel steps in the truth
    finite = c.disparity_gt[np.isfinite(c.disparity_gt)]
    np.testing.assert_array_equal(finite * 4, np.round(finite * 4))


def test_shared_middlebury_truth_convention_with_plain_sgbm():
    """Plain OpenCV SGBM agrees with the truth as read, so sign, scale and row order are right.

    docs/costs.md §8: plain SGBM gives a median |error| of 0.12-0.44 px and 5-9 % of pixels off by
    more than 2 px on these pairs; measured here 0.125-0.375 px and 4.6-6.0 % (3-way, block 5).
    A wrong scale (x3 at third size), a flipped sign or a flipped row order gives a median of
    several px, so median < 0.5 px and bad-2 < 10 % are tight enough to catch them.
    """
    from uwrange.bench.metrics import disparity_metrics
    from uwrange.stereo.matching import fixed_point_to_px

    samples = list(open_dataset(_shared("middlebury2006"))) + list(
        open_dataset(_shared("middlebury2003-cones"))
    )
    for s in samples:
        grey = [im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY) for im in (s.left, s.right)]
        sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=80, blockSize=5, P1=200,
                                     P2=800, uniquenessRatio=10, speckleWindowSize=100,
                                     speckleRange=2, disp12MaxDiff=1,
                                     mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY)
        estimate = fixed_point_to_px(sgbm.compute(*grey))
        m = disparity_metrics(estimate, s.disparity_gt)
        assert m.median_abs_error_px < 0.5, (s.name, m)
        assert m.bad_2px < 0.10, (s.name, m)
        assert m.density > 0.7, (s.name, m)  # measured 0.72-0.79


# --------------------------------------------------------------------------- remaining raises


def test_read_pfm_bad_scale_token(tmp_path):
    path = tmp_path / "s.pfm"
    path.write_bytes(b"Pf\n1 1\n1.2.3\n" + b"\x00" * 4)
    with pytest.raises(DatasetError, match="number as the PFM scale"):
        read_pfm(path)


def test_middlebury_colour_pfm_and_16bit_image_rejected(tmp_path):
    _middlebury_scene(tmp_path)
    write_pfm(tmp_path / "disp0GT.pfm", np.zeros((6, 8, 3), np.float32))
    with pytest.raises(DatasetError, match="single-channel PFM"):
        open_dataset(tmp_path)[0]
    _png(tmp_path / "im0.png", np.zeros((6, 8), np.uint16))
    with pytest.raises(DatasetError, match=r"8-bit image at .*im0\.png, got uint16"):
        open_dataset(tmp_path)[0]


def test_rendered_missing_left_named(tmp_path):
    _rendered_scene(tmp_path)
    (tmp_path / "left.png").unlink()
    with pytest.raises(DatasetError, match=r"left\.png \(or \.jpg\)"):
        open_dataset(tmp_path)


def test_middlebury2006_16bit_truth_rejected(tmp_path):
    left, right = _pair()
    _png(tmp_path / "left.png", left)
    _png(tmp_path / "right.png", right)
    _png(tmp_path / "true_disp.png", np.zeros((6, 8), np.uint16))
    with pytest.raises(DatasetError, match="8-bit disparity PNG"):
        open_dataset(tmp_path)[0]


def test_kitti_no_frames_and_bad_projection_matrices(tmp_path):
    (tmp_path / "image_2").mkdir()
    (tmp_path / "image_3").mkdir()
    with pytest.raises(DatasetError, match="KITTI frames"):
        open_dataset(tmp_path)
    _kitti(tmp_path)
    calib = tmp_path / "calib_cam_to_cam" / "000000.txt"
    calib.write_text("P_rect_02: 1 2 3\nP_rect_03: 1 2 3\n")
    with pytest.raises(DatasetError, match="12 numbers in P_rect_02"):
        open_dataset(tmp_path)[0]
    # KITTI 2012 keys, with the cameras swapped: negative baseline
    calib.write_text(KITTI_CALIB.replace("P_rect_02", "P3").replace("P_rect_03", "P2"))
    with pytest.raises(DatasetError, match="positive focal length and baseline"):
        open_dataset(tmp_path)[0]
    calib.write_text(KITTI_CALIB.replace("P_rect_02", "P2").replace("P_rect_03", "P3"))
    assert open_dataset(tmp_path)[0].calibration.baseline_m == pytest.approx(0.532726, abs=1e-6)
