"""The model's blobs must be objects: the object test and the confidence floor in `measure`.

The bundled segmenter fires on real photographs with no target (office walls, a monitor,
aloe leaves: docs/objectness.md). In `measure` each of its blobs is a reliable target only
when the stereo pair shows it to be an object (:mod:`uwrange.stereo.objectness`) and the
model is sure enough (``segmentation.min_confidence``); either failing leaves the blob
measured but unreliable, with the reason.
"""

import pytest

from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.io.images import read_image
from uwrange.pipeline.config import RunConfig, SegmentOptions
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline

from conftest import CALIB_DATA, SHARED_DATA, require

pytestmark = pytest.mark.slow  # the model on full scenes: ~10 s each on 2 cores


def _scene_pipeline(name, **seg):
    d = require(CALIB_DATA / "scenes" / name)
    p = Pipeline(truth_calibration(rig_from_truth(read_truth(d))),
                 RunConfig(min_distance_m=0.3, max_distance_m=3.0,
                           segmentation=SegmentOptions(**seg)))
    return p, read_image(d / "left.jpg"), read_image(d / "right.jpg")


def test_the_true_pipe_is_an_object_and_stays_reliable():
    """water_0.80: the pipe passes the object test (verdict and numbers in the result) and
    the confidence floor (0.994 against 0.97); its depth is the truth's to 0.1 %."""
    p, left, right = _scene_pipeline("water_0.80")
    res = p.measure_pair(left, right, MeasureRequest())
    (t,) = res.targets
    assert t.reliable and abs(t.depth_m / 0.8087 - 1) < 1e-3
    (ev,) = res.object_evidence
    assert ev["is_object"] and ev["verdict"] == "object"
    (c,) = res.confidences
    assert 0.97 <= c <= 1.0
    # Off, the test leaves no evidence and the same depth.
    off, _, _ = _scene_pipeline("water_0.80", object_test=False)
    res_off = off.measure_pair(left, right, MeasureRequest())
    assert res_off.object_evidence == () and res_off.targets[0].depth_m == t.depth_m


def test_a_blob_under_the_confidence_floor_is_measured_but_unreliable():
    p, left, right = _scene_pipeline("water_0.80", min_confidence=0.999)
    (t,) = p.measure_pair(left, right, MeasureRequest()).targets
    assert not t.reliable and "the model is not sure" in t.reason and "--target-at" in t.reason
    assert abs(t.depth_m / 0.8087 - 1) < 1e-3  # still measured


def test_real_chessboard_pairs_give_no_reliable_target():
    """OpenCV's real chessboard pairs (an office, no target), with OpenCV's own published
    calibration read by `uwrange import`'s reader: the model fires on walls and a monitor,
    and no blob comes out reliable; with the confidence floor off, the object test still
    calls some of them surfaces, and every blob that run keeps is one the object test calls an
    object (it stands proud of what is behind it: there the floor is what refuses it)."""
    from uwrange.calib.imports import import_calibration

    folder = require(SHARED_DATA / "opencv-stereo-chessboard")
    calib = import_calibration([folder / "intrinsics.yml", folder / "extrinsics.yml"], "opencv",
                               image_size=(640, 480), unit_m=0.025).calibration
    both = Pipeline(calib, RunConfig(min_distance_m=0.15, max_distance_m=5.0))
    geometry_only = Pipeline(calib, RunConfig(min_distance_m=0.15, max_distance_m=5.0,
                                              segmentation=SegmentOptions(min_confidence=0.0)),
                             segmenter=both.segmenter)
    surfaces = 0
    for name in ("left01.jpg", "left03.jpg", "left07.jpg"):
        left, right = read_image(folder / name), read_image(folder / name.replace("left", "right"))
        res = both.measure_pair(left, right, MeasureRequest())
        assert res.targets, f"{name}: the model no longer fires here; pick another pair"
        assert not any(t.reliable for t in res.targets), name
        assert all("the model is not sure" in t.reason or "periodic" in t.reason
                   or "valid target pixels" in t.reason for t in res.targets), name
        alone = geometry_only.measure_pair(left, right, MeasureRequest())
        verdicts = [e["verdict"] for e in alone.object_evidence]
        assert len(verdicts) == len(alone.targets)
        surfaces += verdicts.count("surface")
        assert all(v == "object" for t, v in zip(alone.targets, verdicts) if t.reliable), name
    # measured with version 0.4 of the model: 2 surfaces among the 6 blobs of these pairs
    # (left03 and left07: walls behind the board)
    assert surfaces >= 1
