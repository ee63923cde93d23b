"""Acceptance rules (uwrange.points.rules) and the JSON documents (uwrange.points.results):
each rule on numbers just inside and just outside its threshold."""

import json
import math

import pytest

from uwrange.errors import InputError
from uwrange.points import (
    LENGTH_KEYS,
    POINT_KEYS,
    AcceptanceRules,
    Checks,
    LengthMeasurement,
    PointMeasurement,
    length_to_json,
    point_to_json,
)
from uwrange.points.rules import length_reasons, point_reasons

R = AcceptanceRules()


def _point(**kw):
    base = dict(range_m=1.0, miss_m=0.001, match_score=0.95, ambiguity=0.3, lr_error_px=0.1,
                epipolar_residual_px=None, no_match=None, rules=R)
    return point_reasons(**{**base, **kw})


def test_field_defaults():
    """EventMeasure's field rule set: 8 m, 20 mm, 10 %, 45 degrees."""
    assert (R.max_range_m, R.max_miss_m, R.max_precision_ratio, R.max_direction_deg) == \
        (8.0, 0.020, 0.10, 45.0)


@pytest.mark.parametrize("kw, fragment", [
    ({"range_m": 8.5}, "range 8.50 m is over 8 m"),
    ({"miss_m": 0.025}, "miss each other by 25.0 mm"),
    ({"ambiguity": 0.95}, "ambiguous match"),
    ({"match_score": 0.5}, "weak match"),
    ({"lr_error_px": 1.5}, "left-right check failed"),
    ({"lr_error_px": math.nan}, "left-right check failed"),
    ({"match_sigma_px": 0.31}, "poorly conditioned match: its one-sigma along the epipolar "
                               "line is 0.31 px"),
    ({"match_score": None, "ambiguity": None, "lr_error_px": None,
      "epipolar_residual_px": -2.5}, "-2.50 px off the epipolar line"),
    ({"range_m": math.nan}, "do not meet in front of the cameras"),
    ({"no_match": "textureless"}, "no right-image match: textureless"),
])
def test_each_point_rule_rejects_with_its_reason(kw, fragment):
    reasons = _point(**kw)
    assert len(reasons) == 1 and fragment in reasons[0]


def test_a_point_inside_every_threshold_is_accepted():
    assert _point(range_m=7.99, miss_m=0.0199, ambiguity=0.9, match_score=0.6,
                  lr_error_px=1.0, match_sigma_px=0.25) == []
    assert _point(match_score=None, ambiguity=None, lr_error_px=None,
                  epipolar_residual_px=1.99) == []


def test_length_rules():
    ok = dict(length_m=0.5, length_uncertainty_m=0.01, direction_deg=20.0,
              end_reasons=((), ()), rules=R)
    assert length_reasons(**ok) == []
    assert "precision 12.0 % of the length is over 10 %" in \
        length_reasons(**{**ok, "length_uncertainty_m": 0.06})[0]
    assert "50 degrees out of the image plane" in length_reasons(**{**ok, "direction_deg": 50})[0]
    both = length_reasons(**{**ok, "end_reasons": (("a",), ("b", "c"))})
    assert both == ["from end: a", "to end: b", "to end: c"]
    assert length_reasons(**{**ok, "length_m": math.nan}) == \
        ["the length could not be triangulated"]
    stricter = AcceptanceRules(max_precision_ratio=0.01)
    assert length_reasons(**{**ok, "rules": stricter})


@pytest.mark.parametrize("kw, message", [
    ({"max_range_m": -1.0}, "max_range_m as a finite number >= 0"),
    ({"max_miss_m": math.inf}, "max_miss_m as a finite number"),
    ({"max_direction_deg": "45"}, "max_direction_deg as a finite number"),
    ({"max_ambiguity": 1.5}, "in \\[0, 1\\]"),
    ({"min_match_score": 2.0}, "in \\[0, 1\\]"),
])
def test_bad_rules_raise(kw, message):
    with pytest.raises(InputError, match=message):
        AcceptanceRules(**kw)


def _pm(**kw):
    nan = math.nan
    base = dict(left_uv=(1.0, 2.0), right_uv=(nan, nan), right_found=True,
                xyz_m=(nan, nan, nan), depth_m=nan, range_m=nan, miss_m=nan, match_score=None,
                ambiguity=None, epipolar_residual_px=None, xyz_cov_m2=((nan,) * 3,) * 3,
                uncertainty_m=nan, checks=Checks.of(["no right-image match: textureless"]))
    return PointMeasurement(**{**base, **kw})


def test_json_documents_have_the_issues_keys_and_null_for_nan():
    p = _pm()
    doc = point_to_json(p)
    assert tuple(doc) == POINT_KEYS and not p.measured
    assert doc["right_uv"] == [None, None] and doc["xyz_m"] == [None, None, None]
    assert doc["checks"] == {"accepted": False, "reasons": ["no right-image match: textureless"]}
    good = _pm(xyz_m=(0.1, 0.2, 1.0), depth_m=1.0, range_m=1.02, miss_m=0.001, match_score=0.9,
               ambiguity=0.2, right_uv=(3.0, 4.0), checks=Checks.of([]))
    m = LengthMeasurement(ends=(good, p), length_m=math.nan, length_uncertainty_m=math.nan,
                          uncertainty_confidence=0.95, direction_deg=math.nan,
                          checks=Checks.of(["to end: x"]), label="fish 1")
    d = length_to_json(m)
    assert tuple(d) == LENGTH_KEYS and d["label"] == "fish 1" and d["length_m"] is None
    assert d["ends"][0]["match_score"] == 0.9 and d["ends"][0]["checks"]["accepted"]
    json.dumps(d, allow_nan=False)  # strict JSON: no NaN anywhere
