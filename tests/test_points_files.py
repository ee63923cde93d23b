"""Points files (uwrange.points.files): the uwrange CSVs and VIAME/DIVE CSV in, bad rows
reported and the rest read; CSV and JSON Lines out, whole or not at all."""

import csv
import dataclasses
import json
import math

import pytest

from uwrange.errors import InputError
from uwrange.points import Checks, LengthMeasurement, PointMeasurement
from uwrange.points.files import (
    LENGTH_CSV_COLUMNS,
    POINT_CSV_COLUMNS,
    pair_viame_right,
    read_length_rows,
    read_point_rows,
    write_jsonl,
    write_lengths_csv,
    write_points_csv,
)

LENGTHS_CSV = """frame,label,from_u,from_v,to_u,to_v,from_right_u,from_right_v,to_right_u,to_right_v
0,bar,100,200,300,210,,,,
,fish 2,10.5,20.25,30,40,5,20,25,40
1,typo,10,2x0,30,40,,,,
2,half,10,20,30,40,5,,,
-1,neg,10,20,30,40,,,,

3,inf,inf,20,30,40,,,,
"""

# VIAME / DIVE detection CSV, as DIVE exports it: comments, a head/tail pair per fish.
VIAME_CSV = ("# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame "
             "Identifier,4-7: Img-bbox(TL_x,TL_y,BR_x,BR_y),8: Detection or Length Confidence,"
             "9: Target Length (0 or -1 if invalid),10-11+: Repeated Species,Confidence Pairs "
             "or Attributes\n") + """# metadata,fps: 10
0,left_0001.png,0,88,100,240,160,1.0,-1,snapper,0.9,(kp) head 100.5 130,(kp) tail 230 140.25
1,left_0001.png,0,300,300,400,360,1.0,-1,bream,0.8,(kp) head 310 320
2,left_0002.png,1,10,10,50,50,1.0,-1,snapper,1.0,(kp) tail 12 40,(kp) head 48 20
3,left_0002.png,1,10,10
"""


def test_uwrange_lengths_csv_reads_good_rows_and_reports_bad_ones(tmp_path):
    f = tmp_path / "l.csv"
    f.write_text(LENGTHS_CSV)
    rows, errors = read_length_rows(f)
    assert [(r.line, r.frame, r.label) for r in rows] == [(2, 0, "bar"), (3, 0, "fish 2")]
    assert rows[0].from_uv == (100.0, 200.0) and rows[0].from_right_uv is None
    assert rows[1].from_uv == (10.5, 20.25) and rows[1].to_right_uv == (25.0, 40.0)
    msgs = {e.line: e.message for e in errors}
    assert set(msgs) == {4, 5, 6, 8}
    assert "number in column from_v, got '2x0'" in msgs[4]
    assert "both from_right_u and from_right_v or neither" in msgs[5]
    assert "frame index" in msgs[6] and "finite number in column from_u" in msgs[8]
    assert str(errors[0]).startswith("line 4: ")


def test_viame_dive_csv_gives_one_length_per_head_and_tail(tmp_path):
    f = tmp_path / "dive.csv"
    f.write_text(VIAME_CSV)
    rows, errors = read_length_rows(f)            # auto: the (kp) keypoints tell
    assert [(r.frame, r.label, r.from_uv, r.to_uv) for r in rows] == [
        (0, "0:snapper", (100.5, 130.0), (230.0, 140.25)),
        (1, "2:snapper", (48.0, 20.0), (12.0, 40.0))]
    assert [e.line for e in errors] == [4, 6]
    assert "a (kp) head and a (kp) tail keypoint, got (kp) head" in errors[0].message
    assert "at least 10 columns" in errors[1].message
    assert read_length_rows(f, fmt="viame")[0] == rows


#: The right camera's file of VIAME_CSV's detections: track 0 on frame 0 (paired), track 2
#: twice on frame 1 (not paired), track 7 with no left detection, and a line without a tail.
VIAME_RIGHT_CSV = """# right camera
0,right_0001.png,0,60,100,200,160,1.0,-1,snapper,0.9,(kp) head 70.5 130.5,(kp) tail 199 140
2,right_0002.png,1,10,10,50,50,1.0,-1,snapper,1.0,(kp) head 30 20,(kp) tail 1 40
2,right_0002.png,1,10,10,50,50,1.0,-1,snapper,1.0,(kp) head 31 20,(kp) tail 2 40
7,right_0002.png,1,10,10,50,50,1.0,-1,snapper,1.0,(kp) head 5 5,(kp) tail 9 9
8,right_0002.png,1,10,10,50,50,1.0,-1,snapper,1.0,(kp) head 5 5
"""


