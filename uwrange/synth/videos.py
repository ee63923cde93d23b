"""Pairs of free-running stereo videos with a known time offset, drift and flash.

The scene is an ideal parallel rig (no distortion, ``x_right = x_left + T``, ``T = (-B, 0,
0)``) looking at two fronto-parallel textured planes: a static background at
``background_m`` and a moving textured panel at ``panel_m`` whose centre follows a smooth
trajectory (a sum of sines). A point of a plane at depth Z seen at ``u`` in the left image
is seen at ``u - f B / Z`` in the right one, so each view is a sub-pixel shift of the
texture (``cv2.remap``, bicubic) and the geometry is exact.

Each camera has its own clock. Left frame ``i`` exposes ``[i, i + 1) / fps``; right frame
``j`` exposes ``[j - o, j + 1 - o) / (fps (1 + drift))``, so the right frame
``i + o + drift i`` shows what left frame ``i`` shows: ``offset_frames(i) = o + drift * i``
(the convention of :mod:`uwrange.sync`). Exposure is a box over the whole frame period
(global shutter), integrated over ``subframes`` time samples; a flash multiplies the scene
radiance by ``1 + flash_gain`` over ``[flash_on_s, flash_off_s)``, integrated exactly over
each exposure.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.errors import InputError
from uwrange.io.atomic import atomic_path
from uwrange.synth.textures import periodic_fbm_tile

__all__ = ["SyncVideoSpec", "SyncVideoPair", "render_sync_videos", "sync_rig_calibration",
           "BoardVideoSpec", "render_board_videos"]


@dataclass(frozen=True)
class SyncVideoSpec:
    """What to render (all times in seconds of the left camera's clock).

    Parameters
    ----------
    frames_left, frames_right : int
        Frames of each video.
    image_size : tuple of int
        ``(width, height)`` px.
    fps : float
        Nominal frame rate of both files.
    offset_frames : float
        ``o``: right frame ``o`` shows what left frame 0 shows (any real number).
    drift : float
        Right clock rate minus one (frames per frame): ``offset_frames(i) = o + drift i``.
    flash_on_s, flash_off_s : float or None
        A flash (or an LED on, then off) in the left clock; None for none.
    flash_gain : float
        Radiance factor minus one while the flash is on.
    focal_px, baseline_m, panel_m, background_m : float
        Rig and scene geometry.
    motion_px : float
        Amplitude of the panel's motion in the left image, px.
    noise_sigma : float
        Grey-level noise added to each frame.
    static : bool
        A scene that does not move (no common image signal).
    seed : int
        Texture, trajectory and noise.
    subframes : int
        Time samples per exposure (motion blur).
    sound_clicks_s : tuple of float
        Clicks (30 ms noise bursts) heard by both cameras; with any, the videos are written
        as ``.mkv`` (FFV1) with a 16 kHz sound track through PyAV (each camera samples the sound on
        its own clock, with its own microphone noise).
    """

    frames_left: int = 90
    frames_right: int = 90
    image_size: tuple[int, int] = (160, 120)
    fps: float = 30.0
    offset_frames: float = 0.0
    drift: float = 0.0
    flash_on_s: float | None = None
    flash_off_s: float | None = None
    flash_gain: float = 0.6
    focal_px: float = 140.0
    baseline_m: float = 0.1
    panel_m: float = 1.2
    background_m: float = 4.0
    motion_px: float = 14.0
    noise_sigma: float = 1.5
    static: bool = False
    seed: int = 0
    subframes: int = 4
    sound_clicks_s: tuple[float, ...] = ()

    def truth_offset(self, left_frame: float) -> float:
        """The true ``offset_frames`` at left frame ``left_frame``."""
        return self.offset_frames + self.drift * left_frame


@dataclass(frozen=True)
class SyncVideoPair:
    """The files written and their truth."""

    left: Path
    right: Path
    spec: SyncVideoSpec
    calibration: StereoCalibration = field(repr=False)


def sync_rig_calibration(spec: SyncVideoSpec) -> StereoCalibration:
    """The exact calibration of the renderer's parallel rig (no distortion, identity R)."""
    w, h = spec.image_size
    K = np.array([[spec.focal_px, 0, (w - 1) / 2], [0, spec.focal_px, (h - 1) / 2], [0, 0, 1]])
    D = np.zeros(5)
    R, T = np.eye(3), np.array([-spec.baseline_m, 0.0, 0.0])
    R1, R2, P1, P2, Q = stereo_rectify(K, D, K, D, R, T, (w, h))
    return StereoCalibration(K_left=K, dist_left=D, K_right=K.copy(), dist_right=D.copy(), R=R,
                             T=T, image_size=(w, h), medium="air", refraction_model="none",
                             R1=R1, R2=R2, P1=P1, P2=P2, Q=Q, source="uwrange synth sync rig")


#: Side of the texture tiles (periodic: they wrap), texels.
_TILE_PX = 512
#: Texels per image pixel: sub-pixel shifts of the texture stay smooth.
_TEXELS = np.float32(3.0)


def _stretched(tile: np.ndarray) -> np.ndarray:
    """The tile's values mapped onto [0, 1] (fBm sums cluster around 0.5)."""
    lo, hi = np.percentile(tile, [1, 99])
    return np.clip((tile - lo) / (hi - lo), 0.0, 1.0)


class _Scene:
    """Textures and the panel's trajectory of one spec."""

    def __init__(self, spec: SyncVideoSpec) -> None:
        rng = np.random.default_rng(spec.seed)
        self.spec = spec
        tile = _TILE_PX
        self.background = (0.1 + 0.6 * _stretched(periodic_fbm_tile(spec.seed + 1, tile, 1.0, 24.0, 5,
                                                                     0.6))).astype(np.float32)
        self.panel = (0.2 + 0.8 * _stretched(periodic_fbm_tile(spec.seed + 2, tile, 1.0, 40.0, 5,
                                                               0.65))).astype(np.float32)
        self.periods_s = rng.uniform(0.45, 1.6, size=(2, 3))
        self.phases = rng.uniform(0, 2 * np.pi, size=(2, 3))
        self.amps = rng.uniform(0.5, 1.0, size=(2, 3))
        self.amps *= spec.motion_px / self.amps.sum(axis=1, keepdims=True)
        w, h = spec.image_size
        self.half = (0.28 * w, 0.3 * h)
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self.u, self.v = u, v
        self._bg: dict[str, np.ndarray] = {}

    def centre(self, t_s: float) -> tuple[float, float]:
        """Panel centre in the left image at time ``t_s``, px."""
        w, h = self.spec.image_size
        if self.spec.static:
            return (w / 2, h / 2)
        s = self.amps * np.sin(2 * np.pi * t_s / self.periods_s + self.phases)
        return (w / 2 + float(s[0].sum()), h / 2 + float(s[1].sum()))

    def _disparity(self, depth_m: float, side: str) -> float:
        sp = self.spec
        return 0.0 if side == "left" else sp.focal_px * sp.baseline_m / depth_m

    def _background(self, side: str) -> np.ndarray:
        if side not in self._bg:
            d = self._disparity(self.spec.background_m, side)
            self._bg[side] = cv2.remap(self.background, (self.u + d) * _TEXELS, self.v * _TEXELS,
                                       cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)
        return self._bg[side]

    def radiance(self, t_s: float, side: str) -> np.ndarray:
        """Grey radiance in [0, 1] of one camera at one instant, (H, W) float32."""
        # the image point u sees the plane point u + d (d = 0 left, f B / Z right)
        cx, cy = self.centre(t_s)
        pu = self.u + np.float32(self._disparity(self.spec.panel_m, side) - cx)
        pv = self.v - np.float32(cy)
        panel = cv2.remap(self.panel, pu * _TEXELS, pv * _TEXELS, cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_WRAP)
        # one-pixel linear ramp at the panel's edges: its coverage moves by sub-pixel amounts
        cover = (np.clip(self.half[0] + 0.5 - np.abs(pu), 0, 1)
                 * np.clip(self.half[1] + 0.5 - np.abs(pv), 0, 1))
        bg = self._background(side)
        return bg + cover * (panel - bg)


def _flash_factor(spec: SyncVideoSpec, t0_s: float, t1_s: float) -> float:
    """Mean radiance factor over the exposure ``[t0, t1)``."""
    if spec.flash_on_s is None:
        return 1.0
    off = np.inf if spec.flash_off_s is None else spec.flash_off_s
    lit = max(0.0, min(t1_s, off) - max(t0_s, spec.flash_on_s))
    return 1.0 + spec.flash_gain * lit / (t1_s - t0_s)


def _frames(spec: SyncVideoSpec, scene: _Scene, side: str, rng: np.random.Generator):
    n = spec.frames_left if side == "left" else spec.frames_right
    rate = spec.fps if side == "left" else spec.fps * (1.0 + spec.drift)
    start = 0.0 if side == "left" else spec.offset_frames
    for j in range(n):
        t0, t1 = (j - start) / rate, (j + 1 - start) / rate
        times = t0 + (np.arange(spec.subframes) + 0.5) / spec.subframes * (t1 - t0)
        grey = np.mean([scene.radiance(t, side) for t in times], axis=0, dtype=np.float64)
        grey = grey * _flash_factor(spec, t0, t1) * 150.0 + 20.0
        grey = grey + rng.normal(0.0, spec.noise_sigma, grey.shape)
        yield cv2.cvtColor(np.clip(np.round(grey), 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)


def _write_video(path: Path, frames, spec: SyncVideoSpec) -> None:
    with atomic_path(path) as tmp:  # the temporary name keeps .avi: OpenCV picks the container
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), spec.fps,
                                 spec.image_size)
        if not writer.isOpened():
            raise InputError(f"expected OpenCV to write MJPG .avi video, got a writer that "
                             f"does not open for {path}")
        try:
            for frame in frames:
                writer.write(frame)
        finally:
            writer.release()


