"""Rendered cases with exact truth for the points/lengths tests (built once per session).

* ``panel_case()``: a rust-textured panel (400 x 300 mm) at 0.6 m in clear water, turned
  30 degrees about the vertical, rendered by the bundled renderer at 640x480 (the default rig
  scaled, one sample a pixel) with its exact depth and object ids; the rig's true ``radial``
  calibration (the exact single-viewpoint law plus the port's virtual-centre shift) and
  ``raytrace`` (the rig's ports traced).
* ``board_case()``: a fronto-parallel checkerboard (30 mm squares) at 0.8 m, axis-aligned
  with the rows: the periodic texture on which a match is ambiguous.

Truth of a left pixel: its water ray from the rig (``world_rays``) to the rendered depth Z;
its right pixel: that point projected exactly through the right port (``rig.project``).
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.board import BoardSpec
from uwrange.calib.file import write_calibration
from uwrange.points import StereoPoints
from uwrange.synth.calibset import BoardPose, board_corners_world, board_scene
from uwrange.synth.geometry import Plane
from uwrange.synth.render import Scene, render_stereo
from uwrange.synth.rig import default_rig
from uwrange.synth.truth import truth_water_calibration

SIZE = (640, 480)
BOARD = BoardSpec(10, 7, 0.03)


@lru_cache(maxsize=None)
def _root() -> Path:
    root = Path(tempfile.mkdtemp(prefix="uwrange-points-"))
    atexit.register(shutil.rmtree, root, True)
    return root


@lru_cache(maxsize=None)
def rig():
    return default_rig(SIZE, medium_index=1.34)


@lru_cache(maxsize=None)
def radial_calibration():
    return truth_water_calibration(rig())


@lru_cache(maxsize=None)
def raytrace_calibration():
    """The rig's own ports traced exactly (model ``raytrace``; no covariance)."""
    r = rig()
    return radial_calibration().replace(refraction_model="raytrace", port_left=r.port_left,
                                        port_right=r.port_right, centre_shift_m=0.0)


@lru_cache(maxsize=None)
def prepared(model: str = "radial") -> StereoPoints:
    return StereoPoints(radial_calibration() if model == "radial" else raytrace_calibration())


def truth_points(uv: np.ndarray, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Truth 3D points (N, 3) of integer left pixels and their exact right pixels (N, 2)."""
    uv = np.asarray(uv, np.float64)
    z = depth_m[uv[:, 1].astype(int), uv[:, 0].astype(int)]
    o, w, _ = rig().world_rays("left", uv)
    x = o + ((z - o[:, 2]) / w[:, 2])[:, None] * w
    return x, rig().project("right", x)


def interior_pixels(mask: np.ndarray, n: int, seed: int, margin_px: int = 12) -> np.ndarray:
    """``n`` integer pixels drawn from ``mask`` at least ``margin_px`` inside it."""
    inner = cv2.erode(mask.astype(np.uint8), np.ones((2 * margin_px + 1,) * 2, np.uint8)) > 0
    v, u = np.nonzero(inner)
    k = np.random.default_rng(seed).choice(u.size, n, replace=False)
    return np.stack([u[k], v[k]], axis=1).astype(np.float64)


@lru_cache(maxsize=None)
def panel_case() -> dict:
    angle = np.radians(30.0)
    normal = np.array([np.sin(angle), 0.0, -np.cos(angle)])
    panel = Plane(1, "rust", point=np.array([0.0, 0.0, 0.6]), normal=normal,
                  u_axis=np.array([np.cos(angle), 0.0, np.sin(angle)]), half_size=(0.2, 0.15),
                  is_target=True, name="panel")
    pair = render_stereo(rig(), Scene([panel], water="clear", ambient=0.6), supersample=1,
                         seed=4)
    d = _root() / "panel"
    d.mkdir()
    cv2.imwrite(str(d / "left.png"), pair.left)
    cv2.imwrite(str(d / "right.png"), pair.right)
    calib = write_calibration(radial_calibration(), _root() / "radial.yaml")
    return {"dir": d, "calib": calib, "left": pair.left, "right": pair.right,
            "depth": pair.depth_m, "ids": pair.ids}


@lru_cache(maxsize=None)
def board_case() -> dict:
    half_w = (BOARD.cols - 1) * BOARD.square_m / 2
    half_h = (BOARD.rows - 1) * BOARD.square_m / 2
    pose = BoardPose(np.eye(3), np.array([-half_w + 0.03, -half_h, 0.8]))
    # 2x2 supersampling: at one sample a pixel the squares' edges are not anti-aliased and
    # the corners land up to 0.5 px off in each image.
    pair = render_stereo(rig(), board_scene(BOARD, pose, water="clear"), supersample=2)
    d = _root() / "board"
    d.mkdir()
    cv2.imwrite(str(d / "left.png"), pair.left)
    cv2.imwrite(str(d / "right.png"), pair.right)
    corners = board_corners_world(BOARD, pose)
    return {"dir": d, "left": pair.left, "right": pair.right, "corners_world": corners,
            "corners_left": rig().project("left", corners),
            "corners_right": rig().project("right", corners)}


@lru_cache(maxsize=None)
def edge_case() -> dict:
    """A dark rust panel (160 x 160 mm) at 0.5 m in front of a bright concrete wall at 0.9 m,
    both facing the rig, 640x480: points a few pixels inside the panel's outline have
    patches that straddle a depth edge (the wall's disparity is 37 px smaller)."""
    front = Plane(1, "rust", point=np.array([0.0, 0.0, 0.5]), normal=np.array([0.0, 0.0, -1.0]),
                  u_axis=np.array([1.0, 0.0, 0.0]), half_size=(0.08, 0.08), is_target=True,
                  name="front")
    back = Plane(2, "concrete", point=np.array([0.0, 0.0, 0.9]),
                 normal=np.array([0.0, 0.0, -1.0]), u_axis=np.array([1.0, 0.0, 0.0]),
                 half_size=(1.0, 1.0), name="wall")
    pair = render_stereo(rig(), Scene([front, back], water="clear", ambient=0.6),
                         supersample=1, seed=3)
    return {"left": pair.left, "right": pair.right, "depth": pair.depth_m, "ids": pair.ids}
