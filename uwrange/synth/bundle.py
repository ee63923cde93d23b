"""Write rendered calibration sets and target scenes to disk, with their truth files.

Layouts (read back by :mod:`uwrange.bench.datasets`):

- calibration set ``<dir>/left_XX.jpg``, ``right_XX.jpg`` (grey JPEG, quality 95) and
  ``truth.json`` (rig, medium, board, per-view board pose and exact projected corners);
- scene ``<dir>/left.jpg``, ``right.jpg`` (BGR JPEG, quality 95), ``depth.png`` (uint16 truth
  depth Z in units of 0.1 mm, 0 = no hit), ``ids.png`` (uint8 object ids), ``target_mask.png``
  (0/255) and ``truth.json``.
"""

from __future__ import annotations

import json
from dataclasses import replace
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from uwrange import __version__
from uwrange.calib.board import BoardSpec
from uwrange.errors import ImageError, InputError, os_error
from uwrange.io.atomic import atomic_folder, link_or_copy
from uwrange.io.images import to_gray
from uwrange.synth.calibset import (
    board_corners_world,
    board_scene,
    sample_board_poses,
    shifted_pose,
)
from uwrange.synth.lengths import (
    LENGTHS_FORMAT,
    LengthSceneSpec,
    end_truth,
    length_scene,
    length_set_specs,
)
from uwrange.synth.render import render_stereo
from uwrange.synth.rig import StereoRig, default_rig
from uwrange.synth.scenes import PipeSceneSpec, pipe_scene

__all__ = ["write_calibration_set", "write_scene", "write_sequence", "write_length_scene", "write_length_set",
           "build_calib_data", "BUNDLED_SCENES",
           "DEPTH_UNIT_M", "WATER_INDEX", "TRUTH_FORMAT"]

#: Depth PNG unit: 0.1 mm, so uint16 covers 0-6.55 m; beyond is stored as 0 (no truth).
DEPTH_UNIT_M = 1e-4
#: Water index of the bundled data (the paper's protocol: sea water, f_w/f_a ~ 1.34).
WATER_INDEX = 1.34
TRUTH_FORMAT = "uwrange-synth-truth/1"

Progress = Callable[[str], None]

#: name -> scene spec of the bundled ``calib_data/scenes`` (the paper's Tables 3 and 4, plus harder ones).
BUNDLED_SCENES: dict[str, PipeSceneSpec] = {
    **{f"water_{d:.2f}": PipeSceneSpec(d, "clear", seed=i) for i, d in enumerate((0.30, 0.55, 0.80, 0.90))},
    **{f"air_{d:.2f}": PipeSceneSpec(d, "air", seed=10 + i) for i, d in enumerate((0.27, 0.87, 0.97, 1.12))},
    "water_1.50": PipeSceneSpec(1.5, "clear", aim_px=(0.42, 0.5), seed=20),
    "water_2.00": PipeSceneSpec(2.0, "clear", aim_px=(0.58, 0.5), seed=21),
    "water_3.00": PipeSceneSpec(3.0, "clear", aim_px=(0.5, 0.45), seed=22),
    "water_turbid_0.80": PipeSceneSpec(0.8, "turbid", aim_px=(0.45, 0.5), seed=23),
    "water_corner_0.80": PipeSceneSpec(0.8, "clear", aim_px=(0.86, 0.2), length_m=0.3,
                                       tilt_deg=35.0, seed=24),
}


def _header(rig: StereoRig, kind: str) -> dict:
    return {"format": TRUTH_FORMAT, "made_by": f"uwrange {__version__} (uwrange.synth)",
            "units": "metres; pixels (u right, v down, pixel centres at integers)", "kind": kind,
            "rig": rig.to_dict(), "medium": "water" if rig.in_water else "air",
            "water_index": float(rig.medium_index)}


def _imwrite(path: Path, image: np.ndarray, jpeg_quality: int = 95) -> None:
    params = [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality] if path.suffix == ".jpg" else []
    # Encoded in memory and written by Python: OpenCV never sees the name (any bytes work).
    try:
        ok, data = cv2.imencode(path.suffix, image, params)
    except cv2.error:
        ok = False
    if not ok:
        raise ImageError(f"expected cv2.imencode to encode {path}, got False (no encoder for "
                         "the suffix)")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise os_error(exc, "writing", path) from exc