#: Sample rate of the rendered sound tracks.
SOUND_RATE_HZ = 16000


def _sound(spec: SyncVideoSpec, side: str, seconds: float, rng: np.random.Generator
           ) -> np.ndarray:
    """One camera's sound track (float in [-1, 1]) sampled on its own clock."""
    src = np.random.default_rng(spec.seed + 500)
    grid = np.arange(-2.0, seconds + 2.0, 1.0 / SOUND_RATE_HZ)
    source = np.zeros_like(grid)
    for click in spec.sound_clicks_s:
        k = int(round((click + 2.0) * SOUND_RATE_HZ))
        burst = src.normal(0, 0.3, int(0.03 * SOUND_RATE_HZ)) * np.exp(
            -np.arange(int(0.03 * SOUND_RATE_HZ)) / (0.008 * SOUND_RATE_HZ))
        source[k:k + burst.size] += burst[: max(0, source.size - k)]
    n = np.arange(int(seconds * SOUND_RATE_HZ))
    if side == "left":
        t = n / SOUND_RATE_HZ
    else:  # stream time n / rate is real time (n / rate fps - o) / (fps (1 + drift))
        t = (n / SOUND_RATE_HZ * spec.fps - spec.offset_frames) / (spec.fps * (1 + spec.drift))
    return np.clip(np.interp(t, grid, source) + rng.normal(0, 0.003, n.size), -1, 1)


