"""The renderer: geometry, textures, truth, determinism, calib_data checks and bad input."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

from uwrange.calib.board import BoardSpec
from uwrange.cli import main
from uwrange.errors import InputError
from uwrange.synth.calibset import (
    BoardPose,
    board_corners_world,
    sample_board_poses,
)
from uwrange.synth.geometry import Box, Cylinder, Plane, Sphere
from uwrange.synth.render import Scene, render_stereo
from uwrange.synth.rig import default_rig, rig_from_dict
from uwrange.synth.bundle import write_sequence
from uwrange.synth.scenes import PipeSceneSpec, pipe_scene, random_target_scene, sequence_specs
from uwrange.synth.textures import MATERIALS, material_albedo

ORIGIN = np.zeros((1, 3))
FWD = np.array([[0.0, 0.0, 1.0]])


def test_intersections_known_distances():
    assert Plane(1, "sand", point=[0, 0, 2.0], normal=[0, 0, -1]).intersect(ORIGIN, FWD)[0] == pytest.approx(2.0)
    assert Sphere(1, "rock", centre=[0, 0, 3.0], radius=0.5).intersect(ORIGIN, FWD)[0] == pytest.approx(2.5)
    cyl = Cylinder(1, "rust", centre=[0, 0, 1.0], axis=[0, 1, 0], radius=0.1, length=1.0)
    assert cyl.intersect(ORIGIN, FWD)[0] == pytest.approx(0.9)
    box = Box(1, "metal", centre=[0, 0, 1.0], half_sizes=[0.1, 0.1, 0.2])
    assert box.intersect(ORIGIN, FWD)[0] == pytest.approx(0.8)
    # misses: beside the finite cylinder, and behind the ray origin
    assert np.isinf(cyl.intersect(np.array([[0.0, 0.8, 0.0]]), FWD)[0])
    assert np.isinf(Sphere(1, "rock", centre=[0, 0, -3.0], radius=0.5).intersect(ORIGIN, FWD)[0])


def test_cylinder_normal_points_out():
    cyl = Cylinder(1, "rust", centre=[0, 0, 1.0], axis=[0, 1, 0], radius=0.1, length=1.0)
    n, _ = cyl.surface(np.array([[0.0, 0.0, 0.9]]))
    assert np.allclose(n, [[0, 0, -1]])


def test_textures_are_seamless_and_deterministic():
    mat = MATERIALS["rust"]
    period = mat.TILE_PX * mat.TEXEL_M
    uv = np.array([[0.0123, 0.2], [0.0123 + period, 0.2 - 2 * period]])
    a = material_albedo("rust", uv)
    assert np.allclose(a[0], a[1], atol=1e-6)
    assert np.all((a >= 0) & (a <= 1))
    with pytest.raises(InputError, match="material"):
        material_albedo("gold", uv)


@pytest.fixture(scope="module")
def small_rig():
    return default_rig((320, 240), medium_index=1.34)


def test_truth_depth_of_a_wall_through_the_port(small_rig):
    wall = Plane(1, "wall", point=[0, 0, 1.25], normal=[0, 0, -1], is_target=True)
    pair = render_stereo(small_rig, Scene([wall], water="clear"), supersample=1)
    # Depth is Z in the physical left frame: the wall at Z = 1.25 m everywhere, through the
    # port and the pincushion, to float32 rounding.
    assert np.nanmax(np.abs(pair.depth_m - 1.25)) < 1e-6
    assert pair.target_mask.all() and pair.left.shape == (240, 320, 3)


def test_render_is_deterministic(small_rig):
    scene = pipe_scene(small_rig, PipeSceneSpec(0.8, "clear", seed=3))
    a = render_stereo(small_rig, scene, supersample=1, seed=5)
    b = render_stereo(small_rig, scene, supersample=1, seed=5)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.right, b.right)
    assert np.array_equal(a.depth_m, b.depth_m, equal_nan=True)
    # the pipe is aimed at the image centre with its front surface at the nominal 0.8 m
    # (2 mm: the pixel centres are 0.5 px off the aim point, the surface curves away)
    assert float(np.mean(a.depth_m[119:121, 159:161])) == pytest.approx(0.8, abs=0.002)


def test_right_image_is_consistent_with_truth(small_rig):
    """A point's left pixel and its exact right projection see the same surface colour."""
    wall = Plane(1, "rust", point=[0, 0, 0.9], normal=[0, 0, -1], is_target=True)
    pair = render_stereo(small_rig, Scene([wall], water="clear"), supersample=2, noise_sigma=0)
    uv_left = np.array([[100.0, 120.0], [200.0, 60.0]])
    o, d, _ = small_rig.world_rays("left", uv_left)
    points = o + d * ((0.9 - o[:, 2]) / d[:, 2])[:, None]
    uv_right = small_rig.project("right", points)
    for (ul, vl), (ur, vr) in zip(uv_left, uv_right):
        left_patch = pair.left[int(vl) - 1:int(vl) + 2, int(ul) - 1:int(ul) + 2].astype(float)
        right_patch = cv2.getRectSubPix(pair.right, (3, 3), (float(ur), float(vr))).astype(float)
        # textures are smooth at this scale; bilinear resampling of the right image
        assert np.abs(left_patch.mean(axis=(0, 1)) - right_patch.mean(axis=(0, 1))).max() < 12


