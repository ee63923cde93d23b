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
