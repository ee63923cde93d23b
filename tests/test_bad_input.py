"""Bad input and faults as a new user meets them (issue 16): one line and an exit code, never a
traceback, never a half-written output folder, never a confident wrong number.

Exit codes (docs/errors.md): 1 ran but found nothing, 2 bad input, 3 environment fault or
internal error, 130 interrupted. Real processes are used where only a process shows the fault
(stdout on /dev/full, SIGTERM, non-UTF-8 names on a real terminal encoding).
"""

import errno
import json
import os
import re
import shutil
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from conftest import ROOT, SHARED_DATA, require

from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.foreign import read_middlebury_calib
from uwrange.cli import main
from uwrange.errors import (
    CalibrationError,
    CalibrationFileError,
    ConfigError,
    EnvironmentFault,
    ImageError,
    InputError,
    ModelError,
    os_error,
)
from uwrange.io.atomic import atomic_update
from uwrange.io.images import MAX_IMAGE_PIXELS, image_header_size, read_image
from uwrange.pipeline.config import RunConfig, load_run_config
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource
from uwrange.segment.card import ModelCard
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration

SIZE = (320, 240)
UWRANGE = [sys.executable, "-c", "import sys; from uwrange.cli import main; sys.exit(main())"]
CAFE = os.fsdecode(b"caf\xe9")  # a name with a byte that is not UTF-8 (PEP 383 surrogate)
OPENCV_SET = SHARED_DATA / "opencv-stereo-chessboard"


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 320x240 water scene (pipe at 0.7 m), its mask and the rig's true calibration."""
    root = tmp_path_factory.mktemp("bad")
    rig = default_rig(SIZE, medium_index=1.34)
    write_scene(root / "s", rig, PipeSceneSpec(0.7, "clear", seed=2), supersample=1)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    truth = json.loads((root / "s" / "truth.json").read_text())["target"]
    d = root / "s"
    return {"left": d / "left.jpg", "right": d / "right.jpg", "mask": d / "target_mask.png",
            "calib": calib, "truth_m": truth["median_depth_m"], "root": root}


def _cli(*args, **kw):
    return CliRunner().invoke(main, [str(a) for a in args], **kw)


def _one_line(res, code, pattern):
    """Exit ``code``, exactly one ``uwrange:`` line on stderr containing ``pattern``, no traceback."""
    assert res.exit_code == code, (res.exit_code, res.output)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")]
    assert len(lines) == 1 and pattern in lines[0], res.stderr
    assert "Traceback" not in res.output