def test_random_training_scene_has_a_target(small_rig):
    from uwrange.synth.render import render_truth

    hits = 0
    for seed in range(6):
        _, ids = render_truth(small_rig, random_target_scene(small_rig, seed))
        hits += (ids == 1).any()
    assert hits >= 5  # targets are aimed at the image; rarely fully occluded by clutter


def test_board_poses_stay_inside_both_images():
    rig = default_rig((640, 480), medium_index=1.34)
    spec = BoardSpec()
    for pose in sample_board_poses(rig, spec, 5, seed=1):
        corners = board_corners_world(spec, pose)
        for side in ("left", "right"):
            uv = rig.project(side, corners)
            assert np.all((uv >= 0) & (uv < [640, 480]))


def _centre_depth_m(spec, pose):
    centre_local = np.array([(spec.cols - 1) * spec.square_m / 2, (spec.rows - 1) * spec.square_m / 2, 0])
    return float((np.asarray(pose.R) @ centre_local + np.asarray(pose.t))[2])


def test_board_poses_follow_the_asked_distances_and_tilt():
    """Farther, more tilted views: the board centre's depth and the tilt stay in the asked range.

    The centre is put on the ray of an image point at ``dist`` along z from the ray's origin
    (in water, the port's outer face, a few cm at most from the camera), so its depth is
    within [near, far + 0.05 m]; the tilt is drawn as a rotation vector whose x and y parts
    are uniform in +-max_tilt, which cv2.Rodrigues gives back exactly.
    """
    rig = default_rig((640, 480), medium_index=1.34)
    spec = BoardSpec()
    poses = sample_board_poses(rig, spec, 12, seed=4, distance_range_m=(0.9, 1.5),
                               max_tilt_deg=45.0)
    depths = [_centre_depth_m(spec, p) for p in poses]
    assert min(depths) >= 0.9 and max(depths) <= 1.55
    assert max(depths) > 1.3  # the range is used, not only its near end
    tilts = np.rad2deg([np.abs(cv2.Rodrigues(np.asarray(p.R))[0].ravel()[:2]).max() for p in poses])
    assert tilts.max() <= 45.0 + 1e-9 and tilts.max() > 38.0  # beyond the default's 38 deg
    flat = sample_board_poses(rig, spec, 3, seed=4, distance_range_m=(0.9, 1.5), max_tilt_deg=0.0)
    for pose in flat:
        assert np.allclose(cv2.Rodrigues(np.asarray(pose.R))[0].ravel()[:2], 0.0)


