"""The accuracy rule beside the speed (uwrange.bench.speed_accuracy): fast vs full frame vs truth."""

import math

import pytest

from uwrange.bench.speed_accuracy import RULE_MARGIN_POINTS, accuracy_target_pct, judge


@pytest.mark.parametrize("truth_m, pct", [(0.3, 0.25), (1.0, 0.25), (1.5, 0.5), (3.0, 0.5)])
def test_targets_by_distance(truth_m, pct):
    assert accuracy_target_pct(truth_m) == pct


def test_no_target_beyond_three_metres():
    assert math.isnan(accuracy_target_pct(4.0))


@pytest.mark.parametrize("fast, full, truth_m, passed", [
    (0.10, 0.06, 0.8, True),     # 0.04 points worse, both within 0.25 %
    (0.12, 0.06, 0.8, False),    # 0.06 points worse than the full frame
    (0.26, 0.22, 0.8, False),    # within 0.05 points, but leaves the 0.25 % the full frame meets
    (0.80, 0.79, 2.0, True),     # the full frame misses 0.5 % too: only the margin counts
    (0.10, 0.30, 0.5, True),     # better than the full frame
    (0.60, 0.58, 4.0, True),     # no target beyond 3 m
    (math.nan, 0.1, 1.0, False),  # no depth from the fast path
])
def test_rule(fast, full, truth_m, passed):
    out = judge(fast, full, truth_m)
    assert out["passed"] is passed
    assert out["difference_points"] == pytest.approx(fast - full, nan_ok=True)


def test_margin_is_the_issue_s():
    assert RULE_MARGIN_POINTS == 0.05
    assert judge(0.30 + 0.049, 0.30, 2.0)["passed"] and not judge(0.30 + 0.051, 0.30, 2.0)["passed"]
