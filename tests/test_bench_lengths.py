"""bench --section lengths: the OpenCV glue for lengths, the rows and their summary."""

from __future__ import annotations

import math

import numpy as np
import pytest
from click.testing import CliRunner

from uwrange.bench.lengths import (
    exact_interval_ratio,
    format_lengths,
    glue_length_m,
    glue_points,
    lengths_charts,
    summarise_lengths,
)
from uwrange.cli import main
from uwrange.synth.rig import default_rig
from uwrange.synth.truth import truth_air_calibration


def test_glue_triangulates_exact_pinhole_projections():
    """With the rig's true lens and no port, the glue's points are the true ones (its
    undistortPoints runs OpenCV's default 5 iterations: exact enough away from the corners)."""
    rig = default_rig(with_ports=False)
    calib = truth_air_calibration(rig)
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 20), rng.uniform(-0.2, 0.2, 20),
                           rng.uniform(0.8, 2.0, 20)])
    X = glue_points(calib, rig.project("left", pts), rig.project("right", pts))
    assert np.allclose(X, pts, rtol=0, atol=2e-5 * pts[:, 2:].max())
    assert glue_length_m(calib, rig.project("left", pts[:2]), rig.project("right", pts[:2])) == \
        pytest.approx(float(np.linalg.norm(pts[1] - pts[0])), rel=1e-4)


def _row(method, err_pct, unc_pct, accepted=True, angle=0.0, distance=1.0, kind="bar",
         right_err=None):
    truth = 0.3
    return {"scene": "s", "label": "b", "kind": kind, "distance_m": distance, "depth_m": distance,
            "angle_deg": angle, "truth_m": truth, "calibration": "c", "method": method,
            "measured_m": truth * (1 + err_pct / 100), "error_pct": err_pct,
            "uncertainty_m": None if unc_pct is None else truth * unc_pct / 100,
            "covered": None if unc_pct is None else abs(err_pct) <= unc_pct,
            "accepted": accepted, "reasons": [] if accepted else ["refused"],
            "right_error_px": right_err}


def test_summary_counts_kept_lengths_and_interval_coverage():
    m = "uwrange, left only"
    rows = [_row(m, 0.1, 0.3, right_err=[0.1, 0.2]), _row(m, -0.2, 0.3, right_err=[0.3, 0.4]),
            _row(m, 0.5, 0.3), _row(m, 50.0, 1.0, accepted=False),
            _row(m, 0.05, 0.3, angle=60.0)]
    s = summarise_lengths(rows)[0]
    a = s["angles_0_45"]
    assert a["n"] == 4 and a["accepted"] == 3
    assert a["median_abs_error_pct"] == pytest.approx(0.2)
    assert a["worst_abs_error_pct"] == pytest.approx(0.5)
    assert a["worst_abs_error_pct_incl_refused"] == pytest.approx(50.0)
    assert a["coverage"] == pytest.approx(2 / 3)
    assert a["halfwidth_over_median_error"] == pytest.approx(0.3 / 0.2)
    assert a["median_abs_z"] == pytest.approx(1.959964 * 0.2 / 0.3)
    assert set(a["exact_interval_ratio"]) == {"median", "p05", "p95", "share_at_most_3"}
    assert a["right_error_px"]["median"] == pytest.approx(0.25)
    assert s["all"]["n"] == 5 and list(s["by_angle"]) == ["0", "60"]
    section = {"scenes_root": "x", "summary": [s], "rows": rows}
    text = "\n".join(format_lengths(section))
    assert "0.200/ 0.500" in text and "3/4" in text
    # The coverage per distance, beside the pooled share: all four rows lie at 1 m here.
    cover = text.split("95 % interval coverage per distance")[1].splitlines()
    assert "1 m" in cover[1] and cover[2].split()[-1] == "67%"
    charts = lengths_charts(section)
    assert set(charts) == {"lengths_vs_distance", "lengths_vs_angle"}
    assert charts["lengths_vs_angle"].shape == (560, 1100, 3)


def test_exact_interval_ratio_is_2_9_for_equal_widths_and_more_for_spread_ones():
    """Known answers: for equal sigmas the median half-width over the median |N(0, s)| is
    1.96 / 0.6745 = 2.906 (many lengths: the median scatters little); half-widths spread
    10x as the bench's 0.5-5 m lengths are give a larger ratio, and 30 lengths scatter it."""
    equal = exact_interval_ratio(np.ones(4000), draws=200)
    assert equal["median"] == pytest.approx(1.959964 / 0.674490, rel=0.01)
    assert equal["p95"] - equal["p05"] < 0.25
    spread = exact_interval_ratio(np.geomspace(1.0, 10.0, 4000), draws=200)
    assert spread["median"] > 3.1
    few = exact_interval_ratio(np.geomspace(1.0, 10.0, 30))
    assert few["p05"] < 3.0 < few["p95"] and 0.0 < few["share_at_most_3"] < 0.6
    assert exact_interval_ratio(np.geomspace(1.0, 10.0, 30)) == few  # seeded: repeats


def test_glue_rows_have_no_interval():
    rows = [_row("OpenCV glue, both given", 0.1, None), _row("OpenCV glue, both given", 0.3, None)]
    a = summarise_lengths(rows)[0]["angles_0_45"]
    assert "coverage" not in a and a["median_abs_error_pct"] == pytest.approx(0.2)
    assert math.isnan(summarise_lengths([_row("x", math.nan, None, accepted=False)])[0]
                      ["all"]["median_abs_error_pct"])


def test_bench_lengths_needs_a_calib_data_folder(tmp_path):
    (tmp_path / "some").mkdir()
    res = CliRunner().invoke(main, ["bench", str(tmp_path / "some"), "--section", "lengths"])
    assert res.exit_code == 2, res.output
    assert "calib_data-like folder" in res.output.strip().splitlines()[-1]


@pytest.mark.slow  # renders one 640x480 pair (about 10-20 s on 2 cores)
def test_rows_on_a_rendered_scene_with_the_true_calibration(tmp_path):
    """End to end on a rendered scale-bar scene, the rig's true calibration carried into water
    (the radial model): both uwrange routes and the glue within a few tenths of a per cent."""
    from uwrange.bench.lengths import length_rows
    from uwrange.synth.bundle import write_length_scene
    from uwrange.synth.lengths import LengthSceneSpec
    from uwrange.synth.truth import truth_water_calibration

    rig = default_rig((640, 480), medium_index=1.34)
    write_length_scene(tmp_path / "bar_1.00", rig, LengthSceneSpec(1.0, "bar", angles_deg=(0.0, 30.0)))
    rows = length_rows(tmp_path, {"truth + radial": truth_water_calibration(rig)})
    # No glue rows: plain OpenCV cannot use a radial file (its K, D are the lens in air).
    assert {r["method"] for r in rows} == {"uwrange, left only", "uwrange, both given"}
    assert len(rows) == 2 * 2
    for r in rows:
        assert r["accepted"], r["reasons"]
        assert abs(r["error_pct"]) < 0.5
        if r["right_error_px"]:
            assert max(r["right_error_px"]) < 0.3
