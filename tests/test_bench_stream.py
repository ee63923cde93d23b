"""The bench's stream item: a folder sequence through uwrange's sequence path and the glue."""

import math
from dataclasses import replace

import pytest

from uwrange.bench.stream import format_stream, stream_folder, stream_section, stream_speed
from uwrange.errors import DatasetError
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration


@pytest.fixture(scope="module")
def two_scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream")
    rig = default_rig((320, 240), medium_index=1.34)
    scenes = []
    for d in (0.6, 0.9):
        write_scene(root / f"water_{d:.2f}", rig, PipeSceneSpec(d, "clear", seed=1), supersample=1)
        scenes.append(root / f"water_{d:.2f}")
    return scenes, rig


def test_stream_folder_cycles_the_scenes(two_scenes, tmp_path):
    scenes, _ = two_scenes
    names = stream_folder(scenes, 5, tmp_path)
    assert names == ["water_0.60", "water_0.90"] * 2 + ["water_0.60"]
    assert len(list((tmp_path / "left").iterdir())) == 5
    assert (tmp_path / "right" / "f0003.jpg").read_bytes() == (scenes[1] / "right.jpg").read_bytes()


def test_stream_folder_refuses_no_scenes_or_a_scene_without_its_pair(tmp_path):
    with pytest.raises(DatasetError, match="at least one scene"):
        stream_folder([], 4, tmp_path / "s")
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="expected left.jpg"):
        stream_folder([tmp_path / "empty"], 4, tmp_path / "s")


def test_stream_speed_measures_every_frame_as_the_glue_does(two_scenes, tmp_path):
    scenes, rig = two_scenes
    # Without the port: Z = f B / d as in the glue (with it, the target is ray-traced and re-fit).
    calib = replace(truth_water_calibration(rig), port_distance_m=None)
    pipeline = Pipeline(calib, RunConfig(min_distance_m=0.25, max_distance_m=5.0))
    # One scene's truth mask for every frame: both scenes render the pipe from the same rig.
    request = MeasureRequest(source=TargetSource("mask", mask_path=scenes[0] / "target_mask.png"))
    row = stream_speed(scenes[:1], pipeline, tmp_path, n_frames=4, request=request)
    assert row["frames"] == 4 and row["image_size"] == [320, 240]
    assert list(tmp_path.iterdir()) == []  # the frame folders are removed afterwards
    assert row["frames_without_target"] == 0 and len(row["depth_rel_diff_vs_glue"]) == 4
    # Same matcher, range and mask as the glue (docs/benchmarks.md: within 0.05 % on the
    # bundled scenes); timings are only checked to be positive and finite.
    assert row["depth_rel_diff_max_abs"] < 5e-4
    assert row["uwrange_fps"] > 0 and row["glue_fps"] > 0 and math.isfinite(row["speedup"])
    assert row["speedup"] == pytest.approx(row["uwrange_fps"] / row["glue_fps"])
    text = "\n".join(format_stream(row))
    assert "4 frames from a folder (320x240)" in text and "0 frame(s) without a target" in text


def test_stream_section_needs_water_scenes(tmp_path):
    (tmp_path / "scenes" / "air_0.50").mkdir(parents=True)
    with pytest.raises(DatasetError, match="expected water_\\* scene folders"):
        stream_section(tmp_path, None, RunConfig(), tmp_path / "work")


# --------------------------------------------------------------- a rendered moving sequence

@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    """Four frames (320x240) of a pipe moving from 0.6 to 0.66 m across the image, the rig's
    true in-water calibration."""
    from uwrange.calib.file import write_calibration
    from uwrange.synth.bundle import write_sequence
    from uwrange.synth.scenes import sequence_specs

    root = tmp_path_factory.mktemp("moving")
    rig = default_rig((320, 240), medium_index=1.34)
    specs = sequence_specs(PipeSceneSpec(0.6, "clear", aim_px=(0.45, 0.5), seed=5), frames=4,
                           to_distance_m=0.66, to_aim_px=(0.55, 0.5))
    write_sequence(root / "seq", rig, specs)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    return root / "seq", calib


def test_sequence_bench_judges_every_route_by_the_truth(moving):
    from uwrange.bench.stream import format_sequence, is_sequence_folder, sequence_stream

    seq, calib = moving
    assert is_sequence_folder(seq) and not is_sequence_folder(seq / "frames")
    p = Pipeline(calib, RunConfig(min_distance_m=0.3, max_distance_m=2.0))
    row = sequence_stream(seq, p, full_every=4)  # the bundled model's targets
    assert row["frames"] == 4 and set(row["routes"]) == {"carry", "own", "glue"}
    carry, own = row["routes"]["carry"], row["routes"]["own"]
    assert carry["carry"]["carried_frames"] == 3 and own["carry"]["carried_frames"] == 0
    # Measured: both routes 0.025 % median |error|, rule 4 of 4; 0.25 % is the accuracy
    # target to 1 m.
    for route in (carry, own):
        assert len(route["accuracy"]) == 4 and route["rule_passed"] == 4
        assert route["median_error_pct"] < 0.25
    assert row["speedup"] > 0 and all(r["fps"] > 0 for r in row["routes"].values())
    text = "\n".join(format_sequence(row))
    assert "every frame on its own" in text and "rule 4 of 4" in text


def test_bench_cli_on_a_sequence_and_its_refusal(moving, tmp_path):
    import json
    import shutil

    from click.testing import CliRunner

    from uwrange.cli import main

    seq, calib = moving
    res = CliRunner().invoke(main, ["bench", str(seq), "--calib", str(calib), "--repeats", "1",
                                    "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["sequence"]["frames"] == 4 and "speed" not in doc
    broken = tmp_path / "broken"
    shutil.copytree(seq, broken)
    (broken / "frames" / "f0002" / "truth.json").unlink()
    res = CliRunner().invoke(main, ["bench", str(broken), "--calib", str(calib), "--repeats", "1"])
    assert res.exit_code == 2 and "truth.json" in res.output and "synth sequence" in res.output
    shutil.rmtree(broken / "frames" / "f0003")
    res = CliRunner().invoke(main, ["bench", str(broken), "--calib", str(calib), "--repeats", "1"])
    assert res.exit_code == 2 and "one frames/ folder per left image" in res.output
