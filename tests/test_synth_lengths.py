"""Scenes of known lengths (uwrange.synth.lengths, ``uwrange synth lengths``): the truth's end
points are where the renderer draws them, in both images."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from uwrange.cli import main
from uwrange.errors import InputError
from uwrange.synth.bundle import write_length_scene
from uwrange.synth.lengths import Ellipsoid, LengthObject, LengthSceneSpec, end_truth, length_scene
from uwrange.synth.render import render_stereo
from uwrange.synth.rig import default_rig


@pytest.fixture(scope="module")
def rig():
    return default_rig((640, 480), medium_index=1.34)


def test_truth_lengths_and_directions(rig):
    spec = LengthSceneSpec(1.5, "bar", angles_deg=(0.0, 30.0, 60.0), seed=3)
    scene, lengths = length_scene(rig, spec)
    assert [r["angle_deg"] for r in lengths] == [0.0, 30.0, 60.0]
    for r in lengths:
        a, b = (np.array(e["xyz_m"]) for e in r["ends"])
        assert r["length_m"] == pytest.approx(np.linalg.norm(b - a), abs=1e-12)
        # 0.85-1.15 x the nominal 0.28 x distance
        assert 0.85 * 0.28 * 1.5 <= r["length_m"] <= 1.15 * 0.28 * 1.5
        angle = np.degrees(np.arcsin(abs(b[2] - a[2]) / r["length_m"]))
        assert angle == pytest.approx(r["angle_deg"], abs=1e-9)
        assert np.mean([a[2], b[2]]) == pytest.approx(1.5, abs=1e-4)


@pytest.mark.slow  # one 640x480 pair: about 10 s on 2 free cores
def test_ends_are_drawn_at_their_exact_pixels(rig):
    """The marker's X corner in the rendered image sits at the truth pixel, in both images."""
    spec = LengthSceneSpec(1.0, "bar", angles_deg=(20.0,), seed=1)
    scene, lengths = length_scene(rig, spec)
    pair = render_stereo(rig, scene, supersample=2, noise_sigma=0.0)
    for e in lengths[0]["ends"]:
        t = end_truth(rig, scene, np.array(e["xyz_m"]))
        assert t["visible"]
        for side, img in (("left", pair.left), ("right", pair.right)):
            truth_px = np.array(t[f"{side}_px"])
            gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
            start = (truth_px + np.array([0.8, -0.6])).astype(np.float32).reshape(1, 1, 2)
            found = cv2.cornerSubPix(gray, start, (3, 3), (-1, -1),
                                     (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4))
            # A ~7 px square, 2x2 supersampled, tilted: the corner detector itself is a few
            # tenths of a pixel (measured up to 0.16 px); a marker off its end would be >= 1 px.
            assert np.linalg.norm(found.ravel() - truth_px) < 0.25
        # The pixel's ray hits the marker (an object of this length).
        u, v = np.rint(t["left_px"]).astype(int)
        assert pair.ids[v, u] in lengths[0]["object_ids"]


def test_hidden_end_is_flagged(rig):
    """An end behind another object, or outside the right image, is not visible."""
    spec = LengthSceneSpec(1.0, "fish", angles_deg=(10.0,), seed=0)
    scene, lengths = length_scene(rig, spec)
    snout = np.array(lengths[0]["ends"][0]["xyz_m"])
    assert end_truth(rig, scene, snout)["visible"]
    blocker = Ellipsoid(200, "rock", centre=snout * 0.8, semi_axes=np.array([0.05, 0.05, 0.05]))
    scene.objects.append(blocker)
    assert not end_truth(rig, scene, snout)["visible"]
    assert not end_truth(rig, scene, np.array([-0.55, 0.0, 1.0]))["visible"]  # outside


def test_fish_ends_are_on_the_body_and_the_fin(rig):
    scene, lengths = length_scene(rig, LengthSceneSpec(2.0, "fish", angles_deg=(0.0, 45.0)))
    body, fin = scene.objects[0], scene.objects[1]
    assert [r["kind"] for r in lengths] == ["fish", "fish"]
    snout, fork = (np.array(e["xyz_m"]) for e in lengths[0]["ends"])
    q = ((snout - body.centre) @ body.rotation) / body.semi_axes
    assert np.dot(q, q) == pytest.approx(1.0, abs=1e-12)
    assert abs((fork - fin.point) @ fin.normal) < 1e-12


