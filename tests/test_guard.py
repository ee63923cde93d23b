"""The one output guard (uwrange/io/guard.py, called by the atomic writers): no output is an
input of the same run, and no file the run did not write is replaced without --force.

The command table is enumerated from ``uwrange.cli.COMMANDS``: every command that has an
output path must be guarded and must have a case below, in which its output is one of its own
inputs (refused even with --force, the input byte for byte unchanged) and one in which its
output already exists (refused without --force, kept byte for byte).
"""

import hashlib
import importlib
import json
import os
import shutil
from pathlib import Path

import click
import pytest
from click.testing import CliRunner
from conftest import water_scene

from uwrange.cli import COMMANDS, main
from uwrange.cli.options import path_roles
from uwrange.errors import InputError
from uwrange.io import guard
from uwrange.io.atomic import atomic_folder, atomic_update, atomic_write


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 320x240 water scene (pipe at 0.7 m), its mask and the rig's true calibration."""
    return water_scene(tmp_path_factory.mktemp("guard"))


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _refused(res, pattern):
    assert res.exit_code == 2, (res.exit_code, res.output)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")]
    assert len(lines) == 1 and pattern in lines[0], res.stderr
    assert "Traceback" not in res.output


def _digest(folder: Path) -> dict:
    """Every file below ``folder`` (names relative) -> its bytes' hash."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _kept(before: dict, folder: Path) -> bool:
    """Every file of ``before`` still there with the same bytes (new outputs may appear)."""
    after = _digest(folder)
    return all(after.get(k) == v for k, v in before.items())


def _measure(scene, left, right, mask, out, *extra):
    return _cli("measure", left, right, "--calib", scene["calib"], "--mask", mask, "--out", out,
                "--quiet", "--min-distance", "0.25", "--max-distance", "5", *extra)


# --- the two data-loss cases -------------------------------------------------------------

def test_synth_into_a_folder_with_files_keeps_them(tmp_path):
    out = tmp_path / "mine"
    (out / "sub").mkdir(parents=True)
    (out / "notes.txt").write_text("field notes")
    (out / "sub" / "a.txt").write_text("more")
    before = _digest(out)
    args = ("synth", "scene", out, "--distance", "0.8", "--width", "96", "--height", "72")
    _refused(_cli(*args), "add --force to replace it")
    assert _digest(out) == before  # files and sub-folder untouched
    assert _cli(*args, "--force").exit_code == 0  # asked: replaced whole
    assert (out / "truth.json").is_file() and not (out / "notes.txt").exists()


def test_measure_out_holding_its_own_inputs_under_output_names(scene, tmp_path):
    """LEFT saved as overlay.png and the --mask as mask.png inside --out: both are outputs'
    names. Refused (even with --force), nothing changed."""
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(scene["dir"] / "left.jpg", out / "overlay.png")
    shutil.copy(scene["dir"] / "target_mask.png", out / "mask.png")
    before = _digest(out)
    for extra in ((), ("--force",)):
        res = _measure(scene, out / "overlay.png", scene["dir"] / "right.jpg", out / "mask.png",
                       out, *extra)
        _refused(res, "not an input of this run")
        assert _digest(out) == before


def test_measure_out_refuses_an_output_that_is_a_hard_link_to_an_input(scene, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    os.link(scene["dir"] / "target_mask.png", out / "mask.png")  # another name, same inode
    before = _digest(scene["dir"])
    res = _measure(scene, scene["dir"] / "left.jpg", scene["dir"] / "right.jpg",
                   scene["dir"] / "target_mask.png", out, "--force")
    _refused(res, "(the same file as")
    assert _digest(scene["dir"]) == before


def test_measure_rerun_needs_force_to_replace_its_earlier_outputs(scene, tmp_path):
    out = tmp_path / "out"
    d = scene["dir"]
    assert _measure(scene, d / "left.jpg", d / "right.jpg", d / "target_mask.png", out).exit_code == 0
    before = _digest(out)
    _refused(_measure(scene, d / "left.jpg", d / "right.jpg", d / "target_mask.png", out),
             "which this run did not write; add --force")
    assert _digest(out) == before
    assert _measure(scene, d / "left.jpg", d / "right.jpg", d / "target_mask.png", out,
                    "--force").exit_code == 0
    assert json.loads((out / "result.json").read_text())["targets"]


def test_sequence_outputs_are_guarded(scene, tmp_path):
    """results.csv/jsonl are opened for appending: claimed before the first frame."""
    left, right = tmp_path / "L", tmp_path / "R"
    left.mkdir()
    right.mkdir()
    shutil.copy(scene["dir"] / "left.jpg", left / "0001.jpg")
    shutil.copy(scene["dir"] / "right.jpg", right / "0001.jpg")
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text("my own table\n")
    res = _cli("measure", left, right, "--calib", scene["calib"], "--roi", "100,80,120,80",
               "--out", out, "--quiet", "--min-distance", "0.25", "--max-distance", "5")
    _refused(res, "results.csv, which this run did not write")
    assert (out / "results.csv").read_text() == "my own table\n"


def test_save_frames_keeps_an_existing_frames_folder(scene, tmp_path):
    left, right = tmp_path / "L", tmp_path / "R"
    for side, name in ((left, "left.jpg"), (right, "right.jpg")):
        side.mkdir()
        shutil.copy(scene["dir"] / name, side / "0001.jpg")
    out = tmp_path / "out"
    (out / "frames" / "frame_000000").mkdir(parents=True)
    (out / "frames" / "frame_000000" / "result.json").write_text("{}")
    res = _cli("measure", left, right, "--calib", scene["calib"], "--roi", "100,80,120,80",
               "--out", out, "--save-frames", "--quiet", "--jobs", "2")
    _refused(res, "add --force")
    assert (out / "frames" / "frame_000000" / "result.json").read_text() == "{}"


# --- the mechanism, in the library -------------------------------------------------------

def test_no_run_means_no_guard_for_library_callers(tmp_path):
    target = tmp_path / "x.bin"
    target.write_bytes(b"old")
    with atomic_write(target) as fh:  # a library call names the file: it is replaced
        fh.write(b"new")
    assert target.read_bytes() == b"new"


def test_run_refuses_inputs_and_files_it_did_not_write(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("input")
    other = tmp_path / "other.txt"
    other.write_text("user")
    with guard.run():
        guard.note_input(src)
        with pytest.raises(InputError, match="not an input of this run"):
            with atomic_write(src) as fh:
                fh.write(b"x")
        with pytest.raises(InputError, match="add --force"):
            with atomic_write(other) as fh:
                fh.write(b"x")
        new = tmp_path / "new.txt"
        for text in (b"1", b"2"):  # the run wrote it: it may write it again
            with atomic_write(new) as fh:
                fh.write(text)
        assert new.read_bytes() == b"2"
    with guard.run(force=True):
        guard.note_input(src)
        with atomic_write(other) as fh:
            fh.write(b"forced")
        with pytest.raises(InputError, match="--force does not replace inputs"):
            with atomic_write(src) as fh:
                fh.write(b"x")
    assert src.read_text() == "input" and other.read_bytes() == b"forced"


def test_folder_writers_refuse_a_folder_holding_an_input(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "view.png").write_bytes(b"png")
    with guard.run(force=True):
        guard.note_inputs([data / "view.png"])
        with pytest.raises(InputError, match="not an input of this run"):
            with atomic_folder(data, replace=True) as tmp:
                (tmp / "a").write_text("a")
    assert (data / "view.png").read_bytes() == b"png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data"]  # no temporary left


def test_atomic_update_checks_every_file_before_moving_any(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "b.txt").write_text("user b")
    with guard.run():
        with pytest.raises(InputError, match="b.txt, which this run did not write"):
            with atomic_update(out, last=()) as tmp:
                (tmp / "a.txt").write_text("new a")  # sorts first: would move first
                (tmp / "b.txt").write_text("new b")
    assert sorted(p.name for p in out.iterdir()) == ["b.txt"]  # a.txt did not move in alone
    assert (out / "b.txt").read_text() == "user b"


def test_input_folder_files_are_inputs(tmp_path):
    d = tmp_path / "views"
    d.mkdir()
    (d / "left_01.jpg").write_bytes(b"jpg")
    with guard.run(force=True):
        guard.note_inputs([d])
        assert os.fsdecode(d / "left_01.jpg") in guard.inputs()


# --- every command, from the command table -----------------------------------------------

def _leaves():
    for name, (module, attr, _) in COMMANDS.items():
        command = getattr(importlib.import_module(module), attr)
        if isinstance(command, click.Group):
            for sub, leaf in command.commands.items():
                yield f"{name} {sub}", leaf
        else:
            yield name, command


def _outputs(command):
    return [p for p in command.params
            if isinstance(p.type, click.Path) and getattr(p.callback, "output_kind", None)]


def _setup_calibrate(tmp_path, scene):
    views = tmp_path / "views"
    views.mkdir()
    for k in (1, 2, 3):
        shutil.copy(scene["dir"] / "left.jpg", views / f"left_{k:02d}.jpg")
        shutil.copy(scene["dir"] / "right.jpg", views / f"right_{k:02d}.jpg")
    return views


def _case_calibrate(tmp_path, scene, force):
    views = _setup_calibrate(tmp_path, scene)
    base = ("calibrate", views, "--corners", "10x7", "--square", "22mm")
    if force:
        return base + ("-o", views / "left_01.jpg", "--force"), views
    (tmp_path / "c.yaml").write_text("mine")
    return base + ("-o", tmp_path / "c.yaml"), tmp_path


def _case_refract(tmp_path, scene, force):
    calib = tmp_path / "air.yaml"
    shutil.copy(scene["calib"], calib)
    if force:
        return ("refract", calib, "-o", calib, "--water", "sea", "--force"), tmp_path
    (tmp_path / "w.yaml").write_text("mine")
    return ("refract", calib, "-o", tmp_path / "w.yaml", "--water", "sea"), tmp_path


def _case_export(tmp_path, scene, force):
    out = tmp_path / "out"
    out.mkdir()
    if force:  # the input calibration saved under the name the json export writes
        shutil.copy(scene["calib"], out / "calibration.json")
        return ("export", out / "calibration.json", "--to", "json", "-o", out, "--force"), out
    (out / "calibration.json").write_text("mine")
    return ("export", scene["calib"], "--to", "json", "-o", out), out


def _case_measure(tmp_path, scene, force):
    out = tmp_path / "out"
    out.mkdir()
    d = scene["dir"]
    base = ("measure", d / "left.jpg", d / "right.jpg", "--calib", scene["calib"], "--out", out,
            "--quiet", "--min-distance", "0.25", "--max-distance", "5")
    if force:
        shutil.copy(d / "target_mask.png", out / "mask.png")
        return base + ("--mask", out / "mask.png", "--force"), out
    (out / "mask.png").write_text("mine")
    return base + ("--mask", d / "target_mask.png"), out


def _case_segment(tmp_path, scene, force):
    d = tmp_path / "imgs"
    d.mkdir()
    shutil.copy(scene["dir"] / "left.jpg", d / "a.jpg")
    if force:  # a.jpg's mask output is a_mask.png: here an input image of the same run
        shutil.copy(scene["dir"] / "target_mask.png", d / "a_mask.png")
        return ("segment", d / "a.jpg", d / "a_mask.png", "--out", d, "--force"), d
    (d / "a_mask.png").write_text("mine")
    return ("segment", d / "a.jpg", "--out", d), d


def _case_train(tmp_path, scene, force):
    imgs, masks = tmp_path / "imgs", tmp_path / "masks"
    imgs.mkdir()
    masks.mkdir()
    shutil.copy(scene["dir"] / "left.jpg", imgs / "a.jpg")
    shutil.copy(scene["dir"] / "target_mask.png", masks / "a.png")
    if force:  # -o m.onnx writes the card m.yaml, here the --card input
        (tmp_path / "m.yaml").write_text("card")
        return ("train", imgs, masks, "-o", tmp_path / "m.onnx", "--card", tmp_path / "m.yaml",
                "--force"), tmp_path
    (tmp_path / "m.onnx").write_text("mine")
    return ("train", imgs, masks, "-o", tmp_path / "m.onnx"), tmp_path


def _case_bench(tmp_path, scene, force):
    root = tmp_path / "scenes"
    shutil.copytree(scene["dir"], root / "s1")
    if force:  # the calibration saved under bench.json, the report's name, in --out
        shutil.copy(scene["calib"], root / "bench.json")
        return ("bench", root, "--calib", root / "bench.json", "--masks", "--repeats", "1",
                "--out", root, "--force"), root
    out = tmp_path / "out"
    out.mkdir()
    (out / "bench.json").write_text("mine")
    return ("bench", root, "--calib", scene["calib"], "--masks", "--repeats", "1", "--out",
            out), out


def _case_import(tmp_path, scene, force):
    src = tmp_path / "camchain.yaml"
    shutil.copy(scene["calib"], src)
    if force:
        return ("import", src, "--from", "kalibr", "-o", src, "--force"), tmp_path
    (tmp_path / "c.yaml").write_text("mine")
    return ("import", src, "--from", "kalibr", "-o", tmp_path / "c.yaml"), tmp_path


def _case_chart(command):
    def case(tmp_path, scene, force):
        calib = tmp_path / "c.yaml"
        shutil.copy(scene["calib"], calib)
        inputs = ((calib, scene["dir"] / "left.jpg", scene["dir"] / "right.jpg")
                  if command == "check" else (calib, scene["calib"]))
        if force:  # the chart named like the first input
            return (command, *inputs, "--chart", calib, "--force"), tmp_path
        (tmp_path / "chart.png").write_text("mine")
        return (command, *inputs, "--chart", tmp_path / "chart.png"), tmp_path
    return case


def _case_sync(tmp_path, scene, force):
    left = tmp_path / "left.mp4"
    left.write_bytes(b"not decoded: refused before")
    if force:
        return ("sync", left, left, "-o", left, "--force"), tmp_path
    (tmp_path / "offset.json").write_text("mine")
    return ("sync", left, left, "-o", tmp_path / "offset.json"), tmp_path


def _case_points(command):
    def case(tmp_path, scene, force):
        out = tmp_path / "out"
        out.mkdir()
        d = scene["dir"]
        pick = (("--from", "150,110", "--to", "170,110") if command == "length"
                else ("--point", "160,120"))
        base = (command, d / "left.jpg", d / "right.jpg", "--calib", scene["calib"], *pick,
                "--out", out, "--min-distance", "0.25", "--max-distance", "5")
        if force:  # the run config saved under result.json, the name the run writes last
            (out / "result.json").write_text('{"min_distance_m": 0.25}')
            return base + ("--config", out / "result.json", "--force"), out
        (out / "result.json").write_text("mine")
        return base, out
    return case


def _case_synth(sub, extra):
    def case(tmp_path, scene, force):
        out = tmp_path / "out"
        out.mkdir()
        (out / "notes.txt").write_text("mine")
        return ("synth", sub, out, *extra, *(("--force",) if force else ())), out
    return case


#: command -> case(tmp_path, scene, force) -> (args, folder whose files must not change).
#: With force: an output that is an input (synth has no input: it is skipped there).
CASES = {
    "calibrate": _case_calibrate, "refract": _case_refract, "export": _case_export,
    "measure": _case_measure, "segment": _case_segment, "train": _case_train,
    "bench": _case_bench, "import": _case_import, "check": _case_chart("check"),
    "calib-diff": _case_chart("calib-diff"), "sync": _case_sync,
    "length": _case_points("length"), "points": _case_points("points"),
    "synth calib": _case_synth("calib", ("--views", "1", "--width", "96", "--height", "72")),
    "synth scene": _case_synth("scene", ("--distance", "0.8", "--width", "96", "--height", "72")),
    "synth sequence": _case_synth("sequence", ("--frames", "2", "--distance", "0.8", "--width",
                                               "96", "--height", "72")),
    "synth dataset": None,  # its sub-folders: below
    "synth lengths": _case_synth("lengths", ("--distance", "0.5", "--angle", "0", "--kind",
                                             "bar", "--width", "96", "--height", "72")),
    "synth board": None,  # below: one output file, no input
}


def test_every_writing_command_is_guarded_and_has_a_case():
    writing = {name for name, cmd in _leaves() if _outputs(cmd)}
    assert writing == set(CASES), writing ^ set(CASES)
    for name, cmd in _leaves():
        if name in writing:
            assert getattr(cmd.callback, "guarded", False), name
            assert any("--force" in p.opts for p in cmd.params), name


@pytest.mark.parametrize("name", sorted(k for k, v in CASES.items() if v is not None))
def test_command_keeps_files_it_did_not_write(name, scene, tmp_path):
    args, watched = CASES[name](tmp_path, scene, False)
    before = _digest(watched)
    _refused(_cli(*args), "add --force")
    assert _kept(before, watched)


@pytest.mark.parametrize("name", sorted(k for k, v in CASES.items()
                                        if v is not None and not k.startswith("synth")))
def test_command_never_writes_over_its_own_input(name, scene, tmp_path):
    args, watched = CASES[name](tmp_path, scene, True)
    before = _digest(watched)
    _refused(_cli(*args), "not an input of this run")
    assert _kept(before, watched)


def test_synth_dataset_keeps_a_rendered_folder_without_force(tmp_path):
    (tmp_path / "scenes" / "air_0.27").mkdir(parents=True)
    (tmp_path / "scenes" / "air_0.27" / "mine.txt").write_text("mine")
    before = _digest(tmp_path)
    _refused(_cli("synth", "dataset", tmp_path, "--no-calibration", "--scene", "air_0.27"),
             "add --force")
    assert _digest(tmp_path) == before


def test_path_roles_split_inputs_and_outputs():
    from uwrange.cli.measure import measure

    inputs, outputs = path_roles(measure, {"left": Path("l.png"), "right": Path("r.png"),
                                           "mask_path": Path("m.png"), "out_dir": Path("o")})
    assert inputs == [Path("l.png"), Path("r.png"), Path("m.png")]
    assert outputs == [(Path("o"), "folder")]


def test_synth_board_keeps_an_existing_file(tmp_path):
    png = tmp_path / "board.png"
    png.write_bytes(b"mine")
    _refused(_cli("synth", "board", "charuco:5x4,square=30mm,marker=22mm,dict=DICT_5X5_100",
                  png), "add --force")
    assert png.read_bytes() == b"mine"
