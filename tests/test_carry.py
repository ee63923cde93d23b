"""The carry-over of a stream (uwrange.pipeline.carry): what a frame reuses, when it must not.

Ground truth: a rendered water scene (pipe at 0.7 m) measured as a pair of its own and as the
frames of a stream; the carried frames must give the same depth within a 1/16 px step's
effect, skip the stages the carry-over replaces, and fall back to the full path when a
carried range does not hold.
"""

import numpy as np
import pytest

import uwrange.pipeline.run as run_module
from uwrange.errors import InputError
from uwrange.io.images import read_image
from uwrange.io.sources import open_source
from uwrange.pipeline.carry import (
    EDGE_SHARE,
    CarriedTarget,
    FrameCarry,
    carried_margin_px,
    edge_share,
)
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.sequence import measure_sequence
from uwrange.stereo.matching import MatcherConfig

from conftest import water_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return water_scene(tmp_path_factory.mktemp("carry"), size=(480, 360))


@pytest.fixture(scope="module")
def pipeline(scene):
    return Pipeline(scene["calib"], RunConfig(min_distance_m=0.4, max_distance_m=3.0))


@pytest.fixture(scope="module")
def pair(scene):
    return read_image(scene["left"]), read_image(scene["right"])


def _request(scene):
    return MeasureRequest(source=TargetSource("mask", mask_path=scene["mask"]))


def test_edge_share_and_margin():
    v = np.array([10.0, 10.5, 20.0, 30.0, np.nan, 41.0])
    # range (10, 32): ends 10 and 41; 10, 10.5 within 1 px of the start, 41 of the end
    assert edge_share(v, (10, 32)) == pytest.approx(3 / 5)
    assert edge_share(np.array([np.nan]), (0, 16)) == 1.0  # nothing valid: no evidence it held
    assert carried_margin_px(100.0) == pytest.approx(17.0)
    assert carried_margin_px(-5.0) == pytest.approx(12.0)


def test_matches_by_overlap_and_cadence():
    a = np.zeros((10, 10), bool)
    a[2:6, 2:6] = True
    b = np.zeros((10, 10), bool)
    b[6:9, 6:9] = True
    carry = FrameCarry(refresh_every=3)
    assert carry.matches([a]) == [None]  # nothing kept yet
    m = MatcherConfig(min_disparity=0, num_disparities=128)
    d = np.full(200, 50.0) + np.linspace(-2, 2, 200)
    carry.remember(residual=object(), small_masks=[a, b], disparities_px=[d, d[:5]],
                   fractions=[0.1, 0.2], evidence=[None, None], matcher=m, carried=False)
    assert len(carry.targets) == 1  # b has fewer than 20 valid disparities: not kept
    kept = carry.targets[0]
    first, count = kept.disparity_range
    # 2nd-98th percentile of 48-52 with 12 + 5 % of ~52 px on each side, 16-px multiple
    assert first <= 48 - 14 and first + count - 1 >= 52 + 14 and count % 16 == 0
    shifted = np.roll(a, 1, axis=1)  # IoU 12/20 = 0.6
    assert carry.matches([b, shifted]) == [None, kept]
    carry.remember(residual=object(), small_masks=[a], disparities_px=[d], fractions=[0.1],
                   evidence=[None], matcher=m, carried=True)
    assert carry.ready  # 1 carried frame of refresh_every - 1 = 2
    carry.remember(residual=object(), small_masks=[a], disparities_px=[d], fractions=[0.1],
                   evidence=[None], matcher=m, carried=True)
    assert not carry.ready and carry.matches([a]) == [None]  # the 3rd frame: the full path
    assert carry.summary() == {"carried_frames": 2, "full_frames": 1, "fallbacks": 0}
    carry.forget()
    assert carry.residual is None and carry.targets == []