@pytest.mark.parametrize("kwargs, needle", [
    ({"distance_m": 0.1}, "distance"),
    ({"distance_m": 1.0, "kind": "eel"}, "kind"),
    ({"distance_m": 1.0, "angles_deg": ()}, "angles"),
    ({"distance_m": 1.0, "water": "air"}, "water type"),
    ({"distance_m": 1.0, "seed": -1}, "seed"),
    ({"distance_m": 1.0, "angles_deg": (0.0, 90.0)}, "angle"),
])
def test_bad_specs(kwargs, needle):
    with pytest.raises(InputError, match=needle):
        LengthSceneSpec(**kwargs)


def test_bad_objects_and_rig():
    with pytest.raises(InputError, match="angle"):
        LengthObject("bar", 85.0, (0.5, 0.5), 0.3)
    with pytest.raises(InputError, match="length"):
        LengthObject("bar", 10.0, (0.5, 0.5), -1.0)
    with pytest.raises(InputError, match="kind"):
        LengthObject("eel", 10.0, (0.5, 0.5), 0.3)
    with pytest.raises(InputError, match="semi-axes"):
        Ellipsoid(1, "sand", semi_axes=np.array([0.1, 0.0, 0.1]))
    with pytest.raises(InputError, match="in water"):
        length_scene(default_rig((160, 120)), LengthSceneSpec(1.0))


def test_writes_a_scene_with_its_truth(tmp_path):
    rig = default_rig((160, 120), medium_index=1.34)
    out = write_length_scene(tmp_path / "s", rig, LengthSceneSpec(1.0, "bar", angles_deg=(0.0, 20.0)))
    truth = json.loads((out / "truth.json").read_text())
    assert truth["kind"] == "lengths" and truth["distance_m"] == 1.0
    assert len(truth["lengths"]) == 2
    end = truth["lengths"][0]["ends"][0]
    assert set(end) >= {"xyz_m", "left_px", "right_px", "visible", "depth_m"}
    assert np.allclose(rig.project("right", np.array([end["xyz_m"]]))[0], end["right_px"])
    for name in ("left.jpg", "right.jpg", "depth.png", "ids.png", "target_mask.png"):
        assert (out / name).is_file()


def test_cli_renders_a_small_set(tmp_path):
    res = CliRunner().invoke(main, ["synth", "lengths", str(tmp_path / "set"), "--distance", "1,2",
                                    "--angle", "0,45", "--kind", "bar", "--width", "160",
                                    "--height", "120", "--seed", "5"])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in (tmp_path / "set").iterdir()) == ["bar_1.00", "bar_2.00"]
    truth = json.loads((tmp_path / "set" / "bar_2.00" / "truth.json").read_text())
    assert truth["scene"]["spec"]["seed"] == 5


def test_cli_supersample_renders_the_same_scene_finer(tmp_path):
    """--supersample 4 renders the same objects (same truth) with 16 rays a pixel: the images
    differ only where a pixel holds an edge (the coverage is sampled finer)."""
    common = ["--distance", "1", "--angle", "0", "--kind", "bar", "--width", "160",
              "--height", "120", "--seed", "5"]
    for n in ("2", "4"):
        res = CliRunner().invoke(main, ["synth", "lengths", str(tmp_path / n), *common,
                                        "--supersample", n])
        assert res.exit_code == 0, res.output
    a, b = (json.loads((tmp_path / n / "bar_1.00" / "truth.json").read_text()) for n in "24")
    assert a["lengths"] == b["lengths"]
    la, lb = (cv2.imread(str(tmp_path / n / "bar_1.00" / "left.jpg")).astype(int) for n in "24")
    changed = np.abs(la - lb).max(axis=2) > 12
    assert 0 < changed.mean() < 0.2


@pytest.mark.parametrize("args, needle", [
    (["--kind", "eel"], "--kind"),
    (["--distance", "1,x"], "--distance"),
    (["--angle", "0,1,2,3,4,5,6"], "angles"),
    (["--distance", "50"], "distance"),
    (["--angle", "10,-5"], "angle"),
    (["--seed", "-3"], "seed"),
    (["--supersample", "9"], "--supersample"),
])
def test_cli_bad_input_one_line(tmp_path, args, needle):
    res = CliRunner().invoke(main, ["synth", "lengths", str(tmp_path / "out"), "--width", "160",
                                    "--height", "120", *args])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0]
    assert not (tmp_path / "out").exists()