def _write_with_sound(path: Path, frames, sound: np.ndarray, spec: SyncVideoSpec) -> None:
    import av

    with atomic_path(path) as tmp:
        with av.open(str(tmp), "w", format="matroska") as out:
            video = out.add_stream("ffv1", rate=int(round(spec.fps)))  # lossless
            video.width, video.height = spec.image_size
            video.pix_fmt = "yuv420p"
            audio = out.add_stream("pcm_s16le", rate=SOUND_RATE_HZ)
            audio.layout = "mono"
            for frame in frames:
                for packet in video.encode(av.VideoFrame.from_ndarray(frame, format="bgr24")):
                    out.mux(packet)
            for packet in video.encode(None):
                out.mux(packet)
            pcm = np.round(sound * 32767).astype(np.int16)[None, :]
            chunk = av.AudioFrame.from_ndarray(pcm, format="s16", layout="mono")
            chunk.sample_rate, chunk.pts = SOUND_RATE_HZ, 0
            for packet in audio.encode(chunk):
                out.mux(packet)
            for packet in audio.encode(None):
                out.mux(packet)


def render_sync_videos(folder: str | os.PathLike, spec: SyncVideoSpec = SyncVideoSpec()
                       ) -> SyncVideoPair:
    """Write ``left.avi`` and ``right.avi`` (MJPG) of ``spec`` into ``folder``.

    With ``spec.sound_clicks_s`` the files are ``left.mkv`` and ``right.mkv`` (FFV1 and a
    16 kHz PCM sound track, through PyAV).

    Returns
    -------
    SyncVideoPair
        The paths, the spec (the truth) and the rig's exact calibration.

    Raises
    ------
    InputError
        Fewer than 2 frames in a stream, or a non-positive frame rate.
    """
    if min(spec.frames_left, spec.frames_right) < 2 or not spec.fps > 0:
        raise InputError(f"expected at least 2 frames per video and fps > 0, got "
                         f"{spec.frames_left}/{spec.frames_right} frames at {spec.fps} fps")
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    scene = _Scene(spec)
    paths = {}
    for k, side in enumerate(("left", "right")):
        rng = np.random.default_rng(spec.seed * 7 + 100 + k)
        frames = _frames(spec, scene, side, rng)
        if spec.sound_clicks_s:
            paths[side] = out / f"{side}.mkv"
            n = spec.frames_left if side == "left" else spec.frames_right
            _write_with_sound(paths[side], frames, _sound(spec, side, n / spec.fps, rng), spec)
        else:
            paths[side] = out / f"{side}.avi"
            _write_video(paths[side], frames, spec)
    return SyncVideoPair(paths["left"], paths["right"], spec, sync_rig_calibration(spec))


