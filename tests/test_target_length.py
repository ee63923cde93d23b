"""The automatic length and width of a segmented target (uwrange.stereo.target_length), on
rendered objects of known size: the renderer's truth depth gives each pixel's 3D point."""

from __future__ import annotations

import numpy as np
import pytest

from uwrange.errors import InputError, NoTargetError
from uwrange.stereo.target_length import MIN_POINTS, target_length
from uwrange.synth.geometry import Cylinder, Plane
from uwrange.synth.lengths import Ellipsoid
from uwrange.synth.render import Scene, render_truth
from uwrange.synth.rig import default_rig


@pytest.fixture(scope="module")
def rig_rays():
    rig = default_rig((640, 480)).in_medium(1.34)
    w, h = rig.left.image_size
    v, u = np.mgrid[0:h, 0:w]
    o, d, _ = rig.world_rays("left", np.stack([u.ravel(), v.ravel()], 1).astype(float))
    return rig, o, d


def _points(rig_rays, depth):
    rig, o, d = rig_rays
    w, h = rig.left.image_size
    z = depth.ravel().astype(np.float64)
    return (o + d * ((z - o[:, 2]) / d[:, 2])[:, None]).reshape(h, w, 3)


def _measure(rig_rays, obj):
    rig = rig_rays[0]
    seabed = Plane(9, "sand", point=np.array([0.0, 0.0, 3.0]), normal=np.array([0.0, 0.0, -1.0]))
    depth, ids = render_truth(rig, Scene([obj, seabed], water="clear"))
    return target_length(ids == 1, _points(rig_rays, depth)), ids == 1


def _axis(angle_deg):
    th = np.deg2rad(angle_deg)
    return np.array([np.cos(th), 0.1, np.sin(th)])


# Fully visible pipes at 1 m, 0-40 degrees to the image plane: the length is the axial extent
# of the visible surface (end caps included), the width the silhouette at the middle; pixel
# centres sample the silhouette up to half a pixel inside it on each side (0.6 % of 2r here).
@pytest.mark.parametrize("angle_deg", [0.0, 20.0, 40.0])
def test_pipe_length_and_diameter_within_one_percent(rig_rays, angle_deg):
    pipe = Cylinder(1, "rust", centre=np.array([0.02, 0.0, 1.0]), axis=_axis(angle_deg),
                    radius=0.05, length=0.6, is_target=True)
    r, mask = _measure(rig_rays, pipe)
    assert r.length_m == pytest.approx(0.6, rel=0.01)
    assert r.width_m == pytest.approx(0.10, rel=0.01)
    assert not r.lower_bound
    # Only the near half of the pipe and one cap are seen: the points' principal axis leans
    # toward them (measured 1.6 degrees at 40 degrees).
    axis = _axis(angle_deg) / np.linalg.norm(_axis(angle_deg))
    assert abs(float(np.dot(r.axis, axis))) > np.cos(np.deg2rad(2.0))
    # The end pixels are target pixels, the ends 3D points of the target's surface.
    for u, v in r.ends_px:
        assert mask[int(v), int(u)]
    assert np.linalg.norm(np.subtract(*r.ends_xyz_m)) >= r.length_m


@pytest.mark.parametrize("angle_deg", [0.0, 20.0])
def test_fish_body_length_within_one_percent(rig_rays, angle_deg):
    a = _axis(angle_deg) / np.linalg.norm(_axis(angle_deg))
    n = np.array([0.0, 0.0, -1.0]) + a[2] * a
    n /= np.linalg.norm(n)
    body = Ellipsoid(1, "sand", centre=np.array([0.0, 0.0, 1.0]),
                     rotation=np.stack([a, np.cross(n, a), n], 1),
                     semi_axes=np.array([0.3, 0.07, 0.04]), is_target=True)
    r, _ = _measure(rig_rays, body)
    assert r.length_m == pytest.approx(0.6, rel=0.01)
    assert r.width_m == pytest.approx(0.14, rel=0.01)