def test_bad_synth_input():
    with pytest.raises(InputError, match="distance"):
        PipeSceneSpec(-1.0)
    with pytest.raises(InputError, match="radius"):
        PipeSceneSpec(1.0, radius_m=-0.1)
    with pytest.raises(InputError, match="cylinder radius"):
        Cylinder(1, "rust", radius=0.0)
    with pytest.raises(InputError, match="object ids"):
        Scene([Sphere(1, "rock"), Sphere(1, "rock")])
    with pytest.raises(InputError, match="water type"):
        Scene([Sphere(1, "rock")], water="mud")
    with pytest.raises(InputError, match="rig in water"):
        pipe_scene(default_rig((64, 48)), PipeSceneSpec(1.0, "clear"))
    with pytest.raises(InputError, match="too large"):
        sample_board_poses(default_rig((320, 240)), BoardSpec(10, 7, 0.2), 1, seed=0, max_tries=20)
    with pytest.raises(InputError, match="0 < near < far"):
        sample_board_poses(default_rig((320, 240)), BoardSpec(), 1, seed=0,
                           distance_range_m=(1.5, 0.7))
    with pytest.raises(InputError, match="0 < near < far"):
        sample_board_poses(default_rig((320, 240)), BoardSpec(), 1, seed=0,
                           distance_range_m=(0.0, 0.7))
    with pytest.raises(InputError, match="tilt within 0-80 deg"):
        sample_board_poses(default_rig((320, 240)), BoardSpec(), 1, seed=0, max_tilt_deg=85.0)
    with pytest.raises(InputError, match="at least 2 frames"):
        sequence_specs(PipeSceneSpec(1.0), frames=1, to_distance_m=1.0, to_aim_px=(0.5, 0.5))
    with pytest.raises(InputError, match="target distance in 0.15-20 m"):
        PipeSceneSpec(1.0, background_distance_m=30.0)
    with pytest.raises(InputError, match="at least one frame"):
        write_sequence("never_written", default_rig((64, 48)), [])


@pytest.mark.parametrize("args, needle", [
    (["synth", "scene", "OUT", "--distance", "1", "--water", "mud"], "--water"),
    (["synth", "scene", "OUT", "--distance", "-1"], "distance"),
    (["synth", "scene", "OUT", "--distance", "1", "--aim", "2,2"], "aim"),
    (["synth", "scene", "OUT", "--distance", "1", "--aim", "x"], "aim"),
    (["synth", "calib", "OUT", "--views", "0"], "--views"),
    (["synth", "calib", "OUT", "--square", "-5mm", "--views", "1"], "length"),
    (["synth", "calib", "OUT", "--bare", "--views", "1"], "--medium air"),
    (["synth", "calib", "OUT", "--views", "1", "--distance-range", "1.5,0.7"], "near < far"),
    (["synth", "calib", "OUT", "--views", "1", "--distance-range", "1"], "--distance-range"),
    (["synth", "calib", "OUT", "--views", "1", "--max-tilt", "90"], "board tilt"),
    (["synth", "sequence", "OUT", "--distance", "1", "--frames", "1"], "--frames"),
    (["synth", "sequence", "OUT", "--distance", "1", "--to-distance", "9"], "distance"),
    (["synth", "sequence", "OUT", "--distance", "1", "--to-aim", "0.5,1.5"], "aim"),
])
def test_cli_bad_input_one_line(tmp_path, args, needle):
    args = [str(tmp_path / "out") if a == "OUT" else a for a in args]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]
    assert not (tmp_path / "out").exists()