@dataclass(frozen=True)
class BoardVideoSpec:
    """Two videos of a board waved in front of an ideal pinhole rig (exact corners).

    The board visits ``key_poses`` (centre in fractions of the left image, distance in m,
    tilt about x and y in degrees), held still for ``hold`` frames at each and moved between
    them over ``move`` frames; every ``blur_every``-th frame is blurred (a Gaussian of
    ``blur_sigma_px``: a waved board's motion blur). Right frame ``i + offset_frames`` shows
    left frame ``i`` (a whole number). Images are warps of the board's print through each
    camera's homography ``K [r1 r2 t]``: a pinhole without distortion, focal ``focal_px``,
    baseline ``baseline_m``.
    """

    image_size: tuple[int, int] = (640, 480)
    focal_px: float = 500.0
    baseline_m: float = 0.08
    fps: float = 30.0
    key_poses: tuple[tuple[float, float, float, float, float], ...] = (
        (0.5, 0.5, 0.45, 0, 0), (0.3, 0.3, 0.5, 30, -20), (0.7, 0.3, 0.5, -25, 30),
        (0.7, 0.7, 0.4, 20, 35), (0.3, 0.7, 0.4, -30, -30), (0.5, 0.5, 0.7, 35, 0),
        (0.35, 0.5, 0.38, 0, 40), (0.65, 0.5, 0.38, 10, -40), (0.5, 0.3, 0.6, -40, 10),
        (0.5, 0.7, 0.6, 40, -10), (0.2, 0.2, 0.6, 15, 15), (0.8, 0.8, 0.6, -15, -15),
        (0.8, 0.2, 0.6, 15, -15), (0.2, 0.8, 0.6, -15, 15))
    hold: int = 4
    move: int = 4
    offset_frames: int = 0
    blur_every: int = 7
    blur_sigma_px: float = 2.5
    noise_sigma: float = 1.0
    seed: int = 0


def _board_print(board, px_per_square: int) -> tuple[np.ndarray, np.ndarray]:
    """The board's print (grey uint8) and the matrix from print pixels to board metres."""
    from uwrange.calib.charuco import CharucoSpec

    sx, sy = board.cols + 1, board.rows + 1
    margin = px_per_square // 2
    if isinstance(board, CharucoSpec):
        img = board.cv2_board().generateImage((sx * px_per_square, sy * px_per_square),
                                              marginSize=0, borderBits=1)
    else:
        yy, xx = np.mgrid[0:sy * px_per_square, 0:sx * px_per_square] // px_per_square
        img = np.where((xx + yy) % 2 == 0, 0, 255).astype(np.uint8)
    img = cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)
    m_per_px = board.square_m / px_per_square
    # print pixel p (centre at p + 0.5) -> board x = (p + 0.5 - margin) m_per_px - square
    A = np.array([[m_per_px, 0, (0.5 - margin) * m_per_px - board.square_m],
                  [0, m_per_px, (0.5 - margin) * m_per_px - board.square_m], [0, 0, 1]])
    return img, A