def _cut_pose(rig: StereoRig, board: BoardSpec, pose, k: int):
    """``pose`` moved in the board's plane (direction ``k mod 4`` first, then the others) until
    25-70 % of the corners fall outside the left image and at least 8 stay inside both.

    Raises
    ------
    InputError
        No such shift (the board is far smaller or larger than the image).
    """
    directions = [(1, 0), (-1, 0), (0, 1), (0, -1)]
    for direction, step in ((directions[(k + j) % 4], step) for j in range(4)
                            for step in np.arange(0.1, 3.0, 0.05)):
        moved = shifted_pose(board, pose, direction[0] * step, direction[1] * step)
        corners = board_corners_world(board, moved)
        inside = []
        for side in ("left", "right"):
            w, h = rig.camera(side)[0].image_size
            uv = rig.project(side, corners)
            inside.append(np.all(np.isfinite(uv), axis=1) & (uv[:, 0] >= 2) & (uv[:, 1] >= 2)
                          & (uv[:, 0] <= w - 3) & (uv[:, 1] <= h - 3))
        out = 1.0 - inside[0].mean()
        if 0.25 <= out <= 0.7 and np.sum(inside[0] & inside[1]) >= 8:
            return moved
    raise InputError(f"expected a shift that cuts the board by the image border, got none for "
                     f"view {k}")


def write_calibration_set(out_dir: str | Path, rig: StereoRig, *, board: BoardSpec = BoardSpec(),
                          n_views: int = 23, seed: int = 0, supersample: int = 2,
                          progress: Progress | None = None, partial_views: int = 0,
                          distance_range_m: tuple[float, float] | None = None,
                          max_tilt_deg: float = 38.0) -> Path:
    """Render ``n_views`` stereo views of a checkerboard and write them with their truth.

    A :class:`~uwrange.calib.charuco.CharucoSpec` board is rendered as its ChArUco print;
    ``partial_views`` more views then show it cut by the image border: the poses of the first
    views moved in the board's plane, alternately left, right, up and down, until 25-70 % of
    its corners leave the left image (:func:`_cut_pose`).

    Parameters
    ----------
    out_dir : path
        Folder to (re)create; in a guarded run (a command line, :func:`uwrange.io.guard.run`)
        an existing one with files is replaced only with ``--force``, else :class:`InputError`.
    rig : StereoRig
        The rig, in the medium to render (``rig.medium_index`` 1.0 = air).
    board : BoardSpec
        Inner corners and square size.
    n_views, seed, supersample : int
        Number of views, pose seed, anti-aliasing samples per pixel axis.
    progress : callable, optional
        Called with a label after each view.
    partial_views : int
        ChArUco views cut by the image border, added to ``n_views``.
    distance_range_m : (float, float), optional
        Range of the board's distance, m [0.45-1.0 in water, 0.38-0.85 in air].
    max_tilt_deg : float
        Largest board tilt about the camera's x and y axes, degrees.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    InputError
        From :func:`~uwrange.synth.calibset.sample_board_poses` (a distance range or tilt
        out of range, no pose that fits), or partial views asked of a chessboard.
    """
    out_dir = Path(out_dir)
    # In water the field of view is ~25 % narrower: the same board needs to be farther away.
    distances = distance_range_m or ((0.45, 1.0) if rig.in_water else (0.38, 0.85))
    poses = sample_board_poses(rig, board, n_views, seed=seed, distance_range_m=distances,
                               max_tilt_deg=max_tilt_deg)
    water = "clear" if rig.in_water else "air"
    print_image = None
    from uwrange.calib.charuco import CharucoSpec

    if isinstance(board, CharucoSpec):
        sx, sy = board.squares
        print_image = board.cv2_board().generateImage((sx * 64, sy * 64), marginSize=0,
                                                      borderBits=1).astype(np.float64) / 255.0
        for k in range(partial_views):
            poses.append(_cut_pose(rig, board, poses[k % len(poses)], k))
    elif partial_views:
        raise InputError("expected partial views with a ChArUco board only (a chessboard cut by "
                         "the image border is not detected)")
    # The whole folder appears at once, replacing an older render (make data regenerates it)
    # where the run's guard allows it (--force on the command line); a failure or Ctrl-C
    # keeps the old one.
    with atomic_folder(out_dir, replace=True) as tmp:
        views = []
        for k, pose in enumerate(poses, start=1):
            pair = render_stereo(rig, board_scene(board, pose, water=water,
                                                  print_image=print_image), supersample=supersample,
                                 noise_sigma=1.2, seed=seed * 1000 + k)
            names = (f"left_{k:02d}.jpg", f"right_{k:02d}.jpg")
            for name, img in zip(names, (pair.left, pair.right)):
                _imwrite(tmp / name, to_gray(img))
            corners = board_corners_world(board, pose)
            views.append({"left": names[0], "right": names[1], "pose": pose.to_dict(),
                          "corners_left_px": rig.project("left", corners).tolist(),
                          "corners_right_px": rig.project("right", corners).tolist()})
            if progress:
                progress(f"view {k}/{len(poses)}")
        truth = {**_header(rig, "calibration"),
                 "board": {"inner_corners": [board.cols, board.rows], "square_m": board.square_m,
                           "corner_order": "row-major from the board's first inner corner, x fastest"},
                 "views": views}
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1))
    return out_dir


