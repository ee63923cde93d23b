"""A fresh adversarial set (50 cases): PYTHONPATH=. python tests/adversarial_set.py OUT.json

A measurement, not a test (docs/errors.md "Measured": 21 of 50 clean before, 50 after).

Each case builds its own files in a fresh folder, runs the CLI in-process (CliRunner), and is
"clean" when: the exit code is the expected one ("refuse": 2; "clean": any of 0/1/2/3 except
an internal error), stderr holds at most one uwrange: error line (exactly one if the exit is
non-zero), no traceback, every pre-existing file under the folder is unchanged (nothing
lost), and, where given, the message names the real cause.
"""
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from uwrange.calib.file import write_calibration
from uwrange.calib.foreign import prerectified_calibration
from uwrange.cli import main
from uwrange.synth.bundle import write_calibration_set, write_scene
from uwrange.synth.rig import default_rig, rig_from_dict
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

BASE = Path(tempfile.mkdtemp(prefix="adv-"))
RIG = default_rig((320, 240))
WRIG = RIG.in_medium(1.34)
write_scene(BASE / "scene", WRIG, PipeSceneSpec(0.7, "clear", seed=5), supersample=1)
AIR = write_calibration(truth_air_calibration(RIG), BASE / "air.yaml")
WATER = write_calibration(truth_water_calibration(WRIG), BASE / "water.yaml")
wide = rig_from_dict({**RIG.to_dict(), "T": (np.asarray(RIG.T) * 2).tolist()})
WIDE = write_calibration(truth_water_calibration(wide.in_medium(1.34)), BASE / "wide.yaml")
K = np.array([[300.0, 0, 160], [0, 300, 120], [0, 0, 1]])
PRE = write_calibration(prerectified_calibration(K, K, 0.06, (320, 240)), BASE / "pre.yaml")
write_calibration_set(BASE / "views", RIG, n_views=4, seed=3, supersample=1)
S = BASE / "scene"
MEAS = ["--calib", WATER, "--quiet", "--min-distance", "0.25", "--max-distance", "5"]

CASES = []


def case(name, kind, expect="refuse", cause=None):
    def deco(fn):
        CASES.append((name, kind, expect, cause, fn))
        return fn
    return deco


def cp(src, dst):
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(src, dst)
    return dst


def views(d):
    shutil.copytree(BASE / "views", d)
    return d


# ---- filesystem ----
@case("synth scene into a folder with user files", "fs", cause="--force")
def _(d):
    (d / "o" / "sub").mkdir(parents=True)
    (d / "o" / "notes.txt").write_text("x")
    (d / "o" / "sub" / "a.txt").write_text("y")
    return ["synth", "scene", d / "o", "--distance", "0.8", "--width", "96", "--height", "72"]


@case("synth calib into a folder with a sub-folder", "fs")
def _(d):
    (d / "o" / "keep").mkdir(parents=True)
    (d / "o" / "keep" / "k.txt").write_text("k")
    return ["synth", "calib", d / "o", "--views", "1", "--width", "96", "--height", "72"]


@case("synth dataset over a user's scene folder", "fs")
def _(d):
    (d / "r" / "scenes" / "air_0.27").mkdir(parents=True)
    (d / "r" / "scenes" / "air_0.27" / "mine.txt").write_text("m")
    return ["synth", "dataset", d / "r", "--no-calibration", "--scene", "air_0.27"]


@case("measure --out holds the --mask as mask.png", "fs", cause="input")
def _(d):
    m = cp(S / "target_mask.png", d / "out" / "mask.png")
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", m, "--out", d / "out", *MEAS]


@case("measure --out holds LEFT as overlay.png", "fs", cause="input")
def _(d):
    left = cp(S / "left.jpg", d / "out" / "overlay.png")
    return ["measure", left, S / "right.jpg", "--mask", S / "target_mask.png", "--out", d / "out",
            *MEAS]


@case("measure --out mask.png is a hard link of the input mask", "fs", cause="input")
def _(d):
    m = cp(S / "target_mask.png", d / "in" / "m.png")
    (d / "out").mkdir()
    os.link(m, d / "out" / "mask.png")
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", m, "--out", d / "out", *MEAS]


