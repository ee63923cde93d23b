"""The bench: bad input, sections on small rendered data, report and plots."""

import json
import math

import pytest
from click.testing import CliRunner

from uwrange.bench.options import BenchOptions
from uwrange.bench.run import environment, format_report, run_bench, write_plots
from uwrange.bench.speed import area_sweep
from uwrange.cli import main
from uwrange.errors import DatasetError, InputError
from uwrange.io.images import read_image
from uwrange.pipeline.config import RunConfig
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration
from uwrange.viz.charts import bar_chart, line_chart
from uwrange.viz.html import bench_page


@pytest.fixture(scope="module")
def tiny_scenes(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench") / "scenes"
    rig = default_rig((320, 240), medium_index=1.34)
    write_scene(root / "water_0.60", rig, PipeSceneSpec(0.6, "clear", seed=1), supersample=1)
    return root, rig


def test_cli_missing_and_unknown_dataset(tmp_path):
    res = CliRunner().invoke(main, ["bench", str(tmp_path / "nope")])
    assert res.exit_code == 2 and "does not exist" in res.output and len(res.output.strip().splitlines()) == 1
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "readme.txt").write_text("x")
    res = CliRunner().invoke(main, ["bench", str(tmp_path / "junk")])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("uwrange: error")]
    # progress lines go to stderr before it; the error itself is one line naming the folder
    assert len(errors) == 1 and "junk" in errors[0] and res.output.strip().endswith(errors[0])


def test_dataset_section_on_rendered_scene(tiny_scenes, tmp_path):
    root, _ = tiny_scenes
    doc = run_bench(root, work_dir=tmp_path, options=BenchOptions(sections=("datasets",)))
    (sample,) = doc["datasets"]["samples"]
    assert sample["name"] == "water_0.60"
    text = format_report(doc)
    assert "water_0.60" in text and "Dataset accuracy" in text
    json.dumps(doc)  # the whole report is JSON-ready


def test_area_sweep_grows_with_area(tiny_scenes):
    root, rig = tiny_scenes
    left, right = read_image(root / "water_0.60" / "left.jpg"), read_image(root / "water_0.60" / "right.jpg")
    rows = area_sweep(left, right, truth_water_calibration(rig), RunConfig(min_distance_m=0.4, max_distance_m=3),
                      repeats=1, fractions=(0.05, 0.25, 1.0))
    matched = [r["matched_area_fraction"] for r in rows]
    assert matched == sorted(matched) and matched[-1] == 1.0 and rows[-1]["speedup"] == 1.0


def test_report_and_plots_from_a_document(tmp_path):
    row = dict(scene="water_0.30", medium="water", truth_m=0.3, nominal_m=0.3, water_type="clear",
               model="in-water calibration (paper)", measured_m=0.301, rel_error=0.0033,
               uncertainty_m=0.001, reliable=True, valid_fraction=0.9, time_ms=100.0, timing_ms={})
    rows = [dict(row, variant=v, matching="full-frame") for v in ("mixed", "generated", "target", "original")]
    rows.append(dict(row, variant="original", matching="roi"))
    rows.append(dict(row, variant="original", matching="roi-truth-mask", model="air + radial",
                     measured_m=math.nan, rel_error=math.nan, reliable=False))
    stage = {"median": 10.0, "iqr": 1.0, "min": 9.0, "max": 11.0, "n": 3}
    speed = {"scene": "water_0.30", "image_size": [1280, 960], "repeats": 3, "roi_source": "model",
             "modes": {"sgbm3way": {"roi": {k: stage for k in ("rectify", "segment", "match", "range", "total")},
                                    "full_frame": {k: stage for k in ("rectify", "match", "range", "total")},
                                    "matched_area_fraction": 0.3, "num_disparities": 64,
                                    "speedup_total": 3.0, "speedup_match": 4.0}},
             "area_sweep": [{"target_area_fraction": f, "matched_area_fraction": f, "match_ms": stage,
                             "speedup": 1.0} for f in (0.1, 1.0)]}
    doc = {"environment": environment(), "paper_tables": rows, "speed": speed}
    text = format_report(doc)
    assert "Table 4 (water)" in text and "+0.33%" in text and "n/a" in text and "3.00x" in text
    written = write_plots(doc, tmp_path)
    assert {p.name for p in written} == {"error_vs_distance_water.png", "time_per_stage.png",
                                         "area_vs_time.png"}
    # the scene table (speed against the OpenCV glue) in the text report and the HTML page
    doc["speed"]["scenes"] = [{"scene": "water_0.30", "targets": 1, "roi": {"total": stage},
                               "glue": {"total": dict(stage, median=47.0)}, "speedup_total": 4.7,
                               "speedup_vs_checked": 9.1, "depth_rel_diff_vs_glue": [0.0002],
                               "medium": "water",
                               "accuracy": {"truth_m": 0.3, "fast_error_pct": 0.04,
                                            "full_error_pct": 0.01, "difference_points": 0.03,
                                            "target_pct": 0.25, "passed": True}}]
    text = format_report(doc)
    assert "4.70x" in text and "+0.030" in text and "pass" in text and "passed on 1 of 1" in text
    page = bench_page(doc, plots=written)
    assert "4.70x" in page and "+0.020 %" in page and "(+0.030) pass" in page and page.count("data:image/png;base64,") == 3
    with pytest.raises(InputError, match="bench document"):
        bench_page({})


def test_charts_draw_something():
    img = line_chart({"a": ([0, 1, 2], [1.0, math.nan, 3.0])}, title="t", xlabel="x", ylabel="y")
    assert img.shape == (520, 900, 3) and (img < 255).any()
    img = bar_chart(["g1", "g2"], {"s": [1.0, 2.0]}, title="t", ylabel="y")
    assert (img[:, :, 0] != img[:, :, 2]).any()  # coloured bars, not only black text