def test_the_right_cameras_viame_file_gives_the_right_ends_by_track_and_frame(tmp_path):
    left, right = tmp_path / "left.csv", tmp_path / "right.csv"
    left.write_text(VIAME_CSV)
    right.write_text(VIAME_RIGHT_CSV)
    rows, _ = read_length_rows(left)
    paired, errors, unpaired = pair_viame_right(rows, right)
    assert [(r.label, r.from_right_uv, r.to_right_uv) for r in paired] == [
        ("0:snapper", (70.5, 130.5), (199.0, 140.0)),   # head -> from, tail -> to
        ("2:snapper", None, None)]                       # twice in the right file: found
    assert [r.from_uv for r in paired] == [r.from_uv for r in rows]
    assert [(str(e).split(":")[0], e.line) for e in errors] == [("right line 6", 6),
                                                                 ("right line 5", 5)]
    assert "a (kp) head and a (kp) tail" in errors[0].message
    assert "to have track 7 on frame 1, got none" in errors[1].message
    (u,) = unpaired
    assert u.line == 3 and "track 2 on frame 1 in the right camera's file, got 2 (lines 3, 4)" \
        in u.message and "the right ends are found" in u.message


def test_a_right_viame_file_without_a_detection_raises(tmp_path):
    left, right = tmp_path / "left.csv", tmp_path / "right.csv"
    left.write_text(VIAME_CSV)
    right.write_text("# nothing\n3,right_0002.png,1,10,10\n")
    rows, _ = read_length_rows(left)
    with pytest.raises(InputError, match="readable detection with a head and a tail in the "
                                         "right camera's file .*right.csv, got none"):
        pair_viame_right(rows, right)