@case("measure --out holds the user's own depth.npy", "fs", cause="--force")
def _(d):
    (d / "out").mkdir()
    np.save(d / "out" / "depth.npy", np.arange(3))
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", S / "target_mask.png", "--out",
            d / "out", *MEAS]


@case("measure sequence --out holds the user's results.csv", "fs", cause="results.csv")
def _(d):
    cp(S / "left.jpg", d / "L" / "f1.jpg")
    cp(S / "right.jpg", d / "R" / "f1.jpg")
    (d / "out").mkdir()
    (d / "out" / "results.csv").write_text("my table\n")
    return ["measure", d / "L", d / "R", "--roi", "100,80,120,80", "--out", d / "out", *MEAS]


@case("refract -o is its own input", "fs", cause="input")
def _(d):
    c = cp(AIR, d / "c.yaml")
    return ["refract", c, "-o", c, "--water", "sea"]


@case("calibrate -o names an image of its own folder", "fs")
def _(d):
    v = views(d / "v")
    return ["calibrate", v, "--corners", "10x7", "--square", "22mm", "-o", v / "left_01.jpg"]


@case("calibrate -o onto the user's existing file", "fs", cause="--force")
def _(d):
    v = views(d / "v")
    (d / "notes.yaml").write_text("mine: 1\n")
    return ["calibrate", v, "--corners", "10x7", "--square", "22mm", "-o", d / "notes.yaml"]


@case("export json into the folder holding the input as calibration.json", "fs")
def _(d):
    c = cp(WATER, d / "out" / "calibration.json")
    return ["export", c, "--to", "json", "-o", d / "out"]


@case("segment writes a_mask.png over an input image of that name", "fs")
def _(d):
    a = cp(S / "left.jpg", d / "i" / "a.jpg")
    m = cp(S / "left.jpg", d / "i" / "a_mask.png")
    return ["segment", a, m, "--out", d / "i"]


@case("measure --out is an existing file", "fs")
def _(d):
    (d / "f").write_text("file")
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", S / "target_mask.png", "--out",
            d / "f", *MEAS]


# ---- numbers ----
def port(distance, glass, *extra):
    return lambda d: ["refract", AIR, "-o", d / "w.yaml", "--water", "sea", "--port-distance",
                      distance, "--glass-thickness", glass, *extra]


case("refract --port-distance 10m (unit slip)", "num", cause="unit slip")(port("10m", "8mm"))
case("refract --glass-thickness 80mm", "num")(port("10mm", "80mm"))
case("refract --glass-thickness 0.5m", "num")(port("10mm", "0.5m"))
case("refract --glass-index nan", "num")(port("10mm", "8mm", "--glass-index", "nan"))


@case("refract --water-index 1.34 --wavelength 450 (ignored one)", "num")
def _(d):
    return ["refract", AIR, "-o", d / "w.yaml", "--water-index", "1.34", "--wavelength", "450"]


@case("refract --water sea --wavelength 450 (ignored one)", "num")
def _(d):
    return ["refract", AIR, "-o", d / "w.yaml", "--water", "sea", "--wavelength", "450"]


@case("calibrate --prune-k nan", "num")
def _(d):
    return ["calibrate", views(d / "v"), "--corners", "10x7", "--square", "22mm", "--prune-k",
            "nan", "-o", d / "c.yaml"]


@case("calibrate --prune-k inf", "num")
def _(d):
    return ["calibrate", views(d / "v"), "--corners", "10x7", "--square", "22mm", "--prune-k",
            "inf", "-o", d / "c.yaml"]


@case("calibrate --jobs 0", "num")
def _(d):
    return ["calibrate", views(d / "v"), "--corners", "10x7", "--square", "22mm", "--jobs", "0",
            "-o", d / "c.yaml"]


@case("calibrate --glass-thickness 8 (no unit) --through-port", "num")
def _(d):
    return ["calibrate", views(d / "v"), "--corners", "10x7", "--square", "22mm",
            "--through-port", "--glass-thickness", "8m", "-o", d / "c.yaml"]