def _proc(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([*UWRANGE, *map(os.fsencode, map(str, args))], capture_output=True,
                          env=env, timeout=300, **kw)


def _measure_args(scene, *extra):
    return ["measure", scene["left"], scene["right"], "--calib", scene["calib"], "--mask",
            scene["mask"], *extra]


# ------------------------------------------------------------------ 1. one boundary

def test_unexpected_exceptions_become_one_line(scene, monkeypatch):
    import uwrange.pipeline.config as config

    for exc, code, pattern in [
        (ZeroDivisionError("float division by zero"), 3,
         "internal error: ZeroDivisionError: float division by zero (run with --debug"),
        (cv2.error("OpenCV(5) x.cpp:1: error: (-215:Assertion failed)\n in 'f'"), 3,
         "internal error: error: OpenCV(5) x.cpp:1: error: (-215:Assertion failed) in 'f'"),
        (MemoryError(), 3, "out of memory"),
        (OSError(errno.ENOSPC, "No space left on device", "out/x"), 3,
         "no space left on device at out/x; free some space"),
        (OSError(errno.EROFS, "Read-only file system", "/ro/x"), 3, "read-only"),
        (KeyboardInterrupt(), 130, "interrupted"),
        (InputError("expected X, got Y"), 2, "uwrange: error: expected X, got Y"),
    ]:
        def boom(*a, _exc=exc, **k):
            raise _exc

        monkeypatch.setattr(config, "find_run_config", boom)
        _one_line(_cli(*_measure_args(scene)), code, pattern)
    res = _cli("--debug", *_measure_args(scene))
    assert res.exit_code == 2 and "Traceback" in res.stderr and "uwrange: error:" in res.stderr


def test_usage_errors_exit_2():
    _one_line(_cli("measure", "--bogus"), 2, "No such option '--bogus'")
    _one_line(_cli("nope"), 2, "No such command")


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="needs /dev/full")
def test_stdout_on_a_full_device(scene):
    for args in (["--version"], [*_measure_args(scene), "--json"], [*_measure_args(scene)]):
        with open("/dev/full", "wb") as full:
            r = subprocess.run([*UWRANGE, *map(str, args)], stdout=full, stderr=subprocess.PIPE,
                               env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
        err = r.stderr.decode()
        assert r.returncode == 3, err
        assert err.strip().splitlines()[-1] == (
            "uwrange: error: could not write to standard output (no space left on device); "
            "redirect it to a file with free space, or read all of it"), err
        assert "Traceback" not in err and "Exception ignored" not in err


def test_stdout_closed_pipe():
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    p = subprocess.Popen([*UWRANGE, "--help"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         env=env)
    p.stdout.close()  # the reader went away (| head)
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 3 and "broken pipe" in err and "Traceback" not in err


def test_os_error_mapping():
    assert isinstance(os_error(OSError(errno.ENOSPC, "No space left on device"), "writing",
                               "o/x.png"), EnvironmentFault)
    e = os_error(OSError(errno.ENOTDIR, "Not a directory"), "writing", b"caf\xe9/x")
    assert isinstance(e, InputError) and "caf" in str(e)
    assert EnvironmentFault("x").exit_code == 3


# ------------------------------------------------------------------ 2. byte-safe paths

def test_non_utf8_paths_everywhere(scene, tmp_path):
    d = tmp_path / CAFE
    d.mkdir()
    for key in ("left", "right", "mask"):
        shutil.copy(scene[key], d / scene[key].name)
    calib = write_calibration(read_calibration(scene["calib"]).replace(source=CAFE),
                              d / f"{CAFE}.yaml")
    assert read_calibration(calib).source == "caf\\udce9"  # written as an escape, no crash
    out = d / f"out{CAFE}"
    r = _proc("measure", d / "left.jpg", d / "right.jpg", "--calib", calib, "--mask",
              d / "target_mask.png", "--out", out)
    assert r.returncode == 0, r.stderr
    assert os.fsencode(calib) in r.stdout and b"target 1: depth" in r.stdout  # printed as is
    doc = json.loads((out / "result.json").read_text("utf-8"))  # valid UTF-8 JSON
    assert os.fsencode(doc["left"]) == os.fsencode(d / "left.jpg")  # bytes round-trip
    air = write_calibration(read_calibration(calib).replace(
        medium="air", calibrated_in="air", refraction_model="none", water_index=None),
        d / f"air{CAFE}.yaml")
    r = _proc("refract", air, "-o", d / f"w{CAFE}.yaml", "--water-index", "1.34")
    assert r.returncode == 0, r.stderr
    assert read_calibration(d / f"w{CAFE}.yaml").water_index == pytest.approx(1.34)


# ------------------------------------------------------------------ 3. sizes bounded before allocation

def _png_header_only(path: Path, w: int, h: int) -> None:
    def chunk(t, b):
        return struct.pack(">I", len(b)) + t + b + struct.pack(">I", zlib.crc32(t + b))

    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 0, 0,
                                                                       0, 0))
                     + chunk(b"IDAT", zlib.compress(b"\x00" * 64)) + chunk(b"IEND", b""))


def test_huge_image_headers_refused_before_decoding(tmp_path, scene):
    _png_header_only(tmp_path / "big.png", 20000, 16000)
    with pytest.raises(ImageError, match="declaring 20000x16000"):
        read_image(tmp_path / "big.png")
    _png_header_only(tmp_path / "huge.png", 100000, 100000)
    _one_line(_cli("measure", tmp_path / "huge.png", tmp_path / "huge.png", "--calib",
                   scene["calib"], "--roi", "0,0,50,50"), 2, "declaring 100000x100000")
    jpg = scene["left"].read_bytes()
    assert image_header_size(jpg) == SIZE
    bmp = cv2.imencode(".bmp", np.zeros((7, 5), np.uint8))[1].tobytes()
    assert image_header_size(bmp) == (5, 7) and 20000 * 16000 > MAX_IMAGE_PIXELS