def test_points_csv(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("frame,label,u,v,right_u,right_v\n0,a,1,2,,\n0,b,3,4,5,6\n0,c,x,4,,\n")
    rows, errors = read_point_rows(f)
    assert [(r.label, r.uv, r.right_uv) for r in rows] == [("a", (1.0, 2.0), None),
                                                          ("b", (3.0, 4.0), (5.0, 6.0))]
    assert [e.line for e in errors] == [4]


@pytest.mark.parametrize("text, fmt, message", [
    ("u,v\n1,2\n", "csv", "columns frame,label,from_u,from_v,to_u,to_v"),
    ("", "auto", "header \\(none\\)"),
    ("frame,label,from_u,from_v,to_u,to_v\n0,a,x,1,2,3\n", "auto", "at least one readable length"),
    ("# only comments\n", "viame", "at least one readable length"),
    ("frame,label,from_u,from_v,to_u,to_v\n", "cvat", "format in"),
])
def test_bad_points_files_raise(tmp_path, text, fmt, message):
    f = tmp_path / "bad.csv"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        read_length_rows(f, fmt=fmt)


def test_unreadable_points_files_raise(tmp_path):
    with pytest.raises(InputError, match="a points file at .*missing.csv, got nothing there"):
        read_length_rows(tmp_path / "missing.csv")
    with pytest.raises(InputError, match="got a folder"):
        read_point_rows(tmp_path)
    b = tmp_path / "binary.csv"
    b.write_bytes(b"\xff\xfe\x00\x81garbage")
    with pytest.raises(InputError, match="UTF-8 text points file"):
        read_length_rows(b)
    p = tmp_path / "p.csv"
    p.write_text("frame,label,u\n0,a,1\n")
    with pytest.raises(InputError, match="missing v"):
        read_point_rows(p)
    p.write_text("frame,label,u,v\n0,a,1,z\n")
    with pytest.raises(InputError, match="at least one readable point"):
        read_point_rows(p)


def _point(z):
    return PointMeasurement(left_uv=(1.0, 2.0), right_uv=(0.5, 2.0), right_found=True,
                            xyz_m=(0.0, 0.0, z), depth_m=z, range_m=z, miss_m=1e-4,
                            match_score=0.97, ambiguity=0.3, epipolar_residual_px=None,
                            xyz_cov_m2=((1e-6, 0, 0), (0, 1e-6, 0), (0, 0, 1e-6)),
                            uncertainty_m=0.002, checks=Checks.of([]))


def test_results_files_are_written_whole(tmp_path):
    far = dataclasses.replace(_point(1.2), calibrated_depths="farther")
    m = LengthMeasurement(ends=(_point(1.0), far), length_m=0.2,
                          length_uncertainty_m=0.003, uncertainty_confidence=0.95,
                          direction_deg=90.0, checks=Checks.of(["precision", "direction"]),
                          label="a,b")
    out = write_lengths_csv(tmp_path / "lengths.csv", [(3, m)])
    rows = list(csv.reader(out.open()))
    assert tuple(rows[0]) == LENGTH_CSV_COLUMNS and len(rows) == 2
    rec = dict(zip(rows[0], rows[1]))
    assert rec["frame"] == "3" and rec["label"] == "a,b" and rec["accepted"] == "false"
    assert rec["reasons"] == "precision; direction" and float(rec["to_z_m"]) == 1.2
    assert rec["from_epipolar_residual_px"] == ""
    # Where the ends lie against the calibration's boards: last, empty when not known.
    assert rows[0][-2:] == ["from_calibrated_depths", "to_calibrated_depths"]
    assert rec["from_calibrated_depths"] == "" and rec["to_calibrated_depths"] == "farther"
    pts = write_points_csv(tmp_path / "points.csv", [(0, None, _point(1.0))])
    assert tuple(next(csv.reader(pts.open()))) == POINT_CSV_COLUMNS
    jl = write_jsonl(tmp_path / "x.jsonl", [{"a": 1}, {"b": None}])
    assert [json.loads(x) for x in jl.read_text().splitlines()] == [{"a": 1}, {"b": None}]
    with pytest.raises(ValueError):
        write_jsonl(tmp_path / "y.jsonl", [{"a": math.nan}])
    assert not (tmp_path / "y.jsonl").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lengths.csv", "points.csv", "x.jsonl"]


LABELME = {
    "version": "5.4.1", "imagePath": "left_0001.png", "imageHeight": 480, "imageWidth": 640,
    "shapes": [
        {"label": "snapper", "points": [[100.5, 130], [230, 140.25]], "shape_type": "line"},
        {"label": "outline", "points": [[1, 1], [5, 1], [5, 5]], "shape_type": "polygon"},
        {"label": "bar", "points": [[10, 20], [30, 40]], "shape_type": "linestrip"},
        {"label": "bent", "points": [[10, 20], [30, 40], [50, 60]], "shape_type": "linestrip"},
        {"label": "mark", "points": [[12, 34]], "shape_type": "point"},
        {"label": "bad", "points": [["x", 34]], "shape_type": "point"},
        {"label": "short", "points": [[7]], "shape_type": "point"},
    ]}


def test_labelme_lines_are_lengths_and_points_are_points(tmp_path):
    f = tmp_path / "left_0001.json"
    f.write_text(json.dumps(LABELME))
    rows, errors = read_length_rows(f)          # auto: a JSON document with shapes
    assert [(r.where, r.label, r.from_uv, r.to_uv) for r in rows] == [
        ("shape 1", "snapper", (100.5, 130.0), (230.0, 140.25)),
        ("shape 3", "bar", (10.0, 20.0), (30.0, 40.0))]
    assert [str(e) for e in errors] == ["shape 4: expected a line of 2 point(s), got 3"]
    points, perrors = read_point_rows(f)
    assert [(p.where, p.label, p.uv) for p in points] == [("shape 5", "mark", (12.0, 34.0))]
    assert [e.line for e in perrors] == [6, 7] and "number" in perrors[0].message
    assert perrors[1].message == "expected points as [x, y] pairs"


@pytest.mark.parametrize("text, message", [
    ("{not json", "LabelMe JSON document .*invalid JSON"),
    ('{"shapes": 3}', "a 'shapes' list"),
    ('{"shapes": [{"label": "p", "points": [[1, 2]], "shape_type": "point"}]}',
     "at least one readable length"),
])
def test_bad_labelme_files_raise(tmp_path, text, message):
    f = tmp_path / "a.json"
    f.write_text(text)
    with pytest.raises(InputError, match=message):
        read_length_rows(f, fmt="labelme")


def test_labelme_without_points_raises_for_points(tmp_path):
    f = tmp_path / "a.json"
    f.write_text(json.dumps({"shapes": [LABELME["shapes"][0]]}))
    with pytest.raises(InputError, match="at least one point shape"):
        read_point_rows(f)


def _coco(annotations, **extra):
    """A COCO keypoints document as CVAT / Label Studio export it (person_keypoints layout)."""
    return {"info": {"description": "dive 3"}, "licenses": [],
            "images": [{"id": 7, "file_name": "left_0002.png", "width": 640, "height": 480},
                       {"id": 3, "file_name": "left_0001.png", "width": 640, "height": 480}],
            "categories": [{"id": 1, "name": "fish", "supercategory": "animal",
                            "keypoints": ["snout", "fork", "eye"], "skeleton": [[1, 2]]},
                           {"id": 2, "name": "bar", "keypoints": ["a", "b"]},
                           {"id": 5, "name": "rock"}],
            "annotations": annotations, **extra}


COCO_ANNOTATIONS = [
    {"id": 11, "image_id": 3, "category_id": 1, "bbox": [90, 120, 150, 30], "area": 4500,
     "iscrowd": 0, "num_keypoints": 3, "keypoints": [100.5, 130, 2, 230, 140.25, 2, 110, 128, 2]},
    {"id": 12, "image_id": 7, "category_id": 2, "num_keypoints": 2,
     "keypoints": [10, 20, 2, 30, 40, 2]},
    {"id": 13, "image_id": 3, "category_id": 1, "num_keypoints": 2,
     "keypoints": [10, 20, 2, 30, 40, 1, 0, 0, 0]},
    {"id": 14, "image_id": 3, "category_id": 5, "bbox": [1, 2, 3, 4], "segmentation": []},
    {"id": 15, "image_id": 3, "category_id": 2, "keypoints": [10, 20, 2]},
    {"id": 16, "image_id": 99, "category_id": 2, "keypoints": [10, 20, 2, 30, 40, 2]},
    {"id": 17, "image_id": 7, "category_id": 2, "keypoints": [10, "x", 2, 30, 40, 2]},
]


def test_coco_keypoints_skeleton_edges_are_lengths_and_bad_ones_reported(tmp_path):
    f = tmp_path / "person_keypoints_dive.json"
    f.write_text(json.dumps(_coco(COCO_ANNOTATIONS)))
    rows, errors = read_length_rows(f)          # auto: a JSON document with annotations
    # Frames by image id: id 3 is frame 0, id 7 frame 1; a two-keypoint category without a
    # skeleton is its pair; the box-only category (rock) is passed over.
    assert [(r.where, r.frame, r.label, r.from_uv, r.to_uv) for r in rows] == [
        ("annotation 1", 0, "11:fish:snout-fork", (100.5, 130.0), (230.0, 140.25)),
        ("annotation 2", 1, "12:bar:a-b", (10.0, 20.0), (30.0, 40.0))]
    assert [str(e) for e in errors] == [
        "annotation 3: expected visible keypoints (v = 2), got fork with v = 1",
        "annotation 5: expected 6 keypoint values (x, y, v for a, b), got 3",
        "annotation 6: expected an image_id of the document's images, got 99",
        "annotation 7: expected a number in column a y, got 'x'"]
    points, perrors = read_point_rows(f)
    assert [p.label for p in points][:4] == ["11:fish:snout", "11:fish:fork", "11:fish:eye",
                                             "12:bar:a"]
    # v = 0 (not labelled) is not asked for; v = 1 (labelled, hidden) is reported.
    assert "13:fish:snout" in [p.label for p in points] and "13:fish:eye" not in [
        p.label for p in points]
    assert "annotation 3: expected keypoint fork visible (v = 2), got v = 1" in map(str, perrors)


@pytest.mark.parametrize("doc, message", [
    ({"annotations": 3}, "an 'annotations' list"),
    ({"annotations": [], "categories": {}}, "a 'categories' list"),
    (_coco([COCO_ANNOTATIONS[2]]), "at least one readable length .*v = 1"),
])
def test_bad_coco_files_raise(tmp_path, doc, message):
    f = tmp_path / "a.json"
    f.write_text(json.dumps(doc))
    with pytest.raises(InputError, match=message):
        read_length_rows(f, fmt="coco")


def test_coco_without_keypoints_raises_for_points(tmp_path):
    f = tmp_path / "a.json"
    f.write_text(json.dumps(_coco([COCO_ANNOTATIONS[3]])))
    with pytest.raises(InputError, match="at least one keypoint"):
        read_point_rows(f)