@case("bench --modes sgbm,fast (unknown mode)", "num")
def _(d):
    write_scene(d / "ds" / "s1", RIG, PipeSceneSpec(0.8, "air", seed=1), supersample=1)
    return ["bench", d / "ds", "--section", "datasets", "--modes", "sgbm,fast"]


@case("measure sequence --jobs 0", "num")
def _(d):
    cp(S / "left.jpg", d / "L" / "f1.jpg")
    cp(S / "right.jpg", d / "R" / "f1.jpg")
    return ["measure", d / "L", d / "R", "--roi", "100,80,120,80", "--jobs", "0", *MEAS]


@case("measure sequence --dask-workers -1 --scheduler local", "num")
def _(d):
    cp(S / "left.jpg", d / "L" / "f1.jpg")
    cp(S / "right.jpg", d / "R" / "f1.jpg")
    return ["measure", d / "L", d / "R", "--roi", "100,80,120,80", "--scheduler", "local",
            "--dask-workers", "-1", *MEAS]


@case("synth scene --distance nan", "num")
def _(d):
    return ["synth", "scene", d / "o", "--distance", "nan", "--width", "96", "--height", "72"]


@case("synth scene --distance -0.5", "num")
def _(d):
    return ["synth", "scene", d / "o", "--distance", "-0.5", "--width", "96", "--height", "72"]


@case("synth scene --water-index nan", "num")
def _(d):
    return ["synth", "scene", d / "o", "--distance", "0.8", "--water-index", "nan", "--width",
            "96", "--height", "72"]


@case("segment --min-area -5", "num")
def _(d):
    return ["segment", S / "left.jpg", "--min-area", "-5"]


@case("measure --min-distance 3 --max-distance 1", "num")
def _(d):
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", S / "target_mask.png",
            "--calib", WATER, "--min-distance", "3", "--max-distance", "1"]


@case("refract --salinity nan --temperature 10", "num")
def _(d):
    return ["refract", AIR, "-o", d / "w.yaml", "--salinity", "nan", "--temperature", "10"]


# ---- pairing ----
@case("calibrate: --right-glob picks the left files", "pair", cause="same file")
def _(d):
    return ["calibrate", views(d / "v"), "--corners", "10x7", "--square", "22mm", "--left-glob",
            "left*", "--right-glob", "left*", "-o", d / "c.yaml"]


@case("calibrate: right images are copies of the left", "pair", cause="identical")
def _(d):
    v = views(d / "v")
    for p in v.glob("left_*.jpg"):
        shutil.copy(p, v / p.name.replace("left", "right"))
    return ["calibrate", v, "--corners", "10x7", "--square", "22mm", "-o", d / "c.yaml"]


@case("measure sequence: one folder as LEFT and RIGHT", "pair")
def _(d):
    cp(S / "left.jpg", d / "L" / "f1.jpg")
    cp(S / "left.jpg", d / "L" / "f2.jpg")
    return ["measure", d / "L", d / "L", "--roi", "100,80,120,80", *MEAS]


@case("measure pair: one file twice (a warning, exit 0 or 1)", "pair", expect="clean")
def _(d):
    return ["measure", S / "left.jpg", S / "left.jpg", "--mask", S / "target_mask.png", *MEAS]


@case("calib-compare: the air file twice", "pair")
def _(d):
    return ["calib-compare", AIR, AIR]


@case("calib-compare: the air file and its copy", "pair")
def _(d):
    return ["calib-compare", AIR, cp(AIR, d / "copy.yaml")]


@case("calib-compare: the two swapped", "pair", cause="swapped")
def _(d):
    return ["calib-compare", WATER, AIR]


@case("calib-compare: a doubled baseline (another rig)", "pair", cause="rig")
def _(d):
    return ["calib-compare", AIR, WIDE]


@case("calib-compare: a pre-rectified file as air", "pair", cause="pre-rectified")
def _(d):
    return ["calib-compare", PRE, WATER]


@case("refract: a pre-rectified file as the air calibration", "pair", cause="pre-rectified")
def _(d):
    return ["refract", PRE, "-o", d / "w.yaml", "--water", "sea"]


