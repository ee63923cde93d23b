"""One coarse match for the object test and the windows' ranges (the model's targets).

The object test matches the coarse pair around the blobs with the matcher the per-target
range estimate uses; the ranges are read from that match instead of a coarse match per
target. Measured on the 13 bundled scenes with 3 calibrations: 21 of 22 disparity maps
bit-identical, water_0.30 (in-water) 0.0001 % in depth.
"""

import numpy as np
import pytest

import uwrange.pipeline.run as run_module
from uwrange.io.images import read_image
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.run import Pipeline
from uwrange.stereo.matching import MatcherConfig, range_covering, range_of_coarse_values


def test_range_of_coarse_values_by_hand():
    m = MatcherConfig(min_disparity=0, num_disparities=256)
    v = np.r_[np.full(50, 20.0), np.nan, np.inf]  # coarse px; scale 4 -> 80 full px
    first, count = range_of_coarse_values(v, m, scale=4, margin_px=12)
    assert (first, count) == range_covering(80.0, 80.0, m, margin_px=12) == (68, 32)
    assert range_of_coarse_values(np.full(19, 20.0), m, scale=4, margin_px=12) is None
    assert range_of_coarse_values(np.full(30, 200.0), m, scale=4, margin_px=12) is None  # 800 px


def test_model_targets_take_their_ranges_from_the_object_tests_match(calib_data, monkeypatch):
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_water_calibration

    scene = calib_data / "water_0.80"
    p = Pipeline(truth_water_calibration(default_rig(medium_index=1.34)), RunConfig())
    pair = read_image(scene / "left.jpg"), read_image(scene / "right.jpg")
    calls = []
    real = run_module.estimate_disparity_range_reduced
    monkeypatch.setattr(run_module, "estimate_disparity_range_reduced",
                        lambda *a, **k: calls.append(1) or real(*a, **k))
    shared = p.measure_pair(*pair)
    assert calls == []  # no coarse match of the target's own
    evidence_of = run_module.object_evidence_of
    monkeypatch.setattr(run_module, "object_evidence_of",
                        lambda *a, **k: (evidence_of(*a, **k)[0], None))
    own = p.measure_pair(*pair)
    assert calls == [1]
    assert shared.window_ranges == own.window_ranges
    assert shared.targets[0].depth_m == pytest.approx(own.targets[0].depth_m, rel=1e-6)