def test_cli_renders_a_small_scene(tmp_path):
    res = CliRunner().invoke(main, ["synth", "scene", str(tmp_path / "s"), "--distance", "0.6",
                                    "--width", "160", "--height", "120"])
    assert res.exit_code == 0, res.output
    truth = json.loads((tmp_path / "s" / "truth.json").read_text())
    assert truth["target"]["nominal_distance_m"] == 0.6
    depth = cv2.imread(str(tmp_path / "s" / "depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (120, 160)


def test_cli_renders_views_at_the_asked_distances(tmp_path):
    res = CliRunner().invoke(main, ["synth", "calib", str(tmp_path / "c"), "--medium", "air",
                                    "--views", "2", "--width", "160", "--height", "120",
                                    "--distance-range", "1.0,1.4", "--max-tilt", "45"])
    assert res.exit_code == 0, res.output
    truth = json.loads((tmp_path / "c" / "truth.json").read_text())
    spec = BoardSpec()
    for view in truth["views"]:
        pose = BoardPose(np.asarray(view["pose"]["R"]), np.asarray(view["pose"]["t"]))
        # In air the rays start at the centre of projection: the depth is the drawn distance.
        assert 1.0 - 1e-9 <= _centre_depth_m(spec, pose) <= 1.4 + 1e-9


def test_cli_renders_a_bare_lens_set(tmp_path):
    """``--bare``: the rig without its ports, in air; the corners are the bare lens's projection."""
    res = CliRunner().invoke(main, ["synth", "calib", str(tmp_path / "c"), "--medium", "air",
                                    "--bare", "--views", "1", "--width", "320", "--height", "240"])
    assert res.exit_code == 0, res.output
    truth = json.loads((tmp_path / "c" / "truth.json").read_text())
    assert truth["rig"]["port_left"] is None and truth["rig"]["port_right"] is None
    assert truth["medium"] == "air"
    view = truth["views"][0]
    pose = view["pose"]
    world = BoardSpec().object_points(np.float64) @ np.asarray(pose["R"]).T + np.asarray(pose["t"])
    bare, ported = rig_from_dict(truth["rig"]), default_rig((320, 240))
    corners = np.asarray(view["corners_left_px"])
    assert np.allclose(corners, bare.project("left", world), atol=1e-6)
    # Through its port in air (air-glass-air) the same board projects measurably elsewhere:
    # the plate moves off-axis rays by about t (1 - 1/n_g) tan(theta).
    assert np.abs(ported.project("left", world) - corners).max() > 0.05


# ------------------------------------------------------------------ on the bundled calib_data

@pytest.mark.parametrize("medium", ["air", "water"])
def test_detected_corners_match_analytic_projection(medium):
    from uwrange.calib.board import detect_corners

    folder = require(CALIB_DATA / medium / "truth.json").parent
    truth = json.loads((folder / "truth.json").read_text())
    errors = []
    for view in truth["views"][:3]:  # 3 views x 2 cameras x 70 corners keep the test fast
        for side in ("left", "right"):
            img = cv2.imread(str(folder / view[side]), cv2.IMREAD_GRAYSCALE)
            det = detect_corners(img, (10, 7))
            found = np.asarray(det.corners_px).reshape(-1, 2)
            exact = np.asarray(view[f"corners_{side}_px"])
            e = np.linalg.norm(found - exact, axis=1)
            e_rev = np.linalg.norm(found[::-1] - exact, axis=1)  # the detector may number from the far end
            errors.append(e if e.mean() < e_rev.mean() else e_rev)
    med = float(np.median(np.concatenate(errors)))
    assert med < 0.1, f"median corner error {med:.3f} px"  # the 0.1 px


def test_full_frame_sgbm_on_air_scene_within_1_percent():
    from uwrange.calib.rectification import build_rectification
    from uwrange.stereo.matching import MatcherConfig, match_stereo
    from uwrange.synth.truth import truth_air_calibration

    folder = require(CALIB_DATA / "scenes" / "air_0.87")
    rig = default_rig()
    rect = build_rectification(truth_air_calibration(rig))
    left = cv2.imread(str(folder / "left.jpg"), cv2.IMREAD_GRAYSCALE)
    right = cv2.imread(str(folder / "right.jpg"), cv2.IMREAD_GRAYSCALE)
    rl, rr = rect.rectify_pair(left, right)
    disp = match_stereo(rl, rr, MatcherConfig(min_disparity=32, num_disparities=112, lr_check=False)).disparity_px
    mask = cv2.imread(str(folder / "target_mask.png"), cv2.IMREAD_GRAYSCALE) > 0
    from uwrange.calib.rectification import map_mask_to_rectified

    mask_r = map_mask_to_rectified(mask, rect)
    z = rect.focal_px * abs(rect.baseline_m) / disp[mask_r & np.isfinite(disp)]
    truth = json.loads((folder / "truth.json").read_text())["target"]["median_depth_m"]
    assert abs(np.median(z) / truth - 1) < 0.01


@pytest.fixture(scope="module")
def plain_opencv_calibrations():
    """Plain OpenCV (SB detector, calibrateCamera, stereoCalibrate) on 12 views of each set."""
    out = {}
    for medium in ("air", "water"):
        folder = require(CALIB_DATA / medium / "truth.json").parent
        truth = json.loads((folder / "truth.json").read_text())
        obj = np.zeros((70, 3), np.float32)
        obj[:, :2] = np.mgrid[0:10, 0:7].T.reshape(-1, 2) * 0.022
        objs, pts_l, pts_r = [], [], []
        for view in truth["views"][:12]:
            found = []
            for side in ("left", "right"):
                img = cv2.imread(str(folder / view[side]), cv2.IMREAD_GRAYSCALE)
                ok, c = cv2.findChessboardCornersSB(img, (10, 7), flags=cv2.CALIB_CB_ACCURACY)
                found.append(c if ok else None)
            if found[0] is None or found[1] is None:
                continue
            # the SB detector may number a board from either end; make right follow left
            if np.linalg.norm(found[0][0] - found[1][0]) > np.linalg.norm(found[0][0] - found[1][-1]):
                found[1] = found[1][::-1].copy()
            objs.append(obj)
            pts_l.append(found[0])
            pts_r.append(found[1])
        size = (1280, 960)
        _, K1, D1, _, _ = cv2.calibrateCamera(objs, pts_l, size, None, None)
        _, K2, D2, _, _ = cv2.calibrateCamera(objs, pts_r, size, None, None)
        rms, K1, D1, K2, D2, R, T, _, _ = cv2.stereoCalibrate(
            objs, pts_l, pts_r, K1, D1, K2, D2, size, flags=cv2.CALIB_USE_INTRINSIC_GUESS)
        out[medium] = {"K1": K1, "K2": K2, "T": T.ravel(), "rms": rms, "views": len(objs),
                       "truth": truth}
    return out


@pytest.mark.slow
def test_plain_opencv_recovers_air_focal_and_water_ratio(plain_opencv_calibrations):
    air, water = plain_opencv_calibrations["air"], plain_opencv_calibrations["water"]
    K_true = np.array(air["truth"]["rig"]["left"]["K"])
    # the issue: air fx, fy within 0.3 % of truth (the plate in front of the lens shifts rays a
    # little: docs/optics.md §2j)
    assert abs(air["K1"][0, 0] / K_true[0, 0] - 1) < 0.003
    assert abs(air["K1"][1, 1] / K_true[1, 1] - 1) < 0.003
    # f_water / f_air within 0.5 % of the water index used to render (1.34)
    n_w = water["truth"]["water_index"]
    for k in ("K1", "K2"):
        ratio = water[k][0, 0] / air[k][0, 0]
        assert abs(ratio / n_w - 1) < 0.005, ratio


def test_cli_renders_a_moving_sequence(tmp_path):
    """Three frames of a pipe moving from 0.6 to 0.7 m and across the image, before one
    background: a folder stream and each frame's truth."""
    res = CliRunner().invoke(main, ["synth", "sequence", str(tmp_path / "q"), "--frames", "3",
                                    "--distance", "0.6", "--to-distance", "0.7",
                                    "--aim", "0.4,0.5", "--to-aim", "0.6,0.5",
                                    "--width", "160", "--height", "120"])
    assert res.exit_code == 0, res.output
    q = tmp_path / "q"
    assert sorted(p.name for p in (q / "left").iterdir()) == ["f0000.jpg", "f0001.jpg", "f0002.jpg"]
    assert len(list((q / "right").iterdir())) == 3
    truths = [json.loads((q / "frames" / f"f{k:04d}" / "truth.json").read_text()) for k in range(3)]
    assert [t["target"]["nominal_distance_m"] for t in truths] == pytest.approx([0.6, 0.65, 0.7])
    # The pipe moves right in the image; the seabed stays where it is.
    xs = [t["target"]["bbox_left_px"][0] for t in truths]
    assert xs[0] < xs[1] < xs[2]
    seabeds = [[o for o in t["scene"]["objects"] if o.get("name") == "seabed"][0] for t in truths]
    assert seabeds[0] == seabeds[1] == seabeds[2]
    assert truths[0]["scene"]["spec"]["background_distance_m"] == pytest.approx(0.65)
    first = cv2.imread(str(q / "left" / "f0000.jpg"))
    assert np.array_equal(first, cv2.imread(str(q / "frames" / "f0000" / "left.jpg")))
