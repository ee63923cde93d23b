"""Synthetic checkerboard calibration sets: board poses that keep the board inside both images.

The board has ``cols x rows`` inner corners (``(cols+1) x (rows+1)`` squares) of ``square_m``.
Board frame: inner corner ``(i, j)`` at ``(i * square_m, j * square_m, 0)``, x along the rows of
corners, y down the columns, z into the board. A pose ``(R, t)`` maps board to world (the left
camera frame): ``X = R @ x_board + t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.calib.board import BoardSpec
from uwrange.errors import InputError
from uwrange.synth.geometry import Plane
from uwrange.synth.render import BoardTexture, Scene
from uwrange.synth.rig import StereoRig

__all__ = ["BoardPose", "board_scene", "board_corners_world", "check_pose_spread",
           "sample_board_poses", "shifted_pose"]


#: White border around the printed squares, in squares.
BORDER_SQUARES = 0.8


def _border_m(spec: BoardSpec) -> float:
    return BORDER_SQUARES * spec.square_m


def _half_size_m(spec: BoardSpec) -> tuple[float, float]:
    """Half width and height of the printed board including its white border, m."""
    return ((spec.cols + 1) * spec.square_m / 2 + _border_m(spec),
            (spec.rows + 1) * spec.square_m / 2 + _border_m(spec))


@dataclass(frozen=True)
class BoardPose:
    """Board-to-world rotation ``R`` (3, 3) and translation ``t`` (3,) in metres."""

    R: np.ndarray
    t: np.ndarray

    def to_dict(self) -> dict:
        return {"R": np.asarray(self.R).tolist(), "t": np.asarray(self.t).tolist()}


def board_corners_world(spec: BoardSpec, pose: BoardPose) -> np.ndarray:
    """World coordinates of the inner corners, (cols*rows, 3)."""
    return spec.object_points(np.float64) @ np.asarray(pose.R).T + np.asarray(pose.t)


def _outline_world(spec: BoardSpec, pose: BoardPose) -> np.ndarray:
    hw, hh = _half_size_m(spec)
    cx, cy = (spec.cols - 1) * spec.square_m / 2, (spec.rows - 1) * spec.square_m / 2
    local = np.array([[cx - hw, cy - hh, 0], [cx + hw, cy - hh, 0], [cx + hw, cy + hh, 0],
                      [cx - hw, cy + hh, 0]])
    return local @ np.asarray(pose.R).T + np.asarray(pose.t)


def board_scene(spec: BoardSpec, pose: BoardPose, *, water: str,
                print_image: np.ndarray | None = None) -> Scene:
    """A scene holding only the board (open water or a plain lab background behind it).

    ``print_image``: the board's print when it is not a plain chessboard (a ChArUco board,
    grey in [0, 1] over its squares; :class:`~uwrange.synth.render.BoardTexture`).
    """
    centre_local = np.array([(spec.cols - 1) * spec.square_m / 2, (spec.rows - 1) * spec.square_m / 2, 0])
    R = np.asarray(pose.R)
    board = Plane(1, "checker", point=R @ centre_local + pose.t, normal=R[:, 2], u_axis=R[:, 0],
                  half_size=_half_size_m(spec), is_target=True, name="board")
    return Scene([board], water=water, ambient=0.7, light_dir=(0.0, -0.3, -1.0),
                 board=BoardTexture(spec.cols, spec.rows, spec.square_m, _border_m(spec),
                                    print_image))


def _inside(uv: np.ndarray, size_wh: tuple[int, int], margin_px: float) -> bool:
    return bool(np.all(np.isfinite(uv)) and np.all(uv[:, 0] >= margin_px)
                and np.all(uv[:, 1] >= margin_px) and np.all(uv[:, 0] <= size_wh[0] - 1 - margin_px)
                and np.all(uv[:, 1] <= size_wh[1] - 1 - margin_px))


def check_pose_spread(distance_range_m: tuple[float, float], max_tilt_deg: float) -> None:
    """Refuse a board distance range that is not ``0 < near < far`` or a tilt outside 0-80 deg.

    Raises
    ------
    InputError
        Either is out of range.
    """
    near_m, far_m = distance_range_m
    if not 0.0 < near_m < far_m:
        raise InputError(f"expected a board distance range 0 < near < far in m, got "
                         f"{near_m:g} to {far_m:g}")
    if not 0.0 <= max_tilt_deg <= 80.0:
        raise InputError(f"expected a largest board tilt within 0-80 deg, got {max_tilt_deg:g}")


def sample_board_poses(rig: StereoRig, spec: BoardSpec, n_views: int, *, seed: int,
                       distance_range_m: tuple[float, float] = (0.38, 0.85),
                       max_tilt_deg: float = 38.0, margin_px: float = 12.0,
                       max_tries: int = 4000) -> list[BoardPose]:
    """Random board poses seen whole by both cameras, spread over the image.

    Each view aims the board centre at one cell of a jittered grid over the left image
    (so the corners cover the image edges, where distortion is largest), at a random distance
    and tilt, and is kept only if the whole printed board projects inside both images.

    Parameters
    ----------
    rig : StereoRig
        The rig in the medium of the views.
    spec : BoardSpec
        Inner corners and square size.
    n_views, seed : int
        Number of poses, random seed.
    distance_range_m : (float, float)
        Range of the board centre's depth z, m (uniform).
    max_tilt_deg : float
        Largest rotation of the board about the camera's x and y axes, degrees (uniform in
        +-this; the roll about z is within +-0.3 rad).
    margin_px : float
        Smallest gap between the printed board and the image border, px.
    max_tries : int
        Random poses tried per view before giving up.

    Returns
    -------
    list of BoardPose
        ``n_views`` poses.

    Raises
    ------
    InputError
        If ``n_views < 1``, the distance range is not ``0 < near < far``, the tilt is outside
        0-80 degrees, or no valid pose is found for some view (board too large for the
        distance range).
    """
    if n_views < 1:
        raise InputError(f"expected at least 1 view, got {n_views}")
    check_pose_spread(distance_range_m, max_tilt_deg)
    rng = np.random.default_rng(seed)
    w, h = rig.left.image_size
    g = int(np.ceil(np.sqrt(n_views)))
    cells = [((i + 0.5) / g, (j + 0.5) / g) for j in range(g) for i in range(g)]
    rng.shuffle(cells)
    centre_local = np.array([(spec.cols - 1) * spec.square_m / 2, (spec.rows - 1) * spec.square_m / 2, 0])
    poses: list[BoardPose] = []
    for view in range(n_views):
        cu, cv = cells[view % len(cells)]
        for attempt in range(max_tries):
            # Pull the aim towards the centre as attempts fail: corner cells may not fit a
            # board at the nearest distances (the field of view is 25 % narrower in water).
            pull = 1.0 - 0.6 * attempt / max_tries
            fu = np.clip(0.5 + (cu + rng.uniform(-0.5, 0.5) / g - 0.5) * pull, 0.05, 0.95)
            fv = np.clip(0.5 + (cv + rng.uniform(-0.5, 0.5) / g - 0.5) * pull, 0.05, 0.95)
            o, d, _ = rig.world_rays("left", np.array([[fu * (w - 1), fv * (h - 1)]]))
            dist = rng.uniform(*distance_range_m)
            centre = o[0] + d[0] * (dist / d[0, 2])
            tilt = np.deg2rad(max_tilt_deg)
            rvec = np.array([rng.uniform(-tilt, tilt), rng.uniform(-tilt, tilt),
                             rng.uniform(-0.3, 0.3)])
            R = cv2.Rodrigues(rvec)[0]
            pose = BoardPose(R, centre - R @ centre_local)
            outline = _outline_world(spec, pose)
            if all(_inside(rig.project(side, outline), rig.left.image_size, margin_px)
                   for side in ("left", "right")):
                poses.append(pose)
                break
        else:
            raise InputError(f"expected a board pose inside both images for view {view}, found none: "
                             f"the board is too large for distances {distance_range_m} m")
    return poses


def shifted_pose(spec: BoardSpec, pose: BoardPose, fraction_x: float, fraction_y: float = 0.0
                 ) -> BoardPose:
    """The pose moved in the board's own plane by fractions of the board's size.

    A view moved off the image this way shows part of the board (a ChArUco board is still
    detected; a chessboard is not).
    """
    R = np.asarray(pose.R)
    dx = fraction_x * (spec.cols + 1) * spec.square_m
    dy = fraction_y * (spec.rows + 1) * spec.square_m
    return BoardPose(R, np.asarray(pose.t) + R[:, 0] * dx + R[:, 1] * dy)