def test_cut_by_the_border_is_a_lower_bound(rig_rays):
    pipe = Cylinder(1, "rust", centre=np.array([0.4, 0.0, 1.0]), axis=_axis(0.0), radius=0.05,
                    length=0.6, is_target=True)
    r, mask = _measure(rig_rays, pipe)
    assert mask[:, -1].any() and r.lower_bound
    assert r.length_m < 0.6 * 0.95


def test_flying_pixels_behind_the_silhouette_are_dropped(rig_rays):
    pipe = Cylinder(1, "rust", centre=np.array([0.0, 0.0, 1.0]), axis=_axis(0.0), radius=0.05,
                    length=0.6, is_target=True)
    rig = rig_rays[0]
    seabed = Plane(9, "sand", point=np.array([0.0, 0.0, 3.0]), normal=np.array([0.0, 0.0, -1.0]))
    depth, ids = render_truth(rig, Scene([pipe, seabed], water="clear"))
    mask = ids == 1
    # A ring of mask pixels just outside the pipe takes the seabed's depth (a matcher's
    # silhouette error): without the rejection the axis and the width would follow them.
    import cv2

    ring = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool) & ~mask
    r = target_length(mask | ring, _points(rig_rays, depth))
    assert r.length_m == pytest.approx(0.6, rel=0.01)
    assert r.width_m == pytest.approx(0.10, rel=0.03)


def test_bad_input():
    mask = np.ones((10, 10), bool)
    with pytest.raises(InputError, match="expected a mask"):
        target_length(mask, np.zeros((10, 10, 2)))
    with pytest.raises(InputError, match="middle_band"):
        target_length(mask, np.zeros((10, 10, 3)), middle_band=0.0)
    pts = np.full((10, 10, 3), np.nan)
    pts[0, : MIN_POINTS - 1] = 1.0
    with pytest.raises(NoTargetError, match=f"at least {MIN_POINTS}"):
        target_length(mask, pts)


def test_json_record(rig_rays):
    pipe = Cylinder(1, "rust", centre=np.array([0.0, 0.0, 1.0]), axis=_axis(0.0), radius=0.05,
                    length=0.4, is_target=True)
    r, _ = _measure(rig_rays, pipe)
    doc = r.to_json()
    assert doc["length_m"] == r.length_m and doc["lower_bound"] is False
    assert len(doc["ends_px"]) == 2 and len(doc["width_ends_xyz_m"][0]) == 3


def test_measure_reports_the_pipe_s_axis_and_diameter():
    """`measure` on water_0.80 (truth mask): the pipe leaves the image, so its length is a
    lower bound; its axis is the rendered cylinder's within 2 degrees and its width (the
    diameter, 100 mm) within 3 % (the silhouette is fattened by the matcher's block at the
    outline; measured +1.6 %). A large target is sampled on a grid (here every 3rd pixel)."""
    import json

    from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
    from uwrange.io.images import read_image
    from uwrange.pipeline.config import RunConfig
    from uwrange.pipeline.request import MeasureRequest, TargetSource
    from uwrange.pipeline.run import Pipeline

    from conftest import CALIB_DATA, require

    d = require(CALIB_DATA / "scenes" / "water_0.80")
    truth = read_truth(d)
    p = Pipeline(truth_calibration(rig_from_truth(truth)), RunConfig(min_distance_m=0.3,
                                                                     max_distance_m=3.0))
    res = p.measure_pair(read_image(d / "left.jpg"), read_image(d / "right.jpg"),
                         MeasureRequest(source=TargetSource("mask", mask_path=d / "target_mask.png")))
    (length,) = res.target_lengths
    pipe = next(o for o in json.loads((d / "truth.json").read_text())["scene"]["objects"]
                if o.get("is_target"))
    cos = abs(float(np.dot(length.axis, pipe["axis"])))
    assert np.degrees(np.arccos(min(1.0, cos))) < 2.0
    assert length.lower_bound and length.length_m > 0.5
    assert abs(length.width_m / (2 * pipe["radius"]) - 1) < 0.03
    assert all(0 <= u < 1280 and 0 <= v < 960 for u, v in length.ends_px)