def test_carried_frame_same_depth_fewer_stages(scene, pipeline, pair, monkeypatch):
    own = pipeline.measure_pair(*pair, _request(scene))
    carry = FrameCarry()
    first = pipeline.measure_pair(*pair, _request(scene), carry=carry)
    assert first.targets[0].depth_m == own.targets[0].depth_m  # the first frame: full path
    calls = []
    real = run_module.estimate_disparity_range_reduced
    monkeypatch.setattr(run_module, "estimate_disparity_range_reduced",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    second = pipeline.measure_pair(*pair, _request(scene), carry=carry)
    assert calls == []  # the coarse pass was skipped
    assert carry.summary() == {"carried_frames": 1, "full_frames": 1, "fallbacks": 0}
    assert second.targets[0].depth_m == pytest.approx(own.targets[0].depth_m, rel=2e-4)
    assert abs(second.targets[0].depth_m - scene["truth_m"]) / scene["truth_m"] < 0.01


def test_a_carried_range_that_misses_falls_back(scene, pipeline, pair):
    own = pipeline.measure_pair(*pair, _request(scene))
    carry = FrameCarry()
    pipeline.measure_pair(*pair, _request(scene), carry=carry)
    # Move the kept range off the target (as if it had jumped in depth since the last frame).
    t = carry.targets[0]
    carry.targets = [CarriedTarget(t.small_mask, (pipeline.matcher.min_disparity, 16),
                                   t.ambiguous_fraction, t.evidence)]
    got = pipeline.measure_pair(*pair, _request(scene), carry=carry)
    assert carry.fallbacks == 1 and carry.full_frames == 2
    assert got.targets[0].depth_m == own.targets[0].depth_m  # measured again on the full path
    assert edge_share(got.disparity_px[got.target_masks[0]],
                      carry.targets[0].disparity_range) <= EDGE_SHARE


def test_a_grey_right_image_measures_as_the_colour_one(scene, pipeline, pair):
    from uwrange.io.images import to_gray

    own = pipeline.measure_pair(*pair, _request(scene))
    grey = pipeline.measure_pair(pair[0], to_gray(pair[1]), _request(scene))
    assert grey.targets[0].depth_m == own.targets[0].depth_m  # the matcher reads grey anyway
    with pytest.raises(Exception, match="same size"):
        pipeline.measure_pair(pair[0], to_gray(pair[1])[:-2], _request(scene))


def test_not_used_for_full_frame_or_a_point(scene, pipeline, pair):
    carry = FrameCarry()
    pipeline.measure_pair(*pair, MeasureRequest(source=_request(scene).source, full_frame=True),
                          carry=carry)
    assert carry.summary() == {"carried_frames": 0, "full_frames": 0, "fallbacks": 0}


def test_sequence_full_every(scene, pipeline, tmp_path):
    import os

    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in range(3):
            os.link(scene[side], tmp_path / side / f"f{k}.jpg")
    carry = FrameCarry(refresh_every=2)
    got = list(measure_sequence(open_source(tmp_path / "left", tmp_path / "right"), pipeline,
                                request=_request(scene), carry=carry))
    assert [r.frame for r in got] == [0, 1, 2]
    assert carry.summary() == {"carried_frames": 1, "full_frames": 2, "fallbacks": 0}
    with pytest.raises(InputError, match="--full-every >= 1, got 0"):
        FrameCarry(refresh_every=0)


@pytest.mark.parametrize("args, needle", [
    (["--full-every", "0"], "--full-every"),
    (["--full-every", "3"], "expected a sequence (folders, globs or videos) for --full-every"),
])
def test_cli_full_every_refusals(scene, args, needle):
    from click.testing import CliRunner

    from uwrange.cli import main

    res = CliRunner().invoke(main, ["measure", str(scene["left"]), str(scene["right"]),
                                    "--calib", str(scene["calib"]), "--mask", str(scene["mask"]),
                                    *args])
    assert res.exit_code == 2 and needle in res.output and "Traceback" not in res.output


def test_cli_sequence_reports_the_carry_over(scene, tmp_path):
    import os

    from click.testing import CliRunner

    from uwrange.cli import main

    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in range(3):
            os.link(scene[side], tmp_path / side / f"f{k}.jpg")
    args = ["measure", str(tmp_path / "left"), str(tmp_path / "right"), "--calib",
            str(scene["calib"]), "--mask", str(scene["mask"]), "--min-distance", "0.4",
            "--max-distance", "3"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    assert "carry-over: 2 of 3 frames reused the last frame's checks" in res.stderr
    res = CliRunner().invoke(main, [*args, "--full-every", "1"])
    assert res.exit_code == 0 and "carry-over" not in res.stderr