def test_truncated_jpeg_and_folder_as_image(tmp_path, scene):
    data = scene["left"].read_bytes()
    (tmp_path / "half.jpg").write_bytes(data[:len(data) // 2])
    with pytest.raises(ImageError, match="truncated"):
        read_image(tmp_path / "half.jpg")
    _one_line(_cli("measure", tmp_path / "half.jpg", scene["right"], "--calib", scene["calib"],
                   "--roi", "0,0,50,50"), 2, "without an end-of-image marker")
    (tmp_path / "dir.png").mkdir()
    with pytest.raises(ImageError, match="is a folder, expected an image file"):
        read_image(tmp_path / "dir.png")


def test_min_distance_clamped_to_the_image(scene):
    p = Pipeline(scene["calib"], RunConfig(min_distance_m=0.0001, max_distance_m=5.0))
    m = p.matcher
    # 0.0001 m would need ~25000 disparities; half the 320 px image is the most searched
    assert m.min_disparity + m.num_disparities <= SIZE[0] // 2 and m.num_disparities % 16 == 0
    assert "more than half the 320 px wide image" in p.setup_warnings[0]
    res = _cli(*_measure_args(scene, "--min-distance", "0.0001", "--json"))
    doc = json.loads(res.stdout)
    (t,) = doc["targets"]
    assert res.exit_code == 0 and any("--min-distance" in w for w in doc["warnings"])
    assert t["reliable"] and abs(t["depth_m"] / scene["truth_m"] - 1) < 0.02


def test_model_card_bounds():
    base = yaml.safe_load((ROOT / "uwrange" / "models" / "uwrange-pipe-deeplabv3p.yaml").read_text())
    huge = json.loads(json.dumps(base))
    huge["input"]["size"] = [100000, 100000]
    with pytest.raises(ModelError, match="input.size"):
        ModelCard.from_dict(huge, source="huge.yaml")
    nan = json.loads(json.dumps(base))
    nan["input"]["normalization"]["std"] = float("nan")
    with pytest.raises(ModelError, match="finite numbers in input.normalization.std"):
        ModelCard.from_dict(nan, source="nan.yaml")


# ------------------------------------------------------------------ 4. validation where numbers enter

def _edited(src: Path, dst: Path, name: str, data: str) -> Path:
    text = src.read_text()
    pat = re.compile(rf"(\n{name}: !!opencv-matrix\n(?:   .*\n)*?   data: \[)([^\]]*)(\])")
    assert pat.search(text), name
    dst.write_text(pat.sub(lambda m: m.group(1) + data + m.group(3), text))
    return dst


@pytest.mark.parametrize("name,data,pattern", [
    ("R1", "0,0,0,0,0,0,0,0,0", "expected R1 to be a rotation"),
    ("R", "1,0.1,0,0,1,0,0,0,1", "expected R to be a rotation"),
    ("R", "-1,0,0,0,1,0,0,0,1", "det = -1"),
    ("K_left", ".nan,0,160,0,300,120,0,0,1", "expected finite numbers in K_left"),
    ("K_right", "-300,0,160,0,300,120,0,0,1", "expected positive focal lengths"),
    ("T", "0,0,0", "expected a non-zero baseline"),
])
def test_calibration_values_checked(scene, tmp_path, name, data, pattern):
    bad = _edited(scene["calib"], tmp_path / "bad.yaml", name, data)
    with pytest.raises(CalibrationFileError, match=pattern):
        read_calibration(bad)
    _one_line(_cli(*_measure_args(scene)[:3], "--calib", bad, "--roi", "0,0,50,50"), 2, pattern)


def test_calibration_file_shapes(scene, tmp_path):
    text = scene["calib"].read_text()
    (tmp_path / "size.yaml").write_text(text.replace(f"image_width: {SIZE[0]}",
                                                     "image_width: 200000"))
    with pytest.raises(CalibrationFileError, match="at most 20000 px a side"):
        read_calibration(tmp_path / "size.yaml")
    (tmp_path / "n.yaml").write_text(re.sub(r"water_index: [0-9.e+-]+", "water_index: 13.4", text))
    with pytest.raises(CalibrationFileError, match="between 1.0 and 1.6.*got 13.4"):
        read_calibration(tmp_path / "n.yaml")
    (tmp_path / "list.yaml").write_text("%YAML:1.0\n---\n- 1\n- 2\n")
    with pytest.raises(CalibrationFileError, match="mapping of keys"):
        read_calibration(tmp_path / "list.yaml")
    (tmp_path / "calib.txt").write_text(
        "cam0=[300 0 160; 0 300 120; 0 0 1]\ncam1=[300 0 160; 0 300 120; 0 0 1]\ndoffs=0\n"
        "baseline=0\nwidth=320\nheight=240\nndisp=64\n")
    with pytest.raises(CalibrationFileError, match="baseline"):
        read_middlebury_calib(tmp_path / "calib.txt")


def test_option_and_config_values(scene, tmp_path):
    _one_line(_cli(*_measure_args(scene, "--roi", "inf,1,50,50")), 2, "--roi as finite numbers")
    _one_line(_cli(*_measure_args(scene, "--point", "inf,5")), 2, "--point as finite numbers")
    _one_line(_cli(*_measure_args(scene, "--min-distance", "nan")), 2, "positive distance")
    _one_line(_cli(*_measure_args(scene, "--max-distance", "-1")), 2, "positive distance")
    _one_line(_cli("refract", scene["calib"], "-o", tmp_path / "w.yaml", "--water-index", "13.4"),
              2, "between 1.0 and 1.6")
    _one_line(_cli("calibrate", tmp_path, "--corners", "9x6", "--square", "22mm",
                   "--water-index", "13.4"), 2, "between 1.0 and 1.6")
    _one_line(_cli("calibrate", tmp_path, "--corners", "9x6", "--square", "1e-300mm"), 2,
              "square size in [0.0001")
    (tmp_path / "run.yaml").write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="mapping at the top"):
        load_run_config(tmp_path / "run.yaml")
    _one_line(_cli(*_measure_args(scene, "--config", tmp_path / "run.yaml")), 2, "mapping")


def test_model_class_axis_checked_at_run_time(tmp_path):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    from uwrange.segment.onnx import Segmenter

    # A graph whose class axis is dynamic: its 3 channels come out as 3 "classes" at run time.
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, "C", 24, 32])
    y = helper.make_tensor_value_info("logits", TensorProto.FLOAT, [1, "C", 24, 32])
    graph = helper.make_graph([helper.make_node("Identity", ["image"], ["logits"])], "g", [x], [y])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "m.onnx"))
    card = {"format": "uwrange-model-card", "format_version": 1, "model": "m.onnx",
            "input": {"name": "image", "size": [32, 24], "layout": "NCHW", "color_order": "rgb",
                      "dtype": "float32", "normalization": {"mean": 0.0, "std": 1.0}},
            "output": {"kind": "logits", "name": "logits"}, "classes": ["background", "target"]}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(card))
    seg = Segmenter(tmp_path / "m.onnx", tmp_path / "m.yaml")
    with pytest.raises(ModelError, match="expected logits with 2 classes.*shape \\(1, 3, 24, 32\\)"):
        seg.segment(np.zeros((24, 32, 3), np.uint8))