# ---- formats and faults ----
@case("bench: truth.json rig with zero baseline", "fault", cause="baseline")
def _(d):
    write_scene(d / "ds" / "s1", RIG, PipeSceneSpec(0.8, "air", seed=1), supersample=1)
    t = json.loads((d / "ds" / "s1" / "truth.json").read_text())
    t["rig"]["T"] = [0.0, 0.0, 0.0]
    (d / "ds" / "s1" / "truth.json").write_text(json.dumps(t))
    return ["bench", d / "ds", "--section", "datasets"]


@case("bench: truth.json rig with NaN in T", "fault")
def _(d):
    write_scene(d / "ds" / "s1", RIG, PipeSceneSpec(0.8, "air", seed=1), supersample=1)
    t = json.loads((d / "ds" / "s1" / "truth.json").read_text())
    t["rig"]["T"] = [float("nan"), 0.0, 0.0]
    (d / "ds" / "s1" / "truth.json").write_text(json.dumps(t))
    return ["bench", d / "ds", "--section", "datasets"]


@case("measure: calibration truncated to half", "fault")
def _(d):
    c = d / "c.yaml"
    c.write_bytes(WATER.read_bytes()[: len(WATER.read_bytes()) // 2])
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", S / "target_mask.png",
            "--calib", c]


@case("measure: LEFT is random bytes named .jpg", "fault")
def _(d):
    (d / "l.jpg").write_bytes(os.urandom(500))
    return ["measure", d / "l.jpg", S / "right.jpg", "--roi", "10,10,50,50", *MEAS]


@case("measure: run config with NaN min_distance_m", "fault")
def _(d):
    (d / "u.yaml").write_text("min_distance_m: .nan\n")
    return ["measure", S / "left.jpg", S / "right.jpg", "--mask", S / "target_mask.png",
            "--calib", WATER, "--config", d / "u.yaml"]


@case("export: a truncated calibration", "fault")
def _(d):
    c = d / "c.yaml"
    c.write_bytes(WATER.read_bytes()[:300])
    return ["export", c, "--to", "ros", "-o", d / "out"]


@case("calibrate: a zero-byte image among the views", "fault")
def _(d):
    v = views(d / "v")
    (v / "left_01.jpg").write_bytes(b"")
    return ["calibrate", v, "--corners", "10x7", "--square", "22mm", "-o", d / "c.yaml"]


def digest(folder):
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def run_all(out_json):
    rows = []
    for name, kind, expect, cause, fn in CASES:
        d = Path(tempfile.mkdtemp(dir=BASE))
        args = [str(a) for a in fn(d)]
        before = digest(d)
        t0 = time.perf_counter()
        cwd = os.getcwd()
        os.chdir(d)
        try:
            res = CliRunner().invoke(main, args)
        finally:
            os.chdir(cwd)
        wall = time.perf_counter() - t0
        after = digest(d)
        lost = [k for k, v in before.items() if after.get(k) != v]
        lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")
                 and "warning" not in ln]
        problems = []
        if "Traceback" in res.output:
            problems.append("traceback")
        if "internal error" in res.stderr:
            problems.append("internal error")
        if lost:
            problems.append(f"changed {lost[:3]}")
        if expect == "refuse" and res.exit_code != 2:
            problems.append(f"exit {res.exit_code} (expected 2)")
        if res.exit_code not in (0, 1, 2, 3):
            problems.append(f"exit {res.exit_code}")
        if res.exit_code and len(lines) != 1:
            problems.append(f"{len(lines)} error lines")
        if cause and res.exit_code == 2 and lines and cause not in lines[0]:
            problems.append(f"message lacks {cause!r}")
        rows.append({"case": name, "class": kind, "exit": res.exit_code, "wall_s": round(wall, 2),
                     "clean": not problems, "problems": problems,
                     "message": lines[0][:200] if lines else ""})
        print(("CLEAN " if not problems else "DIRTY ") + f"[{kind}] {name}: exit "
              f"{res.exit_code} {wall:.1f}s {'; '.join(problems)}", flush=True)
    Path(out_json).write_text(json.dumps(rows, indent=1))
    print(f"{sum(r['clean'] for r in rows)} of {len(rows)} clean")


if __name__ == "__main__":
    run_all(sys.argv[1])
