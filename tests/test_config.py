"""Run config: loading, validation, precedence, and every error."""

from pathlib import Path

import pytest

from uwrange.errors import ConfigError
from uwrange.pipeline.config import RunConfig, find_run_config, load_run_config


def test_load_resolves_paths_and_types(tmp_path):
    p = tmp_path / "uwrange.yaml"
    p.write_text("calibration: cal.yaml\nmodel: m/x.onnx\ntarget_classes: target, pipe\n"
                 "min_distance_m: 0.5\nmax_distance_m: 4\nmatcher: {mode: bm, block_size: 9}\n"
                 "segmentation: {largest_only: true}\n")
    cfg = load_run_config(p)
    assert cfg.calibration == tmp_path / "cal.yaml" and cfg.model == tmp_path / "m" / "x.onnx"
    assert cfg.target_classes == ("target", "pipe") and cfg.max_distance_m == 4.0
    assert cfg.matcher.mode == "bm" and cfg.matcher.block_size == 9 and cfg.segmentation.largest_only
    over = cfg.with_overrides(min_distance_m=1.0, matcher={"mode": None, "block_size": 5})
    assert over.min_distance_m == 1.0 and over.matcher.mode == "bm" and over.matcher.block_size == 5


def test_find_run_config(tmp_path):
    assert find_run_config(None, tmp_path) == RunConfig()
    (tmp_path / "uwrange.yaml").write_text("max_distance_m: 2\n")
    assert find_run_config(None, tmp_path).max_distance_m == 2.0
    assert load_run_config(_write(tmp_path, "")).source.endswith("c.yaml")  # empty file = defaults


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "c.yaml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("text, match", [
    ("a: [", "could not parse"),
    ("- 1\n- 2\n", "mapping"),
    ("colour: blue\n", "unknown"),
    ("calibration: 3\n", "path string"),
    ("target_classes: 3\n", "class names"),
    ("min_distance_m: near\n", "number"),
    ("matcher: fast\n", "mapping"),
    ("matcher: {speed: 1}\n", "unknown"),
    ("matcher: {block_size: 5.5}\n", "integer"),
    ("matcher: {lr_check: 1}\n", "true/false"),
    ("matcher: {mode: 3}\n", "string"),
    ("min_distance_m: 3\nmax_distance_m: 1\n", "min_distance_m < max_distance_m"),
    ("max_distance_m: 5000\n", "1000"),
])
def test_errors(tmp_path, text, match):
    with pytest.raises(ConfigError, match=match):
        load_run_config(_write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_run_config(tmp_path / "nope.yaml")


def test_segmentation_min_confidence_is_a_probability(tmp_path):
    """segmentation.min_confidence: a number in [0, 1], refused otherwise with one line."""
    from uwrange.errors import ConfigError
    from uwrange.pipeline.config import load_run_config

    good = tmp_path / "good.yaml"
    good.write_text("segmentation:\n  min_confidence: 0.5\n  object_test: false\n")
    seg = load_run_config(good).segmentation
    assert seg.min_confidence == 0.5 and seg.object_test is False
    for bad, message in (("1.5", r"in \[0, 1\]"), ("yes please", "expected a number"),
                         (".nan", "expected a number"), ("true", "expected a number")):
        p = tmp_path / "bad.yaml"
        p.write_text(f"segmentation:\n  min_confidence: {bad}\n")
        with pytest.raises(ConfigError, match=message):
            load_run_config(p)
