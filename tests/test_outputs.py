"""Tests of uwrange.io.formats: every writer's file is read back and checked."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange import __version__
from uwrange.bench.datasets import read_depth_png
from uwrange.errors import ImageError, InputError
from uwrange.io.atomic import atomic_folder, atomic_path, atomic_write
from uwrange.io.formats import (
    provenance,
    to_jsonable,
    write_depth_npy,
    write_depth_png_mm,
    write_json,
    write_mask_png,
    write_ply,
)
from uwrange.viz.colormap import (
    colorize,
    render_colormap,
    write_depth_colormap,
    write_disparity_colormap,
)
from uwrange.viz.overlay import draw_overlay, label_font, write_overlay

TURBO_LUT = cv2.applyColorMap(np.arange(256, dtype=np.uint8).reshape(1, -1), cv2.COLORMAP_TURBO)[0]


def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(".tmp"))


# --------------------------------------------------------------------------- atomic + JSON


def test_atomic_write_leaves_nothing_on_error_and_keeps_old_file(tmp_path):
    target = tmp_path / "result.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as handle:
            handle.write(b"half")
            raise RuntimeError("failure while writing")
    assert target.read_text() == "old"
    assert _leftovers(tmp_path) == []


def test_atomic_write_creates_parents_and_normal_permissions(tmp_path):
    target = tmp_path / "a" / "b" / "x.bin"
    with atomic_write(target) as handle:
        handle.write(b"abc")
    assert target.read_bytes() == b"abc"
    umask = os.umask(0)
    os.umask(umask)
    assert target.stat().st_mode & 0o777 == 0o666 & ~umask  # not mkstemp's private 0o600


def test_atomic_write_unwritable_path_raises_input_error(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="writable output path"):
        write_json(tmp_path / "file" / "result.json", {})  # a file where a folder must be


def test_write_json_nan_is_null_and_numpy_converted(tmp_path):
    @dataclass
    class Target:
        depth_m: float
        bbox: tuple

    obj = {
        "targets": [Target(np.float32(1.5), (np.int64(3), 4, 5, 6))],
        "nan": float("nan"),
        "inf": np.float64(np.inf),
        "array": np.array([[1.0, np.nan], [2.0, 3.0]]),
        "flag": np.bool_(True),
        "path": Path("/tmp/x.png"),
        np.int32(7): "int key",
    }
    path = write_json(tmp_path / "result.json", obj)
    text = path.read_text()
    data = json.loads(text)
    assert data["nan"] is None and data["inf"] is None
    assert "NaN" not in text and "Infinity" not in text
    assert data["targets"] == [{"depth_m": 1.5, "bbox": [3, 4, 5, 6]}]
    assert data["array"] == [[1.0, None], [2.0, 3.0]]
    assert data["flag"] is True and data["path"] == "/tmp/x.png" and data["7"] == "int key"


def test_write_json_unsupported_value_raises_and_writes_nothing(tmp_path):
    with pytest.raises(InputError, match=r"got set at \$\.targets\[1\]"):
        write_json(tmp_path / "r.json", {"targets": [1, {2, 3}]})
    assert list(tmp_path.iterdir()) == []


def test_provenance_record():
    record = provenance(extra={"calibration": "water.yaml"})
    assert record["software"] == "uwrange" and record["version"] == __version__
    assert record["format_version"] == 1 and record["calibration"] == "water.yaml"
    assert record["created_utc"].endswith("+00:00")
    assert to_jsonable(record) == record


# --------------------------------------------------------------------------- depth files


def test_depth_png_mm_round_trip_to_1mm(tmp_path):
    rng = np.random.default_rng(2)
    depth = rng.uniform(0.2, 30.0, size=(40, 50))
    depth[0, :5] = [np.nan, np.inf, 0.0, -1.0, 70.0]  # invalid, invalid, invalid, invalid, >65.535 m
    n_out = write_depth_png_mm(tmp_path / "depth_mm.png", depth)
    assert n_out == 1  # only the 70 m pixel was finite, positive and unrepresentable
    raw = cv2.imread(str(tmp_path / "depth_mm.png"), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and raw.shape == (40, 50)
    assert list(raw[0, :5]) == [0, 0, 0, 0, 0]
    back = read_depth_png(tmp_path / "depth_mm.png", metres_per_unit=1e-3)
    ok = np.isfinite(back)
    assert ok.sum() == 40 * 50 - 5
    # rounding to whole mm: |error| <= 0.5 mm (+ float32 rounding of ~30 m, ~2e-6 m)
    assert np.max(np.abs(back[ok] - depth[ok])) <= 0.5e-3 + 4e-6


def test_depth_npy_float32_metres(tmp_path):
    depth = np.array([[1.25, np.nan], [-2.0, np.inf]])
    write_depth_npy(tmp_path / "depth_m.npy", depth)
    back = np.load(tmp_path / "depth_m.npy")
    assert back.dtype == np.float32 and back[0, 0] == 1.25
    assert np.isnan(back[0, 1]) and np.isnan(back[1, 0]) and np.isnan(back[1, 1])


def test_depth_writers_reject_bad_shapes(tmp_path):
    with pytest.raises(InputError, match=r"numeric \(H, W\) array"):
        write_depth_png_mm(tmp_path / "d.png", np.zeros((2, 2, 2)))
    with pytest.raises(InputError, match=r"numeric \(H, W\) array"):
        write_depth_npy(tmp_path / "d.npy", np.zeros(4))
    assert _leftovers(tmp_path) == []


# --------------------------------------------------------------------------- colour maps


def test_colorize_ends_nan_black_and_reverse():
    values = np.array([[0.0, 5.0, 10.0, np.nan]])
    bgr, lo, hi = colorize(values)
    assert (lo, hi) == (0.0, 10.0)
    np.testing.assert_array_equal(bgr[0, 0], TURBO_LUT[0])
    np.testing.assert_array_equal(bgr[0, 1], TURBO_LUT[128])  # round(127.5) = 128 (half to even)
    np.testing.assert_array_equal(bgr[0, 2], TURBO_LUT[255])
    np.testing.assert_array_equal(bgr[0, 3], [0, 0, 0])
    assert TURBO_LUT.sum(axis=1).min() > 0  # so black can only mean "invalid"
    rev, _, _ = colorize(values, vmin=0, vmax=20, reverse=True)
    np.testing.assert_array_equal(rev[0, 2], TURBO_LUT[255 - 128])  # 10 of 0..20 is mid


def test_colorize_bad_range_and_constant_map():
    with pytest.raises(InputError, match="finite vmin <= vmax"):
        colorize(np.zeros((2, 2)), vmin=3, vmax=1)
    _, lo, hi = colorize(np.full((2, 2), 4.0))
    assert (lo, hi) == (3.5, 4.5)
    _, lo, hi = colorize(np.full((2, 2), np.nan))  # nothing valid: default range, all black
    assert (lo, hi) == (0.0, 1.0)


def test_render_colormap_layout_and_colour_bar():
    values = np.tile(np.linspace(1.0, 3.0, 64), (48, 1))
    values[10:20, 10:20] = np.nan
    out = render_colormap(values, quantity="depth Z", units="m")
    mapped, _, _ = colorize(values)
    assert out.shape[0] > 48 and out.shape[1] > 64
    np.testing.assert_array_equal(out[-48:, :64], mapped)  # the map is the bottom-left block
    bar_region = out[-48:, 64:].reshape(-1, 3)
    top, bottom = out[-48:-46, 64:].reshape(-1, 3), out[-2:, 64:].reshape(-1, 3)
    # the colour bar runs from vmax (top) to vmin (bottom)
    assert (top == TURBO_LUT[255]).all(axis=1).any()
    assert (bottom == TURBO_LUT[0]).all(axis=1).any()
    assert bar_region.shape[0] > 0


def test_write_colormaps_read_back(tmp_path):
    disparity = np.tile(np.linspace(10, 60, 80, dtype=np.float32), (60, 1))
    disparity[:, :5] = np.nan
    write_disparity_colormap(tmp_path / "disparity.png", disparity)
    img = cv2.imread(str(tmp_path / "disparity.png"))
    assert img.shape[2] == 3
    np.testing.assert_array_equal(img[-60:, :5], 0)  # NaN is black
    np.testing.assert_array_equal(img[-1, 79], TURBO_LUT[255])  # largest disparity: red end
    depth = 100.0 / disparity  # near (large d) should be the same red end
    write_depth_colormap(tmp_path / "depth.png", depth)
    img = cv2.imread(str(tmp_path / "depth.png"))
    np.testing.assert_array_equal(img[-1, 79], TURBO_LUT[255])
    assert _leftovers(tmp_path) == []


def test_depth_colormap_dims_what_is_outside_the_target(tmp_path):
    """With ``focus`` the colour range is the target's, and the window's background is drawn
    at a quarter of its brightness (the target's own pixels are as without it)."""
    depth = np.tile(np.linspace(0.5, 3.0, 80, dtype=np.float32), (60, 1))
    focus = np.zeros(depth.shape, bool)
    focus[:, 20:40] = True
    write_depth_colormap(tmp_path / "plain.png", depth, vmin=float(depth[0, 20]),
                         vmax=float(depth[0, 39]))
    write_depth_colormap(tmp_path / "focus.png", depth, focus=focus)
    plain = cv2.imread(str(tmp_path / "plain.png"))[-60:, :80].astype(int)
    dimmed = cv2.imread(str(tmp_path / "focus.png"))[-60:, :80].astype(int)
    np.testing.assert_array_equal(dimmed[focus], plain[focus])
    np.testing.assert_array_equal(dimmed[~focus], plain[~focus] // 4)
    with pytest.raises(InputError, match="focus mask of shape"):
        write_depth_colormap(tmp_path / "bad.png", depth, focus=focus[:, :10])
    assert not (tmp_path / "bad.png").exists()


def test_mask_png_values(tmp_path):
    mask = np.zeros((5, 6), bool)
    mask[1:3, 2:5] = True
    write_mask_png(tmp_path / "mask.png", mask)
    back = cv2.imread(str(tmp_path / "mask.png"), cv2.IMREAD_UNCHANGED)
    assert back.dtype == np.uint8 and set(np.unique(back)) == {0, 255}
    np.testing.assert_array_equal(back == 255, mask)
    with pytest.raises(InputError, match=r"\(H, W\) mask"):
        write_mask_png(tmp_path / "m.png", np.zeros((2, 2, 3)))


# --------------------------------------------------------------------------- PLY


def _parse_ply(path: Path):
    """Minimal PLY reader for the two formats write_ply produces (header + vertex table)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    count = int(next(line.split()[2] for line in header if line.startswith("element vertex")))
    props = [line.split()[1:] for line in header if line.startswith("property")]
    dtype = [(name, "<f4" if kind == "float" else "u1") for kind, name in props]
    if "format binary_little_endian 1.0" in header:
        data = np.frombuffer(raw[end:], dtype=dtype, count=count)
        assert len(raw) - end == count * np.dtype(dtype).itemsize  # nothing trailing
    else:
        rows = np.loadtxt(raw[end:].decode().splitlines(), ndmin=2) if count else np.zeros((0, len(dtype)))
        data = np.zeros(count, dtype=dtype)
        for i, (name, _) in enumerate(dtype):
            data[name] = rows[:, i]
    return header, data


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip_with_colours(tmp_path, binary):
    points = np.array([[0.1, -0.2, 1.5], [np.nan, 0, 1], [0.3, 0.4, 2.25], [1, 2, np.inf]])
    colours = np.array([[10, 20, 30], [0, 0, 0], [200, 100, 50], [1, 1, 1]], np.uint8)  # BGR
    n = write_ply(tmp_path / "t.ply", points, colors_bgr=colours, binary=binary,
                  comments=["calibration: water.yaml"])
    assert n == 2  # the NaN and inf rows are skipped
    header, data = _parse_ply(tmp_path / "t.ply")
    assert data.size == 2
    assert "comment calibration: water.yaml" in header
    assert any(line.startswith(f"comment made by uwrange {__version__}") for line in header)
    assert any("units: metres" in line for line in header)
    # float32 storage (binary) / 6 significant digits (ASCII): 1e-6 relative
    np.testing.assert_allclose(np.c_[data["x"], data["y"], data["z"]], points[[0, 2]], rtol=1e-6)
    assert list(data["red"]) == [30, 50] and list(data["blue"]) == [10, 200]  # BGR -> RGB


def test_ply_ascii_parses_with_opencv(tmp_path):
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, size=(20, 30, 3)).astype(np.float32)  # an (H, W, 3) cloud
    n = write_ply(tmp_path / "cloud.ply", points, binary=False)
    assert n == 600
    # an independent PLY reader (OpenCV contrib's surface_matching module)
    loaded = cv2.ppf_match_3d.loadPLYSimple(str(tmp_path / "cloud.ply"), 0)
    assert loaded.shape == (600, 3)
    np.testing.assert_allclose(loaded, points.reshape(-1, 3), rtol=1e-5, atol=1e-6)


def test_ply_bad_input(tmp_path):
    with pytest.raises(InputError, match=r"shape \(N, 3\)"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 2)))
    with pytest.raises(InputError, match="colors_bgr as uint8"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 3)), colors_bgr=np.zeros((4, 3)))
    with pytest.raises(InputError, match="one-line PLY comments"):
        write_ply(tmp_path / "a.ply", np.zeros((4, 3)), comments=["a\nb"])
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- overlay


def test_label_font_legible_at_1280x960():
    scale, thickness = label_font(960)
    (w, h), _ = cv2.getTextSize("1.234 m", cv2.FONT_HERSHEY_SIMPLEX, scale, thickness)
    # >= 20 px tall capitals (about 2 % of the height) with a 2 px stroke read easily
    assert h >= 20 and thickness >= 2


def test_overlay_contours_and_label(tmp_path):
    image = np.full((960, 1280), 90, np.uint8)
    mask_a = np.zeros((960, 1280), bool)
    mask_a[400:600, 500:800] = True
    mask_b = np.zeros((960, 1280), bool)
    mask_b[0:50, 1200:1280] = True  # at the image corner: label must stay inside
    out = draw_overlay(image, [mask_a, mask_b], ["Z 1.234 m", "Z 2.500 m"], title="calib water.yaml")
    assert out.shape == (960, 1280, 3) and image[0, 0] == 90  # input untouched
    yellow, cyan = (0, 255, 255), (255, 255, 0)
    # contour of target 0 on its boundary; interior untouched
    assert tuple(out[500, 500]) == yellow and tuple(out[500, 650]) == (90, 90, 90)
    # label box of target 0 above the box top (y < 400), starting at x = 500, in yellow
    box = np.all(out[:400, 500:800] == yellow, axis=2)
    rows = np.nonzero(box.any(axis=1))[0]
    assert rows.size >= 25 and rows.max() < 400  # a box at least 25 px tall
    # black text inside the box
    assert np.all(out[rows.min():rows.max() + 1, 500:800] == 0, axis=2).any()
    # target 1's label box fits in the image and is cyan
    assert np.all(out[:, 1100:] == cyan, axis=2).sum() > 500
    write_overlay(tmp_path / "overlay.png", image, [mask_a], ["Z 1.234 m"])
    assert cv2.imread(str(tmp_path / "overlay.png")).shape == (960, 1280, 3)


def test_overlay_bad_input():
    image = np.zeros((10, 10, 3), np.uint8)
    with pytest.raises(InputError, match="one label per mask"):
        draw_overlay(image, [np.ones((10, 10))], [])
    with pytest.raises(InputError, match=r"mask 0 of shape \(10, 10\)"):
        draw_overlay(image, [np.ones((5, 10))], ["a"])
    with pytest.raises(InputError, match="uint8"):
        draw_overlay(image.astype(np.float32), [], [])


def test_atomic_write_failure_at_rename_cleans_up(tmp_path):
    (tmp_path / "result.json").mkdir()  # a folder where the file must go: os.replace fails
    with pytest.raises(InputError, match="expected to write"):
        write_json(tmp_path / "result.json", {"a": 1})
    assert _leftovers(tmp_path) == []


@pytest.mark.parametrize(
    "image, match",
    [
        (np.zeros((4, 4, 2), np.uint8), r"\(H, W\) or \(H, W, 1\|3\|4\)"),
        (np.zeros((4, 4), np.float32), "uint8 or uint16"),
        (np.zeros((0, 4), np.uint8), "non-empty"),
    ],
)
def test_write_png_bad_image(tmp_path, image, match):
    from uwrange.io.formats import write_png

    with pytest.raises(InputError, match=match):
        write_png(tmp_path / "x.png", image)
    assert list(tmp_path.iterdir()) == []


# --------------------------------------------------------------------------- atomic_path, atomic_folder


def _hidden(folder: Path) -> list[str]:
    """Temporary siblings of the atomic writers (``.<name>.<random>.tmp...`` / ``.old``)."""
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def test_atomic_path_keeps_suffix_for_opencv_and_renames(tmp_path):
    target = tmp_path / "sub" / "img.png"
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp.suffix == ".png" and tmp.name.startswith(".img.png.")
        assert not tmp.exists()  # not created in advance
        assert cv2.imwrite(str(tmp), np.full((3, 4), 9, np.uint8))
    assert np.array_equal(cv2.imread(str(target), cv2.IMREAD_UNCHANGED), np.full((3, 4), 9, np.uint8))
    assert target.stat().st_mode & 0o777 == 0o666 & ~_umask()
    assert _hidden(target.parent) == []


def test_atomic_path_failure_keeps_old_file_and_removes_temp(tmp_path):
    target = tmp_path / "d.npy"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            np.save(tmp, np.zeros(3))
            raise RuntimeError("failure after writing")
    assert target.read_bytes() == b"old" and _hidden(tmp_path) == []


def test_atomic_path_writer_that_wrote_nothing_is_an_error(tmp_path):
    target = tmp_path / "x.png"
    target.write_bytes(b"old")
    with pytest.raises(InputError, match=r"expected the writer to create .*x\.png"):
        with atomic_path(target):
            pass  # e.g. cv2.imwrite returned False and the caller did not check
    assert target.read_bytes() == b"old" and _hidden(tmp_path) == []


def test_atomic_path_rename_failure_and_unwritable_parent(tmp_path):
    (tmp_path / "c.yaml").mkdir()  # a folder where the file must go: os.replace fails
    with pytest.raises(InputError, match="expected to write"):
        with atomic_path(tmp_path / "c.yaml") as tmp:
            tmp.write_text("x")
    assert _hidden(tmp_path) == []
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="writable output folder"):
        with atomic_path(tmp_path / "file" / "c.yaml"):
            pass


def test_atomic_writers_pass_uwrange_errors_through(tmp_path):
    # An ImageError is also an OSError: it must not be re-worded as a write failure.
    for manager in (atomic_write, atomic_path, atomic_folder):
        with pytest.raises(ImageError, match="^inner$"):
            with manager(tmp_path / "out"):
                raise ImageError("inner")
    assert list(tmp_path.iterdir()) == []


def test_atomic_folder_appears_whole(tmp_path):
    target = tmp_path / "parent" / "set"
    with atomic_folder(target) as tmp:
        assert tmp.parent == target.parent and tmp.is_dir() and not target.exists()
        assert tmp.stat().st_mode & 0o777 == 0o777 & ~_umask()  # not mkdtemp's 0o700
        (tmp / "a.txt").write_text("a")
    assert [p.name for p in target.iterdir()] == ["a.txt"]
    assert _hidden(target.parent) == []


def test_atomic_folder_refuses_non_empty_unless_replace(tmp_path):
    target = tmp_path / "set"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(InputError, match="empty or new folder"):
        with atomic_folder(target):
            raise AssertionError("the block must not run")
    with atomic_folder(target, replace=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in target.iterdir()] == ["new.txt"]
    assert _hidden(tmp_path) == []
    (tmp_path / "empty").mkdir()  # an empty folder is replaced without being told
    with atomic_folder(tmp_path / "empty") as tmp:
        (tmp / "b").write_text("b")
    assert (tmp_path / "empty" / "b").read_text() == "b"


def test_atomic_folder_failure_keeps_old_folder(tmp_path):
    target = tmp_path / "set"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_folder(target, replace=True) as tmp:
            (tmp / "half.txt").write_text("half")
            raise KeyboardInterrupt
    assert [p.name for p in target.iterdir()] == ["old.txt"] and _hidden(tmp_path) == []


def test_atomic_folder_file_in_the_way(tmp_path):
    (tmp_path / "set").write_text("x")
    with pytest.raises(InputError, match="got a file"):
        with atomic_folder(tmp_path / "set", replace=True):
            pass
    assert _hidden(tmp_path) == []


def test_calibration_written_atomically_with_normal_permissions(tmp_path):
    from uwrange.calib.file import read_calibration, write_calibration
    from uwrange.calib.model import StereoCalibration

    K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])
    P1 = np.hstack([K, np.zeros((3, 1))])
    P2 = P1.copy()
    P2[0, 3] = -400.0 * 0.1
    calib = StereoCalibration(
        K_left=K, dist_left=np.zeros(5), K_right=K, dist_right=np.zeros(5), R=np.eye(3),
        T=np.array([-0.1, 0, 0]), R1=np.eye(3), R2=np.eye(3), P1=P1, P2=P2, Q=np.eye(4),
        image_size=(320, 240), medium="air", refraction_model="none",
        rms_px={"left": 0.1, "right": 0.1, "stereo": 0.2})
    path = write_calibration(calib, tmp_path / "c.yaml")
    assert read_calibration(path).baseline_m == pytest.approx(0.1, abs=1e-12)
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()  # was mkstemp's 0o600
    assert _hidden(tmp_path) == []


def test_synth_imwrite_false_is_an_image_error(tmp_path):
    from uwrange.synth.bundle import _imwrite

    with pytest.raises(ImageError, match=r"cv2\.imencode to encode .*x\.nope, got False"):
        _imwrite(tmp_path / "x.nope", np.zeros((2, 2), np.uint8))
    with pytest.raises(InputError, match=r"expected to write .*missing.*x\.png"):
        _imwrite(tmp_path / "missing" / "x.png", np.zeros((2, 2), np.uint8))