def _pose(board, spec: BoardVideoSpec, key) -> tuple[np.ndarray, np.ndarray]:
    fu, fv, z, tilt_x, tilt_y = key
    R = cv2.Rodrigues(np.radians([tilt_x, tilt_y, 0.0]))[0]
    w, h = spec.image_size
    centre = np.array([(fu * w - (w - 1) / 2) * z / spec.focal_px,
                       (fv * h - (h - 1) / 2) * z / spec.focal_px, z])
    mid = np.array([(board.cols - 1) * board.square_m / 2, (board.rows - 1) * board.square_m / 2, 0])
    return R, centre - R @ mid


def render_board_videos(folder: str | os.PathLike, board, spec: BoardVideoSpec = BoardVideoSpec()
                        ) -> tuple[Path, Path, StereoCalibration, list[int]]:
    """Write ``left.avi`` and ``right.avi`` (MJPG) of the waved board into ``folder``.

    Returns
    -------
    (Path, Path, StereoCalibration, list of int)
        The videos, the rig's exact calibration and the left frames that were blurred.
    """
    w, h = spec.image_size
    K = np.array([[spec.focal_px, 0, (w - 1) / 2], [0, spec.focal_px, (h - 1) / 2], [0, 0, 1]])
    T = np.array([-spec.baseline_m, 0.0, 0.0])
    sync = SyncVideoSpec(image_size=spec.image_size, focal_px=spec.focal_px,
                         baseline_m=spec.baseline_m, fps=spec.fps)
    calib = sync_rig_calibration(sync)
    img, A = _board_print(board, 48)
    S2 = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]])
    poses = []
    keys = [_pose(board, spec, k) for k in spec.key_poses]
    for a, b in zip(keys, keys[1:] + keys[:1]):
        poses += [a] * spec.hold
        ra, rb = cv2.Rodrigues(a[0])[0].ravel(), cv2.Rodrigues(b[0])[0].ravel()
        for s in (np.arange(1, spec.move + 1) / (spec.move + 1)):
            poses.append((cv2.Rodrigues((1 - s) * ra + s * rb)[0], (1 - s) * a[1] + s * b[1]))
    blurred = [i for i in range(len(poses)) if spec.blur_every and i % spec.blur_every == 3]
    rng = np.random.default_rng(spec.seed)
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for side, shift in (("left", 0), ("right", spec.offset_frames)):
        frames = []
        n = len(poses) + abs(spec.offset_frames)
        for j in range(n):
            i = j - shift  # the left frame this one shows
            k = min(max(i, 0), len(poses) - 1)
            R, t = poses[k]
            if side == "right":
                t = t + T
            # drawn at twice the size and averaged down (anti-aliased); pixel centres at
            # integers: u2 = 2 u + 0.5
            H = S2 @ K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
            frame = cv2.resize(cv2.warpPerspective(img, H, (2 * w, 2 * h), flags=cv2.INTER_LINEAR,
                                                   borderValue=110).astype(np.float32),
                               (w, h), interpolation=cv2.INTER_AREA).astype(np.float64)
            if k in blurred:
                frame = cv2.GaussianBlur(frame, (0, 0), spec.blur_sigma_px)
            frame = np.clip(np.round(0.2 * 255 + 0.6 * frame + rng.normal(0, spec.noise_sigma,
                                                                            frame.shape)), 0, 255)
            frames.append(cv2.cvtColor(frame.astype(np.uint8), cv2.COLOR_GRAY2BGR))
        paths.append(out / f"{side}.avi")
        _write_video(paths[-1], iter(frames), sync)
    return paths[0], paths[1], calib, blurred
