"""Points and lengths on the bundled rendered scenes (calib_data/scenes, 1280x960, their
depth.png truth) with calibrations as a user makes them from the bundled board set
calib_data/water (its exact corners plus 0.1 px of seeded noise): plain Zhang in water (the
pinhole ``watercal`` model) and the refractive adjustment (``raytrace``, with its parameter
covariance, which the lengths' intervals then carry)."""

import json

import cv2
import numpy as np
import pytest
from conftest import CALIB_DATA, exact_views, require

from uwrange.bench.truth import read_truth, rig_from_truth
from uwrange.calib.board import BoardSpec
from uwrange.io.images import read_image
from uwrange.points import StereoPoints, measure_length, measure_points

BOARD = BoardSpec(10, 7, 0.022)


@pytest.fixture(scope="module")
def calibrations():
    from uwrange.calib.refractive import calibrate_refractive
    from uwrange.calib.zhang import calibrate_views
    from uwrange.synth.rig import rig_from_dict
    from uwrange.synth.truth import truth_air_calibration

    truth = json.loads(require(CALIB_DATA / "water" / "truth.json").read_text())
    views = exact_views(BOARD, truth, 0.1, seed=3)
    zhang = calibrate_views(views, medium="water", water_index=1.34, prune_k=None,
                            min_views=3).calibration
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    refractive = calibrate_refractive(views, air=air, glass_thickness_m=0.008).calibration
    return {"watercal": StereoPoints(zhang), "raytrace": StereoPoints(refractive)}


def _scene(name):
    d = require(CALIB_DATA / "scenes" / name)
    rig = rig_from_truth(read_truth(d))
    ids = cv2.imread(str(d / "ids.png"), cv2.IMREAD_UNCHANGED)
    depth = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED) * 1e-4
    inner = cv2.erode((ids == 1).astype(np.uint8), np.ones((25, 25), np.uint8)) > 0
    v, u = np.nonzero(inner)
    k = np.random.default_rng(1).choice(u.size, 24, replace=False)
    uv = np.stack([u[k], v[k]], axis=1).astype(np.float64)
    z = depth[v[k], u[k]]
    o, w, _ = rig.world_rays("left", uv)
    xyz = o + ((z - o[:, 2]) / w[:, 2])[:, None] * w
    return {"left": read_image(d / "left.jpg"), "right": read_image(d / "right.jpg"), "uv": uv,
            "xyz": xyz, "right_uv": rig.project("right", xyz)}


@pytest.mark.slow  # two calibrations (8 s), the raytrace tables (10 s) and 4 x 24 points
@pytest.mark.parametrize("name, point_tol, length_tol", [
    ("water_0.80", 0.002, 0.003), ("water_2.00", 0.003, 0.005)])
def test_points_and_lengths_on_the_bundled_scenes(calibrations, name, point_tol, length_tol):
    """The pipe's surface (textured, curved) at 0.8 and 2 m, JPEG pairs. Measured with the
    right points found (0.3-5 m searched): right points 0.07 px from the exact projection
    (median), 3D points within 0.13 % (watercal) and 0.06-0.09 % (raytrace) of their depth
    (median), lengths of 12 pairs of them within 0.05-0.08 % (median) and 0.2-0.3 % (worst).
    The tolerances are 1.5-3x those numbers."""
    s = _scene(name)
    for model, prep in calibrations.items():
        res = measure_points(s["left"], s["right"], prep.calibration, s["uv"],
                             min_distance_m=0.3, max_distance_m=5.0, prepared=prep)
        ok = np.array([p.checks.accepted for p in res])
        assert ok.mean() >= 0.8, [p.checks.reasons for p in res if not p.checks.accepted]
        px = np.linalg.norm(np.array([p.right_uv for p in res]) - s["right_uv"], axis=1)[ok]
        assert np.median(px) < 0.15 and np.percentile(px, 95) < 0.4
        xyz = np.array([p.xyz_m for p in res])
        rel = np.linalg.norm(xyz - s["xyz"], axis=1)[ok] / s["xyz"][ok, 2]
        assert np.median(rel) < point_tol, model
        errors = []
        for i in range(0, 24, 2):
            j = i + 1
            truth = np.linalg.norm(s["xyz"][i] - s["xyz"][j])
            if not (ok[i] and ok[j]) or truth < 0.05:
                continue
            errors.append(abs(np.linalg.norm(xyz[i] - xyz[j]) - truth) / truth)
        assert len(errors) >= 5 and np.median(errors) < length_tol, model


@pytest.mark.slow  # shares the calibrations of the test above
def test_the_refractive_calibrations_covariance_is_propagated_into_a_length(calibrations,
                                                                            monkeypatch):
    """A 0.88 m length at 2 m with exact pixels (click noise 0) and no per-end disparity term
    (``RAYTRACE_OWN_PER_RMS`` 0): its interval is then the calibration's alone (the raytrace
    error model: no scale term, the offset cancels in a length). 400 calibrations drawn from
    the adjustment's covariance (seeded) and the same raw pixels triangulated with each:
    measured, the lengths spread 0.43 mm for a propagated sigma of 0.45 mm (0.97); the test
    allows 15 %. The per-end term then adds a variance that grows as its constant squared."""
    from uwrange.calib.propagation import _points, _values
    import uwrange.points.precision as precision

    s = _scene("water_2.00")
    prep = calibrations["raytrace"]
    c = prep.calibration
    i, j = 0, 1

    def sigma_with(own_per_rms):
        monkeypatch.setattr(precision, "RAYTRACE_OWN_PER_RMS", own_per_rms)
        m = measure_length(s["left"], s["right"], c, s["uv"][i], s["uv"][j],
                           from_right_uv=s["right_uv"][i], to_right_uv=s["right_uv"][j],
                           click_noise_px=0.0, prepared=prep)
        return m.length_uncertainty_m / 1.959964

    v0, v1, v2 = (sigma_with(k) ** 2 for k in (0.0, 0.3, 0.6))
    assert v1 > v0 and (v2 - v0) == pytest.approx(4.0 * (v1 - v0), rel=1e-6)
    sigma = v0 ** 0.5
    assert sigma > 0
    base = _values(c)
    draws = np.random.default_rng(2).multivariate_normal(
        np.array([base[n] for n in c.parameter_names]), c.parameter_covariance, 400)
    raw_l = np.array([s["uv"][i], s["uv"][j]])
    raw_r = np.array([s["right_uv"][i], s["right_uv"][j]])
    lengths = []
    for theta in draws:
        x = _points({**base, **dict(zip(c.parameter_names, theta))}, c, raw_l, raw_r)
        lengths.append(np.linalg.norm(x[0] - x[1]))
    assert 0.85 <= np.std(lengths) / sigma <= 1.15
