"""Tests of uwrange.timing: stage timer, report text, median/IQR summaries."""

from __future__ import annotations

import time

import pytest

from uwrange.errors import InputError
from uwrange.timing import (
    StageTimer,
    format_timing_report,
    median_and_spread,
    repeat_timed,
    summarize_timings,
)


class FakeClock:
    """A clock that returns the given instants (seconds) one per call."""

    def __init__(self, *instants_s: float) -> None:
        self._instants = list(instants_s)

    def __call__(self) -> float:
        return self._instants.pop(0)


def test_stage_timer_exact_with_fake_clock():
    # load 10.000 -> 10.005 (5 ms), gap 2 ms, match 10.007 -> 10.027 (20 ms),
    # match again 10.030 -> 10.040 (10 ms): match accumulates to 30 ms, total 40 ms.
    timer = StageTimer(clock=FakeClock(10.000, 10.005, 10.007, 10.027, 10.030, 10.040))
    with timer.stage("load"):
        pass
    with timer.stage("match"):
        pass
    with timer.stage("match"):
        pass
    t = timer.timing_ms
    assert list(t) == ["load", "match", "total"]
    # 1e-9 ms: float rounding of differences of numbers near 10 s (ulp ~ 2e-15 s)
    assert t["load"] == pytest.approx(5.0, abs=1e-9)
    assert t["match"] == pytest.approx(30.0, abs=1e-9)
    assert t["total"] == pytest.approx(40.0, abs=1e-9)  # includes the 5 ms of gaps


def test_stage_timer_records_a_stage_that_raises():
    timer = StageTimer(clock=FakeClock(1.0, 1.25, 2.0, 2.5))
    with pytest.raises(RuntimeError):
        with timer.stage("segment"):
            raise RuntimeError("boom")
    assert timer.timing_ms["segment"] == pytest.approx(250.0, abs=1e-9)
    with timer.stage("write"):  # the timer is usable again afterwards
        pass
    assert timer.timing_ms["write"] == pytest.approx(500.0, abs=1e-9)
    assert timer.timing_ms["total"] == pytest.approx(1500.0, abs=1e-9)  # 1.0 s -> 2.5 s


def test_stage_timer_real_clock_measures_sleep():
    timer = StageTimer()
    with timer.stage("sleep"):
        time.sleep(0.02)
    t = timer.timing_ms
    # sleep never returns early; the upper bound is loose because the machine is shared.
    assert 19.9 <= t["sleep"] < 1000.0
    assert t["total"] >= t["sleep"]


def test_empty_timer_total_zero():
    assert StageTimer().timing_ms == {"total": 0.0}


@pytest.mark.parametrize("name", ["", "total", 3])
def test_bad_stage_name_raises(name):
    with pytest.raises(InputError, match="non-empty stage name"):
        with StageTimer().stage(name):
            pass


def test_nested_stage_raises():
    timer = StageTimer()
    with timer.stage("outer"):
        with pytest.raises(InputError, match="'inner' started inside 'outer'"):
            with timer.stage("inner"):
                pass


def test_format_timing_report_values_and_shares():
    text = format_timing_report({"rectify": 5.0, "match": 15.0, "total": 25.0}, title="t")
    lines = text.splitlines()
    assert lines[0] == "t"
    assert lines[1].split() == ["stage", "ms", "share"]
    assert lines[2].split() == ["rectify", "5.0", "20.0%"]  # 5 / 25
    assert lines[3].split() == ["match", "15.0", "60.0%"]
    assert lines[4].split() == ["total", "25.0", "100.0%"]


def test_format_timing_report_with_reference_speedup():
    text = format_timing_report(
        {"match": 10.0, "segment": 4.0, "total": 20.0},
        reference_ms={"match": 45.0, "total": 50.0},
    )
    rows = {line.split()[0]: line.split() for line in text.splitlines()[2:]}
    assert rows["match"][-2:] == ["45.0", "4.50x"]  # 45 / 10
    assert rows["segment"][-2:] == ["-", "-"]  # not in the reference
    assert rows["total"][-1] == "2.50x"  # 50 / 20