# ------------------------------------------------------------------ 5. atomic output folders

@pytest.mark.parametrize("args", [
    ["measure", "L", "R", "--out", "{f}/sub"],
    ["calibrate", "D", "--corners", "9x6", "--square", "22mm", "-o", "{f}/c.yaml"],
    ["calibrate", "D", "--corners", "9x6", "--square", "22mm", "--report-dir", "{f}/r"],
    ["refract", "C", "-o", "{f}/w.yaml", "--water-index", "1.34"],
    ["export", "C", "--to", "json", "-o", "{f}/e"],
    ["synth", "scene", "{f}/s", "--distance", "1"],
    ["synth", "calib", "{f}/c"],
    ["bench", "D", "--out", "{f}/b"],
    ["segment", "L", "--out", "{f}/g"],
    ["train", "L", "L", "-o", "{f}/m.onnx"],
])
def test_outputs_below_a_file_refused_before_work(scene, tmp_path, args):
    f = tmp_path / "a_file"
    f.write_text("x")
    subst = {"L": scene["left"], "R": scene["right"], "C": scene["calib"], "D": tmp_path,
             "{f}": f}
    argv = [str(subst.get(a, a)).replace("{f}", str(f)) for a in args]
    res = _cli(*argv)
    _one_line(res, 2, "below the file")


