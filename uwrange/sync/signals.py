"""Per-frame signals of one video, read in one pass: brightness and frame-to-frame change.

Both are computed on a grey image reduced by ``REDUCE`` (noise averages out, decoding
dominates the cost). The change signal is the mean absolute difference of consecutive frames
in ``BANDS`` horizontal bands of the image: a horizontal stereo rig sees the same content in
a full-width band of both cameras (disparity is horizontal), so each band's change is a
signal common to both streams, while the whole image's brightness carries a flash.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.images import to_gray
from uwrange.io.sources import read_video, video_info

__all__ = ["BANDS", "REDUCE", "VideoSignals", "read_signals"]

#: Horizontal bands of the change signal.
BANDS = 6
#: Linear reduction of the image before the signals are taken.
REDUCE = 2


@dataclass(frozen=True)
class VideoSignals:
    """The signals of one video.

    Attributes
    ----------
    path : str
    fps : float
    image_size : tuple of int
        ``(width, height)`` of the file's frames.
    brightness : ndarray, shape (N,)
        Mean grey level of frame i.
    change : ndarray, shape (N - 1, BANDS)
        Mean ``|g(i + 1) - g(i)|`` per band, each frame scaled to a mean grey level of 128
        first (so that a flash is not motion); row i sits at frame ``i + 0.5``.
    """

    path: str
    fps: float
    image_size: tuple[int, int]
    brightness: np.ndarray
    change: np.ndarray

    @property
    def frames(self) -> int:
        """Frames decoded."""
        return int(self.brightness.size)


def _reduced(frame: np.ndarray) -> np.ndarray:
    grey = to_gray(frame).astype(np.float32)
    h, w = grey.shape
    return cv2.resize(grey, (max(1, w // REDUCE), max(1, h // REDUCE)),
                      interpolation=cv2.INTER_AREA)


def read_signals(path: str | os.PathLike, *, progress=None) -> VideoSignals:
    """Decode a video once and take its brightness and band-change signals.

    Parameters
    ----------
    path : str or path-like
    progress : callable, optional
        ``progress(done, total)`` after each frame (total None when the file does not say).

    Returns
    -------
    VideoSignals

    Raises
    ------
    ImageError
        No such file, or not a video OpenCV can open.
    InputError
        No frame could be decoded, or the file has no frame rate.
    """
    count, fps, size = video_info(path)
    if not fps or not np.isfinite(fps) or fps <= 0:
        raise InputError(f"expected a video with a frame rate at {os.fspath(path)}, got none; "
                         "re-mux it with its frame rate (e.g. ffmpeg -r)")
    brightness, change = [], []
    previous = None
    for index, frame in read_video(path):
        grey = _reduced(frame)
        mean = float(grey.mean())
        brightness.append(mean)
        # relative to the frame's mean: a flash or an exposure change is not motion
        grey = grey * (128.0 / max(mean, 1.0))
        if previous is not None:
            diff = np.abs(grey - previous)
            change.append([float(b.mean()) for b in np.array_split(diff, BANDS, axis=0)])
        previous = grey
        if progress is not None:
            progress(index + 1, count)
    if not brightness:
        raise InputError(f"expected decodable frames in {os.fspath(path)}, got none")
    return VideoSignals(os.fspath(path), float(fps), size, np.asarray(brightness),
                        np.asarray(change, np.float64).reshape(-1, BANDS))
