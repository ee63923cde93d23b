"""The held-out report's pieces (training/heldout.py, samples.scene_tags): known answers.

The report itself runs a model on hundreds of renders (minutes); these tests check what it
is built from on scenes and masks whose answer is known by construction.
"""

import numpy as np

from uwrange.synth.geometry import Cylinder
from uwrange.synth.render import Scene
from uwrange.training.heldout import (
    LAB_TEST_SEED_OFFSET,
    TEST_SEED_OFFSET,
    _dataset_iou,
    suim_class_mask,
)
from uwrange.training.samples import LAB_VALIDATION_SEED_OFFSET, VALIDATION_SEED_OFFSET, scene_tags


def _pipe(axis, centre, object_id=1):
    return Cylinder(object_id, "rust", centre=np.array(centre, float), axis=np.array(axis, float),
                    radius=0.05, length=1.0, is_target=True)


def test_scene_tags_from_known_geometry():
    # A pipe across the view at 3 m in turbid water: far, horizontal, turbid.
    assert scene_tags(Scene([_pipe([1, 0, 0], [0, 0, 3.0])], water="turbid")) == (
        "turbid", "far", "horizontal")
    # A vertical pile at 1 m in air: only air.
    assert scene_tags(Scene([_pipe([0, 1, 0], [0, 0, 1.0])], water="air")) == ("air",)
    # A pipe running away from the camera: its image points at the vanishing point (the
    # image centre), so at x = 0.5 z it runs along the image's x axis (image direction
    # (-0.5, 0)) and at y = 0.5 z along its y axis (0, -0.5).
    assert "horizontal" in scene_tags(Scene([_pipe([0, 0, 1], [0.5, 0, 1.0])], water="clear"))
    assert "horizontal" not in scene_tags(Scene([_pipe([0, 0, 1], [0, 0.5, 1.0])], water="clear"))
    # 30 deg in the image is the limit: 25 deg in, 35 deg out.
    for deg, inside in ((25, True), (35, False)):
        a = [np.cos(np.radians(deg)), np.sin(np.radians(deg)), 0]
        assert ("horizontal" in scene_tags(Scene([_pipe(a, [0, 0, 1.0])]))) is inside


def test_test_seeds_are_apart_from_training_and_validation_seeds():
    # Training seeds start at 0 (at most 1e6 by train.py's check), validation at 1e6 and
    # 1.5e6 with a few hundred each: the test offsets lie beyond all of them.
    assert TEST_SEED_OFFSET > LAB_VALIDATION_SEED_OFFSET + 100_000 > VALIDATION_SEED_OFFSET
    assert LAB_TEST_SEED_OFFSET - TEST_SEED_OFFSET >= 100_000


def test_suim_class_mask_reads_the_colour_code():
    mask = np.zeros((2, 3, 3), np.uint8)  # BGR
    mask[0, 0] = (0, 0, 255)       # RGB 100: robot
    mask[0, 1] = (255, 255, 0)     # RGB 011: wreck
    mask[0, 2] = (255, 0, 0)       # RGB 001: diver
    mask[1, 0] = (0, 0, 130)       # robot, above the 128 threshold
    np.testing.assert_array_equal(suim_class_mask(mask, (1, 0, 0)), [[1, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(suim_class_mask(mask, (0, 1, 1)), [[0, 1, 0], [0, 0, 0]])


def test_dataset_iou_weighs_pixels_not_images():
    big_t = np.ones((10, 10), bool)
    big_p = big_t.copy()
    big_p[:, 0] = False                      # 90 / 100
    small_t = np.zeros((10, 10), bool)
    small_t[0, 0] = True
    small_p = np.zeros((10, 10), bool)       # 0 / 1
    assert abs(_dataset_iou([big_p, small_p], [big_t, small_t]) - 90 / 101) < 1e-12
    assert _dataset_iou([small_t & False], [small_t & False]) == 1.0


def test_stereo_negatives_list_and_count(tmp_path):
    """The 16-image layout of ../shared/data rebuilt with flat grey images: every image is
    listed in order and the bundled model marks nothing on a flat image (fires on 0)."""
    import cv2
    import pytest

    from uwrange.errors import DatasetError
    from uwrange.models import DEFAULT_MODEL_PATH
    from uwrange.segment.onnx import Segmenter
    from uwrange.training.heldout import real_stereo_scores, stereo_left_images

    with pytest.raises(DatasetError, match="expected the OpenCV chessboard"):
        real_stereo_scores(Segmenter(DEFAULT_MODEL_PATH), tmp_path)
    grey = np.full((240, 320, 3), 128, np.uint8)
    (tmp_path / "opencv-stereo-chessboard").mkdir()
    for name in ("left02.jpg", "left01.jpg", "right01.jpg"):
        cv2.imwrite(str(tmp_path / "opencv-stereo-chessboard" / name), grey)
    (tmp_path / "middlebury2006" / "Baby").mkdir(parents=True)
    cv2.imwrite(str(tmp_path / "middlebury2006" / "Baby" / "left.png"), grey)
    files = stereo_left_images(tmp_path)
    assert [f.relative_to(tmp_path).as_posix() for f in files] == [
        "opencv-stereo-chessboard/left01.jpg", "opencv-stereo-chessboard/left02.jpg",
        "middlebury2006/Baby/left.png"]
    got = real_stereo_scores(Segmenter(DEFAULT_MODEL_PATH), tmp_path)
    assert got["images"] == 3 and got["fired"] == 0 and got["blobs"] == 0
    assert [r["image"] for r in got["per_image"]] == ["left01", "left02", "Baby"]
    assert got["mean_marked_percent"] == 0.0 and got["mean_blob_confidence"] is None


def test_test_split_cache_gives_back_the_same_samples(tmp_path, monkeypatch):
    """A second model's report reads the rendered test split back: same images, labels, tags,
    seeds; the renderer runs once. (Samples are built here from their seeds so the test does
    not spend seconds rendering; render_samples itself is tested in test_training.py.)"""
    import uwrange.training.heldout as heldout
    from uwrange.training.samples import Sample

    calls = []

    def fake_render(args, workers):
        calls.append(len(args))
        return [Sample(np.full((240, 320, 3), seed % 251, np.uint8),
                       (np.arange(240 * 320).reshape(240, 320) % (2 + k) == 0).astype(np.uint8),
                       seed, ("lab",) if family == "lab" else ("air", "horizontal")[: k + 1])
                for k, (seed, _, _, family) in enumerate(args)]

    monkeypatch.setattr(heldout, "render_samples", fake_render)
    first = heldout.test_samples(2, 1, workers=1, cache=tmp_path)
    (cached,) = tmp_path.glob("test-v*-3000000-2-3500000-1.npz")
    again = heldout.test_samples(2, 1, workers=1, cache=tmp_path)
    assert calls == [3]
    assert [s.seed for s in again] == [3_000_000, 3_000_001, 3_500_000]
    assert [s.tags for s in again] == [("air",), ("air", "horizontal"), ("lab",)]
    assert all(np.array_equal(a.image, b.image) and np.array_equal(a.labels, b.labels)
               for a, b in zip(first, again))
    assert cached.stat().st_size > 0