def test_measure_out_keeps_other_files_and_locks(scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    assert _cli(*_measure_args(scene, "--out", out)).exit_code == 0
    assert (out / "notes.txt").read_text() == "mine" and (out / "result.json").is_file()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no temporaries
    lock = tmp_path / ".out.lock"
    lock.write_text(f"{os.uname().nodename} {os.getpid()}\n")  # a live run holds it
    before = (out / "result.json").read_bytes()
    _one_line(_cli(*_measure_args(scene, "--out", out)), 2, "no other run writing into")
    assert (out / "result.json").read_bytes() == before
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(f"{os.uname().nodename} {dead.pid}\n")  # left by a killed run: taken over
    assert _cli(*_measure_args(scene, "--out", out)).exit_code == 0 and not lock.exists()


def test_full_disk_leaves_nothing_half_written(scene, tmp_path, monkeypatch):
    import uwrange.pipeline.report as report

    def full(path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(report, "write_depth_npy", full)
    out = tmp_path / "out"
    res = _cli(*_measure_args(scene, "--out", out))
    _one_line(res, 3, f"no space left on device writing {out}/depth.npy")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_atomic_update_interrupted(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "result.json").write_text("old")
    with pytest.raises(KeyboardInterrupt):
        with atomic_update(out) as tmp:
            (tmp / "overlay.png").write_bytes(b"new")
            raise KeyboardInterrupt
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o"]
    assert sorted(p.name for p in out.iterdir()) == ["result.json"]
    assert (out / "result.json").read_text() == "old"


def test_sigterm_mid_write_leaves_no_partial_set(scene, tmp_path):
    """A real process gets SIGTERM while writing its third file: no folder, no temporaries."""
    out = tmp_path / "out"
    code = (
        "import os, signal, sys\n"
        "import uwrange.pipeline.report as r\n"
        "orig = r.write_depth_png_mm\n"
        "def slow(*a, **k):\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    return orig(*a, **k)\n"
        "r.write_depth_png_mm = slow\n"
        "from uwrange.cli import main\n"
        "sys.exit(main())\n")
    r = subprocess.run([sys.executable, "-c", code, *map(str, _measure_args(scene, "--out", out))],
                       capture_output=True, env=dict(os.environ, PYTHONPATH=str(ROOT)),
                       timeout=300)
    assert r.returncode == 130, r.stderr
    assert b"uwrange: interrupted" in r.stderr and b"Traceback" not in r.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


# ------------------------------------------------------------------ 6-7. no confident wrong numbers

def test_same_file_and_small_roi(scene):
    res = _cli("measure", scene["left"], scene["left"], "--calib", scene["calib"], "--mask",
               scene["mask"], "--json")
    doc = json.loads(res.stdout)
    assert any("same image" in w for w in doc["warnings"])
    assert all(not t["reliable"] for t in doc["targets"])  # disparity 0 everywhere
    res = _cli(*_measure_args(scene)[:5], "--roi", "10,10,5,5")
    _one_line(res, 1, "expected an --roi of at least 400 px")


def test_matched_fraction_reported(scene):
    doc = json.loads(_cli(*_measure_args(scene, "--json")).stdout)
    (t,) = doc["targets"]
    assert t["matched_fraction"] == t["valid_fraction"] and t["matched_fraction"] >= 0.6
    assert t["reliable"] and abs(t["depth_m"] / scene["truth_m"] - 1) < 0.02


def test_nothing_measurable_exits_1_with_the_fix(scene, tmp_path):
    # A textureless pair: the coarse pass misses the target, the fallback search over the whole
    # working range finds no valid disparity either; say so and how to fix it (exit 1).
    flat = np.full((SIZE[1], SIZE[0]), 128, np.uint8)
    for name in ("l.png", "r.png"):
        cv2.imwrite(str(tmp_path / name), flat)
    res = _cli("measure", tmp_path / "l.png", tmp_path / "r.png", "--calib", scene["calib"],
               "--roi", "100,80,60,60")
    _one_line(res, 1, "none with a valid disparity")
    assert "set --min-distance/--max-distance" in res.stderr


def test_swapped_cameras_refused_at_calibration(tmp_path):
    folder = require(OPENCV_SET)
    res = _cli("calibrate", folder, "--corners", "9x6", "--square", "1m", "--left-glob",
               "right*", "--right-glob", "left*", "-o", tmp_path / "c.yaml")
    _one_line(res, 2, "left and right look swapped")
    assert not (tmp_path / "c.yaml").exists()
    from uwrange.calib.zhang import _check_left_is_left

    _check_left_is_left(np.eye(3), np.array([-0.06, 0.0, 0.0]))  # left on the left: fine
    with pytest.raises(CalibrationError, match="swap --left-glob and --right-glob"):
        _check_left_is_left(np.eye(3), np.array([0.06, 0.0, 0.0]))


def test_swapped_cameras_refused_by_the_refractive_calibration():
    """Both routes of calibrate_refractive: with an air calibration (checked from the views'
    board poses before the adjustment, 0.2 s) and without (the in-water Zhang start)."""
    from uwrange.calib.board import BoardSpec
    from uwrange.calib.refractive import calibrate_refractive
    from uwrange.calib.zhang import StereoViews
    from uwrange.synth.rig import rig_from_dict
    from uwrange.synth.truth import truth_air_calibration

    truth = json.loads(require(ROOT / "calib_data" / "water" / "truth.json").read_text())
    rng = np.random.default_rng(0)
    left, right = ([np.array(v[k], float) + rng.normal(0, 0.1, (70, 2)) for v in truth["views"]]
                   for k in ("corners_left_px", "corners_right_px"))
    n = len(left)
    swapped = StereoViews(tuple(f"v{i}" for i in range(n)), tuple(right), tuple(left),
                          ("exact",) * n, tuple(truth["rig"]["left"]["image_size"]),
                          BoardSpec(10, 7, 0.022))
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    for kw in ({"air": air, "glass_thickness_m": 0.008}, {"water_index": 1.34}):
        with pytest.raises(CalibrationError, match="left and right look swapped; swap --left-glob"):
            calibrate_refractive(swapped, **kw)


@pytest.mark.slow
def test_swapped_cameras_refused_by_calibrate_refractive_cli(tmp_path):
    """calibrate --refractive with the globs swapped, on 8 of calib_data/water's pairs."""
    from uwrange.synth.rig import rig_from_dict
    from uwrange.synth.truth import truth_air_calibration

    water = require(ROOT / "calib_data" / "water")
    folder = tmp_path / "water"
    folder.mkdir()
    for k in range(1, 9):
        for side in ("left", "right"):
            (folder / f"{side}_{k:02d}.jpg").symlink_to(water / f"{side}_{k:02d}.jpg")
    rig = rig_from_dict(json.loads((water / "truth.json").read_text())["rig"])
    air = write_calibration(truth_air_calibration(rig), tmp_path / "air.yaml")
    common = ["calibrate", folder, "--corners", "10x7", "--square", "22mm", "--medium", "water",
              "--refractive", "--left-glob", "right*", "--right-glob", "left*"]
    for extra in (["--air-calib", air, "--glass-thickness", "8mm"], ["--water-index", "1.34"]):
        res = _cli(*common, *extra, "-o", tmp_path / "c.yaml")
        _one_line(res, 2, "left and right look swapped")
        assert not (tmp_path / "c.yaml").exists()


def test_middlebury_default_range_is_clamped_and_measured(tmp_path):
    pair = require(SHARED_DATA / "middlebury2006" / "Aloe")
    left = cv2.imread(str(pair / "left.png"))
    h, w = left.shape[:2]
    truth = cv2.imread(str(pair / "true_disp.png"), cv2.IMREAD_GRAYSCALE).astype(float)
    # Middlebury 2006 at third size: f = 3740 / 3 px, B = 160 mm (their rig); doffs = 200 px
    # puts the scene at about 0.9 m, inside the default 0.25-5 m range, whose disparities
    # (-160..598 px) are wider than half the 427 px image.
    f, doffs = 3740 / 3, 200.0
    (tmp_path / "calib.txt").write_text(
        f"cam0=[{f} 0 {w / 2}; 0 {f} {h / 2}; 0 0 1]\ncam1=[{f} 0 {w / 2}; 0 {f} {h / 2}; 0 0 1]\n"
        f"doffs={doffs}\nbaseline=160\nwidth={w}\nheight={h}\nndisp=128\n")
    box = (w // 3, h // 3, w // 4, h // 4)
    res = _cli("measure", pair / "left.png", pair / "right.png", "--calib", tmp_path / "calib.txt",
               "--roi", ",".join(map(str, box)), "--json", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert any("more than half" in w_ for w_ in doc["warnings"])  # 0.25 m = 798 px > w / 2
    (t,) = doc["targets"]
    # The ROI path matches as much of the target as the full frame (79 % and 78 %). The range
    # starts at -163 px: a crop shifted by that hid the right image's columns the target's
    # positive disparities need, and matched 23 % (stereo/roi.py shifts by max(d0, 0) now).
    assert t["reliable"] and t["matched_fraction"] > 0.7
    pipe = Pipeline(tmp_path / "calib.txt", RunConfig())
    full = pipe.measure_pair(left, cv2.imread(str(pair / "right.png")), MeasureRequest(full_frame=True, source=TargetSource("roi", box_xywh=box))).targets[0]
    assert abs(t["matched_fraction"] - full.valid_fraction) < 0.05
    x, y, bw, bh = box
    depth = np.load(tmp_path / "o" / "depth.npy")[y:y + bh, x:x + bw]
    d = f * 0.160 / depth - doffs  # prerectified: the depth grid is the image grid
    known = np.isfinite(d) & (truth[y:y + bh, x:x + bw] > 0)
    err = np.abs(d[known] - truth[y:y + bh, x:x + bw][known])
    # plain SGBM: median |error| 0.2-0.4 px on these pairs (data README); truth is whole px
    assert known.sum() > 500 and np.median(err) < 1.0


# ------------------------------------------------------------------ 8. determinism

def _stable(doc):
    drop = {"timing_ms", "setup_ms", "made_by", "output_dir", "created_utc"}
    return {k: v for k, v in doc.items() if k not in drop}


def test_same_inputs_same_outputs(scene, tmp_path):
    outs = []
    for k in range(2):
        out = tmp_path / f"o{k}"
        assert _cli(*_measure_args(scene, "--out", out)).exit_code == 0
        outs.append(out)
    a, b = (json.loads((o / "result.json").read_text()) for o in outs)
    assert _stable(a) == _stable(b)
    names = sorted(p.name for p in outs[0].iterdir())
    assert names == sorted(p.name for p in outs[1].iterdir())
    for name in names:
        if name not in ("result.json", "report.html"):  # both record the run's timings
            # the PLY header records its writing time ("made by ... at ..."): left aside
            one, two = ((o / name).read_bytes() for o in outs)
            if name.endswith(".ply"):
                one, two = (re.sub(rb"comment made by [^\n]*\n", b"", x) for x in (one, two))
            assert one == two, name