def write_scene(out_dir: str | Path, rig: StereoRig, spec: PipeSceneSpec, *, supersample: int = 2,
                noise_sigma: float = 1.5, noise_seed: int | None = None) -> Path:
    """Render a pipe scene and write the pair and its ground truth (see module docstring);
    the image noise is drawn with ``noise_seed`` (default the spec's seed)."""
    out_dir = Path(out_dir)
    # The folder is checked (and a refusal raised) before the render, not after it.
    with atomic_folder(out_dir, replace=True) as tmp:
        _render_scene_into(tmp, rig, spec, supersample=supersample, noise_sigma=noise_sigma,
                           noise_seed=spec.seed if noise_seed is None else noise_seed)
    return out_dir


def write_sequence(out_dir: str | Path, rig: StereoRig, specs: list[PipeSceneSpec], *,
                   progress: Progress | None = None) -> Path:
    """Render a moving-target sequence: ``left/fNNNN.jpg`` and ``right/fNNNN.jpg`` (a folder
    stream ``uwrange measure`` reads), and each frame's truth in ``frames/fNNNN/`` (the pair
    as hard links or copies, ``depth.png``, ``ids.png``, ``target_mask.png``, ``truth.json``,
    as :func:`write_scene`). Frame ``k``'s image noise is seeded ``seed + k``.

    Raises
    ------
    InputError
        No frames (``specs`` empty).
    """
    if not specs:
        raise InputError("expected at least one frame to render, got none")
    out_dir = Path(out_dir)
    with atomic_folder(out_dir, replace=True) as tmp:
        for side in ("left", "right"):
            (tmp / side).mkdir()
        for k, spec in enumerate(specs):
            frame = tmp / "frames" / f"f{k:04d}"
            frame.mkdir(parents=True)
            _render_scene_into(frame, rig, spec, supersample=2, noise_sigma=1.5,
                               noise_seed=spec.seed + k)
            for side in ("left", "right"):
                link_or_copy(frame / f"{side}.jpg", tmp / side / f"f{k:04d}.jpg")
            if progress:
                progress(f"frame {k + 1}/{len(specs)}")
    return out_dir


def _render_scene_into(tmp: Path, rig: StereoRig, spec: PipeSceneSpec, *, supersample: int,
                       noise_sigma: float, noise_seed: int) -> None:
    """Render ``spec`` and write its pair, depth, ids, mask and ``truth.json`` into ``tmp``."""
    scene = pipe_scene(rig, spec)
    pair = render_stereo(rig, scene, supersample=supersample, noise_sigma=noise_sigma,
                         seed=noise_seed)
    _imwrite(tmp / "left.jpg", pair.left)
    _imwrite(tmp / "right.jpg", pair.right)
    _write_depth_ids(tmp, pair)
    z = pair.depth_m[pair.target_mask]
    ys, xs = np.nonzero(pair.target_mask)
    target = {
        "id": 1, "name": "pipe",
        "nominal_distance_m": spec.distance_m,
        "median_depth_m": float(np.median(z)) if z.size else None,
        "min_depth_m": float(np.min(z)) if z.size else None,
        "area_fraction": float(pair.target_mask.mean()),
        "bbox_left_px": [int(xs.min()), int(ys.min()), int(xs.max() - xs.min() + 1),
                         int(ys.max() - ys.min() + 1)] if z.size else None,
    }
    truth = {**_header(rig, "scene"), "water_type": spec.water, "depth_png_unit_m": DEPTH_UNIT_M,
             "depth_definition": "Z along the optical axis of the physical (unrectified) left camera",
             "target": target, "scene": scene.describe()}
    (tmp / "truth.json").write_text(json.dumps(truth, indent=1))