def test_bundled_layout_needs_truth(tmp_path):
    from uwrange.bench.paper import prepare_calibrations

    for d in ("air", "water", "scenes"):
        (tmp_path / d).mkdir()
    with pytest.raises(DatasetError, match="truth.json"):
        prepare_calibrations(tmp_path, tmp_path / "work")


def test_missing_scenes_raise(tmp_path):
    from uwrange.bench.paper import paper_tables
    from uwrange.bench.speed import speed

    (tmp_path / "scenes").mkdir()
    with pytest.raises(DatasetError, match="scene folders"):
        paper_tables(tmp_path, {}, RunConfig())
    with pytest.raises(DatasetError, match="speed scene"):
        speed(tmp_path, None, RunConfig(), BenchOptions())


def _calibration_file(rig, path):
    """The rig's truth calibration without its port: Z = f B / d as in the glue (with the port,
    measure ray-traces and re-fits the target, which the glue does not)."""
    from dataclasses import replace

    from uwrange.calib.file import write_calibration

    write_calibration(replace(truth_water_calibration(rig), port_distance_m=None), path)
    return path


def test_bench_calib_times_scene_folders_against_the_glue(tiny_scenes, tmp_path):
    root, rig = tiny_scenes
    calib = _calibration_file(rig, tmp_path / "rig.yaml")
    res = CliRunner().invoke(main, ["bench", str(root), "--calib", str(calib), "--masks",
                                    "--repeats", "1", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output[res.output.index("{"):])
    (row,) = doc["speed"]["scenes"]
    assert row["scene"] == "water_0.60" and row["image_size"] == [320, 240]
    assert doc["speed"]["scenes_source"] == "target_mask.png" and "paper_tables" not in doc
    # Same matcher, range and mask: the ROI median depth is the glue's (docs/benchmarks.md:
    # within 0.05 % on the bundled scenes); speed-ups are ratios of medians, only positive here.
    assert abs(row["depth_rel_diff_vs_glue"][0]) < 5e-4
    assert row["speedup_total"] > 0 and math.isfinite(row["speedup_total"])
    # One repeat: the paired ratio is that repeat's, the ratio of the medians too.
    assert row["speedup_paired"] == pytest.approx(row["speedup_total"])
    # The rendered folder has its truth: the accuracy rule is judged (the rig's own
    # calibration, 0.6 m: both routes within a fraction of a percent of the truth).
    acc = row["accuracy"]
    assert acc["truth_m"] == pytest.approx(0.6, rel=0.05) and acc["target_pct"] == 0.25
    assert acc["full_error_pct"] < 1.0 and acc["fast_error_pct"] < 1.0
    assert acc["difference_points"] == pytest.approx(acc["fast_error_pct"] - acc["full_error_pct"])
    text = format_report(doc)
    assert "uwrange ROI vs the OpenCV glue" in text and "accuracy rule" in text
    # --out writes the scene table's chart (the bundled section's other charts need parts
    # this route does not make)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["bench", str(root), "--calib", str(calib), "--masks",
                                    "--repeats", "1", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert (out / "time_per_stage_scenes.png").is_file() and (out / "bench.json").is_file()
    assert not (out / "area_vs_time.png").exists()


@pytest.mark.parametrize("args, words", [
    (["--masks"], "expected --masks with --calib"),
    (["--calib", "CAL", "--section", "speed"], "expected --calib without --section"),
])
def test_bench_calib_option_errors(tiny_scenes, tmp_path, args, words):
    root, rig = tiny_scenes
    calib = _calibration_file(rig, tmp_path / "rig.yaml")
    res = CliRunner().invoke(main, ["bench", str(root)] + [str(calib) if a == "CAL" else a for a in args])
    assert res.exit_code == 2 and words in res.output and "Traceback" not in res.output


def test_bench_calib_needs_scene_folders_and_their_masks(tiny_scenes, tmp_path):
    root, rig = tiny_scenes
    calib = _calibration_file(rig, tmp_path / "rig.yaml")
    res = CliRunner().invoke(main, ["bench", str(root.parent), "--calib", str(calib)])
    assert res.exit_code == 2 and "expected scene folders" in res.output
    bare = tmp_path / "bare" / "pair"
    bare.mkdir(parents=True)
    for side in ("left", "right"):
        (bare / f"{side}.jpg").write_bytes((root / "water_0.60" / f"{side}.jpg").read_bytes())
    res = CliRunner().invoke(main, ["bench", str(bare.parent), "--calib", str(calib), "--masks"])
    assert res.exit_code == 2 and "expected target_mask.png in every scene folder" in res.output


def test_refractive_calibration_of_the_speed_section_reuses_the_work_folder_s(tiny_scenes, tmp_path):
    """An earlier run's water_refractive.yaml is read, not calibrated again (minutes)."""
    from uwrange.bench.run import refractive_calibration

    _, rig = tiny_scenes
    path = _calibration_file(rig, tmp_path / "water_refractive.yaml")
    calib = refractive_calibration(tmp_path / "no-such-data", tmp_path)
    assert calib.image_size == (320, 240)
    assert path.is_file()


def test_paired_speedup_is_the_median_of_each_repeats_ratio():
    from uwrange.bench.speed import paired_speedup

    # The second repeat ran on a machine twice as slow for both: its ratio is still 5, while
    # the ratio of the medians (60 / 10 = 6) is moved by the slow repeat's glue alone.
    ours = [{"total": 10.0}, {"total": 20.0}, {"total": 10.0}]
    glue = [{"total": 50.0}, {"total": 100.0}, {"total": 60.0}]
    assert paired_speedup(ours, glue) == pytest.approx(5.0)