@pytest.mark.parametrize(
    "timing, match",
    [({"match": 1.0}, "with a 'total' key"), ({"match": -1.0, "total": 1.0}, r"\['match'\] >= 0")],
)
def test_format_timing_report_bad_input(timing, match):
    with pytest.raises(InputError, match=match):
        format_timing_report(timing)


def test_median_and_spread_hand_values():
    # sorted 1, 2, 3, 4, 100: median 3; NumPy linear quartiles at positions 1 and 3 -> 2 and 4
    s = median_and_spread([4.0, 1.0, 100.0, 3.0, 2.0])
    assert (s.median, s.q1, s.q3, s.iqr, s.min, s.max, s.n) == (3.0, 2.0, 4.0, 2.0, 1.0, 100.0, 5)
    # even count 1, 2, 3, 4: median 2.5, q1 at position 0.75 -> 1.75, q3 at 2.25 -> 3.25
    s = median_and_spread([1, 2, 3, 4])
    assert (s.median, s.q1, s.q3) == (2.5, 1.75, 3.25)
    assert s.as_dict()["iqr"] == 1.5


@pytest.mark.parametrize(
    "samples, match",
    [([], "non-empty 1-D"), ([[1.0, 2.0]], "non-empty 1-D"), ([1.0, float("nan")], "finite")],
)
def test_median_and_spread_bad_input(samples, match):
    with pytest.raises(InputError, match=match):
        median_and_spread(samples)


def test_summarize_timings_per_stage():
    runs = [{"match": m, "total": m + 1} for m in (3.0, 1.0, 2.0)]
    out = summarize_timings(runs)
    assert list(out) == ["match", "total"]
    assert out["match"].median == 2.0 and out["total"].median == 3.0


def test_summarize_timings_bad_input():
    with pytest.raises(InputError, match="at least one run"):
        summarize_timings([])
    with pytest.raises(InputError, match="in run 1"):
        summarize_timings([{"a": 1.0, "total": 1.0}, {"total": 1.0}])


def test_repeat_timed_warmup_and_count():
    calls = []
    # warm-up call untimed; then two timed calls of 2 ms and 3 ms on the fake clock.
    out = repeat_timed(
        lambda: calls.append(1), repeats=2, warmup=1, clock=FakeClock(0.0, 0.002, 1.0, 1.003)
    )
    assert len(calls) == 3
    assert out == pytest.approx([2.0, 3.0], abs=1e-9)


@pytest.mark.parametrize("kwargs, match", [({"repeats": 0}, "repeats >= 1"), ({"warmup": -1}, "warmup >= 0")])
def test_repeat_timed_bad_input(kwargs, match):
    with pytest.raises(InputError, match=match):
        repeat_timed(lambda: None, **kwargs)


def test_summarize_timings_exclude_and_missing_stages():
    runs = [{"load": 9.0, "segment": 4.0, "match": 3.0, "total": 8.0},
            {"load": 9.0, "match": 1.0, "total": 2.0},
            {"load": 9.0, "segment": 2.0, "match": 2.0, "total": 5.0}]
    out = summarize_timings(runs, exclude=("load",), missing_ms=0.0)
    assert list(out) == ["segment", "match", "total"]
    # segment did not run in run 1: 4, 0, 2 -> median 2, min 0
    assert (out["segment"].median, out["segment"].min, out["segment"].n) == (2.0, 0.0, 3)
    assert out["total"].median == 5.0
    with pytest.raises(InputError, match="missing_ms=0.0"):
        summarize_timings(runs, exclude=("load",))
    # The bench's JSON keys: no quartiles, same order as before.
    assert list(out["match"].as_dict(quartiles=False)) == ["median", "iqr", "min", "max", "n"]
    assert out["match"].as_dict(quartiles=False) == {"median": 2.0, "iqr": 1.0, "min": 1.0,
                                                     "max": 3.0, "n": 3}
