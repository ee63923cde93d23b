"""The object test (stereo/objectness.py) on known geometry: synthetic coarse disparities,
a real SGBM match of a synthetic pair, and a bundled rendered scene."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.stereo.matching import MatcherConfig
from uwrange.stereo.objectness import (
    MIN_FRONT_SHARE,
    STEP_PX,
    ObjectEvidence,
    coarse_disparity,
    object_evidence,
)
from uwrange.stereo.texture import MIN_TEXTURE, textured

H, W = 120, 160
ROOT = Path(__file__).resolve().parents[1]


def _texture(seed: int = 0, shape=(H, W)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.uint8), (3, 3), 0)


def _noise(seed: int, sigma: float = 0.08, shape=(H, W)) -> np.ndarray:
    return np.random.default_rng(seed).normal(0.0, sigma, shape)


def _strip(x0: int, y0: int, x1: int, y1: int, shape=(H, W)) -> np.ndarray:
    m = np.zeros(shape, bool)
    m[y0:y1, x0:x1] = True
    return m


@pytest.fixture()
def wall():
    """A textured fronto-parallel wall at 10 coarse px (noise 0.08 px) and a pipe-like strip
    in front of it at 14 px."""
    pipe = _strip(70, 10, 82, 110)
    d = 10.0 + _noise(1)
    d[pipe] = 14.0 + _noise(2)[pipe]
    return d, pipe, _texture()


def test_pipe_in_front_of_a_wall_passes(wall):
    d, pipe, gray = wall
    ev = object_evidence(pipe, d, gray)
    assert ev.is_object and ev.verdict == "object"
    # every boundary piece off the image border is a front step of 4 px (band 0.75 px)
    assert ev.front_share == pytest.approx(1.0) and ev.back_share == 0.0
    assert ev.proud_px == pytest.approx(4.0, abs=0.05)
    assert ev.step_band_px == pytest.approx(STEP_PX)
    assert ev.valid_fraction == 1.0 and "depth step" in ev.reason


def test_a_patch_of_the_wall_fails(wall):
    d, pipe, gray = wall
    patch = _strip(20, 10, 32, 110)  # the pipe's shape, on the wall beside it
    ev = object_evidence(patch, d, gray)
    assert not ev.is_object and ev.verdict == "surface"
    assert ev.front_share == 0.0 and abs(ev.proud_px) < 0.05
    assert ev.reason.startswith("continuous with the surface behind it")


def test_a_floor_patch_fails_though_its_disparity_changes_across_it():
    # A slanted floor: d = 4 + 0.2 v (affine in the image, as every plane). Across a patch's
    # top edge the raw disparity falls by 0.2 px per row, 1.6 px between rim and ring: a
    # "step" twice the band that only the ring's plane takes out.
    vv = np.mgrid[0:H, 0:W][0]
    d = 4.0 + 0.2 * vv + _noise(3)
    patch = _strip(40, 40, 100, 70)
    ev = object_evidence(patch, d, _texture(4))
    assert not ev.is_object and ev.verdict == "surface"
    assert ev.front_share == 0.0 and ev.back_share == 0.0
    assert abs(ev.proud_px) < 0.05 and ev.background_spread_px < 0.2


def test_an_object_at_the_floors_depth_with_a_step_passes():
    # A box standing on the slanted floor: its disparity is the floor's at its base (row 90),
    # so its bottom edge is continuous; above, the floor behind it is farther.
    vv = np.mgrid[0:H, 0:W][0]
    d = 4.0 + 0.2 * vv + _noise(5)
    box = _strip(60, 50, 100, 91)
    d[box] = 4.0 + 0.2 * 90 + _noise(6)[box]
    ev = object_evidence(box, d, _texture(7))
    assert ev.is_object
    assert ev.front_share >= MIN_FRONT_SHARE and ev.front_share > ev.back_share
    assert ev.proud_px == pytest.approx(0.2 * (90 - 70), abs=0.3)  # median row of the box: 70


def test_a_hole_behind_its_surroundings_is_no_object(wall):
    # The disparity of the strip is *behind* the wall (a gap seen through): back steps only.
    d, pipe, gray = wall
    d = d.copy()
    d[pipe] = 7.0
    ev = object_evidence(pipe, d, gray)
    assert not ev.is_object and ev.back_share == pytest.approx(1.0) and ev.proud_px < 0


def test_a_target_against_open_water_passes():
    # Textureless water around the pipe; SGBM writes the pipe's disparity into it (its
    # smoothness term), which must not count as a surface continuous with the pipe.
    gray = np.full((H, W), 90, np.uint8)
    pipe = _strip(70, 10, 82, 110)
    gray[pipe] = _texture(8)[pipe]
    d = 14.0 + _noise(9)
    ev = object_evidence(pipe, d, gray)
    assert ev.is_object and ev.open_share == pytest.approx(1.0) and ev.front_share == 0.0
    assert math.isnan(ev.proud_px) and ev.ring_valid_fraction == 0.0
    assert "open water" in ev.reason


def test_textureless_blob_and_all_nan_are_undecided(wall):
    d, pipe, gray = wall
    flat = np.full_like(gray, 120)  # a blank wall: SGBM's disparities there are no measurement
    ev = object_evidence(pipe, d, flat)
    assert ev.verdict == "undecided" and not ev.is_object and ev.valid_fraction == 0.0
    ev = object_evidence(pipe, np.full((H, W), np.nan), gray)
    assert ev.verdict == "undecided" and not ev.is_object and math.isnan(ev.disparity_px)
    assert "cannot tell" in ev.reason


def test_empty_mask_is_undecided(wall):
    d, _, gray = wall
    ev = object_evidence(np.zeros((H, W), bool), d, gray)
    assert ev.verdict == "undecided" and not ev.is_object and ev.area_px == 0
    assert ev.reason == "empty mask: nothing to test"
    assert ev.to_dict()["proud_px"] is None  # NaN written as null


def test_masks_on_the_image_border(wall):
    d, pipe, gray = wall
    # The pipe cut by the top and bottom border: its sides still decide.
    cut = _strip(70, 0, 82, H)
    d2 = d.copy()
    d2[cut] = 14.0
    ev = object_evidence(cut, d2, gray)
    # 2 x 12 of the 260 contour pixels lie on the border
    assert ev.is_object and ev.border_share == pytest.approx(24 / 260) and ev.front_share == 1.0
    # A wall patch cut by the left border: a surface.
    ev = object_evidence(_strip(0, 30, 20, 90), d, gray)
    assert ev.verdict == "surface" and ev.border_share > 0.2
    # The whole frame: no outline off the border, nothing around it.
    ev = object_evidence(np.ones((H, W), bool), d, gray)
    assert ev.verdict == "undecided" and ev.boundary_pieces == 0 and ev.border_share == 1.0
    assert "nothing measurable around it" in ev.reason


def test_bad_inputs_raise(wall):
    d, pipe, gray = wall
    with pytest.raises(InputError, match="expected a 2-D mask"):
        object_evidence(pipe[None], d, gray)
    with pytest.raises(InputError, match="expected a 2-D mask"):
        object_evidence(np.zeros((0, 0), bool), np.zeros((0, 0)), np.zeros((0, 0)))
    with pytest.raises(InputError, match="of the coarse disparity's shape"):
        object_evidence(pipe[:, :-1], d, gray)
    with pytest.raises(InputError, match="of the coarse disparity's shape"):
        object_evidence(pipe, d, gray[:-1])


def test_evidence_is_frozen_and_serialisable(wall):
    d, pipe, gray = wall
    ev = object_evidence(pipe, d, gray)
    with pytest.raises(AttributeError):
        ev.is_object = False
    doc = ev.to_dict()
    assert doc["is_object"] is True and doc["verdict"] == "object"
    assert set(doc) == set(ObjectEvidence.__dataclass_fields__)


def test_textured_threshold():
    gray = np.full((40, 40), 100, np.uint8)
    gray[:, 20:] = _texture(1, (40, 20))
    t = textured(gray, 5)
    assert not t[:, :15].any() and t[:, 25:].all()
    assert MIN_TEXTURE == 0.375


def _pair_with_strip(disp_wall: int, disp_strip: int, strip: np.ndarray):
    """A textured wall at ``disp_wall`` px and a strip (its own texture) at ``disp_strip``."""
    wall, obj = _texture(11, (H, W + 64)), _texture(12, (H, W + 64))
    xs = np.arange(W)
    right = np.empty((H, W), np.uint8)
    left = np.empty((H, W), np.uint8)
    for y in range(H):
        left[y] = np.where(strip[y], obj[y, xs + 32], wall[y, xs + 32])
    # right[y, x] sees what left sees at x + d: the strip is drawn last (it is in front).
    for y in range(H):
        right[y] = wall[y, xs + 32 + disp_wall]
        on = np.zeros(W, bool)
        src = xs + disp_strip
        ok = src < W
        on[ok] = strip[y, src[ok]]
        right[y, on] = obj[y, xs[on] + 32 + disp_strip]
    return left, right


def test_coarse_disparity_of_a_real_match():
    """SGBM (the coarse pass's matcher) on a synthetic 1/4-size pair: a wall at 6 coarse px,
    a strip in front at 10; the strip passes, a patch of the wall fails."""
    strip = _strip(90, 15, 104, 105)
    left, right = _pair_with_strip(6, 10, strip)
    matcher = MatcherConfig(min_disparity=0, num_disparities=64, lr_check=False)
    d = coarse_disparity(left, right, matcher, 4)  # coarse range 0..15
    assert d.shape == (H, W) and d.dtype == np.float32
    inner = cv2.erode(strip.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    assert np.nanmedian(d[inner]) == pytest.approx(10.0, abs=0.1)
    assert np.nanmedian(d[:, 30:60]) == pytest.approx(6.0, abs=0.1)
    assert object_evidence(strip, d, left).is_object
    ev = object_evidence(_strip(40, 15, 54, 105), d, left)
    assert ev.verdict == "surface"
    # The ends of the coarse range are no measurement: the wall (6 px) lies below a range of
    # 8..24 coarse px, where SGBM puts most of it at the lower end; none of that is kept.
    near = MatcherConfig(min_disparity=32, num_disparities=64, lr_check=False)
    d = coarse_disparity(left, right, near, 4)
    finite = d[np.isfinite(d)]
    assert finite.size and finite.min() > 8 and finite.max() < 24


def test_coarse_disparity_when_nothing_can_match():
    left = _texture(1, (20, 24))
    matcher = MatcherConfig(min_disparity=160, num_disparities=64, lr_check=False)
    d = coarse_disparity(left, left, matcher, 4)  # coarse 40..: wider than the image
    assert d.shape == (20, 24) and np.isnan(d).all()


@pytest.mark.slow
def test_bundled_scene_truth_mask_passes_and_sand_patch_fails():
    """water_0.80 (rendered, true calibration): the pipe's truth mask is an object, a patch
    of the seabed is not (the water scene's set-up, its ray-traced maps, takes most of the
    10-25 s)."""
    scene = ROOT / "calib_data" / "scenes" / "water_0.80"
    if not (scene / "truth.json").is_file():
        pytest.skip("calib_data/scenes is not present")
    from uwrange.bench.objectness import _scene_pipeline, coarse_mask, coarse_pair
    from uwrange.calib.rectification import map_mask_to_rectified
    from uwrange.io.images import read_image

    pipe = _scene_pipeline(scene)
    pair = coarse_pair(pipe, read_image(scene / "left.jpg"), read_image(scene / "right.jpg"))
    truth = read_image(scene / "target_mask.png", mode="gray") > 0
    m = coarse_mask(map_mask_to_rectified(truth, pipe.rectification), pair.left_gray.shape)
    ev = object_evidence(m, pair.disparity_px, pair.left_gray)
    # measured: front 0.33, open 0.59, back 0.07, 15.3 px proud of the ring's plane
    assert ev.is_object and ev.front_share + ev.open_share > 0.8 and ev.proud_px > 10
    # a patch of the sand right of the pipe (coarse rows 170-210, below the horizon);
    # measured: all of it measurable, no step, -0.03 px from the ring's plane
    patch = np.zeros_like(m)
    patch[170:210, 250:300] = True
    ev = object_evidence(patch, pair.disparity_px, pair.left_gray)
    assert ev.verdict == "surface" and ev.valid_fraction > 0.9 and abs(ev.proud_px) < 0.3


# ----------------------------------------------------------------------------- the evaluation


def _case(image: str, confidence: float, set_name: str = "real"):
    from uwrange.bench.objectness import Case

    ev = object_evidence(np.zeros((4, 4), bool), np.zeros((4, 4)), np.zeros((4, 4), np.uint8))
    return Case(set_name, image, "model blob 1", "negative", ev, confidence, True, 1.0)


def test_confidence_threshold_is_fitted_on_half_the_images():
    from uwrange.bench.objectness import choose_threshold

    cases = [_case("a", 0.91), _case("a", 0.80), _case("b", 0.95), _case("c", 0.934),
             _case("d", 0.70)]
    threshold, fit, test = choose_threshold(cases)
    # images in name order, alternate: a, c fit (highest 0.934 -> 0.94); b, d test
    assert {c.image for c in fit} == {"a", "c"} and {c.image for c in test} == {"b", "d"}
    assert threshold == pytest.approx(0.94)
    assert sum(c.confidence >= threshold for c in test) == 1
    assert _case("x", 0.5).to_dict()["evidence"]["verdict"] == "undecided"


def test_distractor_patches_lie_inside_their_surface():
    from uwrange.bench.objectness import _patches, distractor_scenes

    region = np.zeros((120, 160), bool)
    region[20:100, 10:150] = True
    patches = _patches(region, np.random.default_rng(0), 4)
    assert len(patches) == 4
    inner = cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    for k, p in enumerate(patches):
        assert p.sum() >= 60 and not (p & ~inner).any()
        assert not any((p & q).any() for q in patches[:k])
    names = [name for name, _, _ in distractor_scenes()]
    assert len(names) == 6 and len(set(names)) == 6


def test_evaluation_refuses_a_missing_scenes_folder(tmp_path):
    from uwrange.bench.objectness import main
    from uwrange.errors import DatasetError

    with pytest.raises(DatasetError, match="expected a folder of rendered scenes"):
        main(["--scenes", str(tmp_path / "none"), "--cache", str(tmp_path / "cache")])


def test_background_plane_is_robust_and_handles_a_thin_strip():
    from uwrange.stereo.objectness import _robust_plane

    rng = np.random.default_rng(0)
    u, v = rng.uniform(0, 100, 400), rng.uniform(0, 80, 400)
    d = 0.05 * u - 0.1 * v + 7.0 + rng.normal(0, 0.05, 400)
    d[:40] += 6.0  # a tenth of the ring on a nearer object
    coef, spread = _robust_plane(u, v, d)
    assert coef == pytest.approx([0.05, -0.1, 7.0], abs=0.01) and spread < 0.1
    # a strip one pixel high: the slope across it is unknown, the line along it is kept
    u = np.arange(60.0)
    coef, _ = _robust_plane(u, np.full(60, 30.0), 0.2 * u + 1.0)
    assert coef[0] == pytest.approx(0.2) and coef[1] == pytest.approx(0.0, abs=1e-9)
    assert coef[0] * 10 + coef[1] * 30 + coef[2] == pytest.approx(3.0)