def build_calib_data(root: str | Path, *, n_views: int = 23, scenes: list[str] | None = None,
                     calibration: bool = True, progress: Progress | None = None,
                     rig: StereoRig | None = None, water_index: float = WATER_INDEX) -> Path:
    """Regenerate the bundled ``calib_data`` deterministically (``make data``).

    Writes ``air/`` and ``water/`` calibration sets of the same rig and ports (board 10x7 inner
    corners, 22 mm squares, water index :data:`WATER_INDEX`) and ``scenes/<name>/`` for
    :data:`BUNDLED_SCENES` (or the subset ``scenes``). With ``rig`` (in air, ports on; e.g.
    :func:`uwrange.synth.rig.read_rig_spec`), that rig in ``water_index`` instead, and
    ``air_bare/``: its lenses without the ports (seed 3).
    """
    root = Path(root)
    rig_air = default_rig() if rig is None else rig.in_medium(1.0)
    rig_water = rig_air.in_medium(water_index)
    if calibration:
        write_calibration_set(root / "air", rig_air, n_views=n_views, seed=1, progress=progress)
        write_calibration_set(root / "water", rig_water, n_views=n_views, seed=2, progress=progress)
        if rig is not None:
            write_calibration_set(root / "air_bare", replace(rig_air, port_left=None,
                                                             port_right=None),
                                  n_views=n_views, seed=3, progress=progress)
    names = list(BUNDLED_SCENES) if scenes is None else scenes
    for name in names:
        if name not in BUNDLED_SCENES:
            raise InputError(f"expected a bundled scene name in {sorted(BUNDLED_SCENES)}, got {name!r}")
        spec = BUNDLED_SCENES[name]
        write_scene(root / "scenes" / name, rig_air if spec.water == "air" else rig_water, spec)
        if progress:
            progress(f"scene {name}")
    return root


def _write_depth_ids(tmp: Path, pair) -> None:
    depth_units = np.where(np.isfinite(pair.depth_m), np.rint(pair.depth_m / DEPTH_UNIT_M), 0)
    depth_units = np.where(depth_units > 65535, 0, depth_units).astype(np.uint16)
    _imwrite(tmp / "depth.png", depth_units)
    _imwrite(tmp / "ids.png", pair.ids)
    _imwrite(tmp / "target_mask.png", pair.target_mask.astype(np.uint8) * 255)


def write_length_scene(out_dir: str | Path, rig: StereoRig, spec: LengthSceneSpec, *,
                       supersample: int = 2, noise_sigma: float = 1.5) -> Path:
    """Render a scene of known lengths and write the pair and its truth.

    Writes ``left.jpg``, ``right.jpg``, ``depth.png``, ``ids.png``, ``target_mask.png`` (as
    :func:`write_scene`) and ``truth.json`` with ``lengths``: per object its label, kind,
    angle to the image plane, ids, exact length and both ends (``xyz_m``, raw ``left_px`` and
    ``right_px``, ``visible``); see :mod:`uwrange.synth.lengths`.

    Returns
    -------
    Path
        ``out_dir``.

    Raises
    ------
    InputError
        If the rig is not in water.
    """
    out_dir = Path(out_dir)
    scene, lengths = length_scene(rig, spec)
    for record in lengths:
        record["ends"] = [end_truth(rig, scene, np.array(e["xyz_m"])) for e in record["ends"]]
    pair = render_stereo(rig, scene, supersample=supersample, noise_sigma=noise_sigma,
                         seed=spec.seed * 1000 + int(round(spec.distance_m * 100)))
    with atomic_folder(out_dir, replace=True) as tmp:
        _imwrite(tmp / "left.jpg", pair.left)
        _imwrite(tmp / "right.jpg", pair.right)
        _write_depth_ids(tmp, pair)
        truth = {**_header(rig, "lengths"), "lengths_format": LENGTHS_FORMAT,
                 "water_type": spec.water, "depth_png_unit_m": DEPTH_UNIT_M,
                 "depth_definition": "Z along the optical axis of the physical (unrectified) left camera",
                 "distance_m": spec.distance_m, "lengths": lengths, "scene": scene.describe()}
        (tmp / "truth.json").write_text(json.dumps(truth, indent=1))
    return out_dir


def write_length_set(root: str | Path, rig: StereoRig, specs: list[LengthSceneSpec] | None = None,
                     *, seed: int = 0, supersample: int = 2, progress: Progress | None = None
                     ) -> Path:
    """Render length scenes into ``root/<kind>_<distance>/``, the set whole or not at all.

    Parameters
    ----------
    root : path
        Folder to (re)create.
    rig : StereoRig
        A rig in water.
    specs : list of LengthSceneSpec, optional
        Default: :func:`~uwrange.synth.lengths.length_set_specs` with ``seed`` (7 distances
        0.5-5 m, bars and fish, six angles 0-60 degrees).
    seed : int, optional
        Seed of the default set.
    supersample : int, optional
        Rays per pixel axis (:func:`uwrange.synth.render.render_stereo`).
    progress : callable, optional
        Called with a label after each scene.

    Returns
    -------
    Path
        ``root``.
    """
    root = Path(root)
    specs = length_set_specs(seed=seed) if specs is None else specs
    # The set appears whole (replacing an older one) or not at all.
    with atomic_folder(root, replace=True) as tmp:
        for spec in specs:
            write_length_scene(tmp / f"{spec.kind}_{spec.distance_m:.2f}", rig, spec,
                               supersample=supersample)
            if progress:
                progress(f"{spec.kind} at {spec.distance_m:g} m")
    return root
