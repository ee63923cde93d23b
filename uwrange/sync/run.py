"""``uwrange sync`` as one call: the offset of two free-running videos, its drift and checks.

Convention: right frame ``i + offset_frames`` shows what left frame ``i`` shows (a float: the
right camera's exposure may start between two of its frames). ``offset_s = offset_frames /
fps``.

Estimates, each where its signal exists:

``flash``
    brightness steps and pulses (a light, an LED, a strobe) timed below a frame
    (:mod:`uwrange.sync.flash`) and matched between the streams;
``audio``
    the sound tracks cross-correlated (:mod:`uwrange.sync.audio`, needs PyAV);
``image``
    the frame-to-frame change of horizontal bands of the image, normalised cross-correlation
    with a sub-frame peak (:mod:`uwrange.sync.xcorr`).

The result's ``method`` is the first of flash, audio, image that found a signal; the others
are reported beside it and a disagreement of more than ``AGREE_FRAMES`` is a warning. The
drift of the two clocks comes from the offsets at the start and at the end of the recording.
With a calibration the chosen offset and its neighbours one frame away are checked by the
vertical residual of moving features after rectification (:mod:`uwrange.sync.geometry`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.errors import InputError, NoSignalError
from uwrange.io.sources import video_info
from uwrange.sync.flash import find_events, match_events
from uwrange.sync.geometry import GeometryCheck, vertical_residuals
from uwrange.sync.signals import VideoSignals, read_signals
from uwrange.sync.xcorr import MIN_OVERLAP, Correlation, correlate

__all__ = ["SyncResult", "Estimate", "sync_videos", "MIN_FRAMES", "MIN_IMAGE_CONFIDENCE"]

#: Fewest frames a video must have.
MIN_FRAMES = 2 * MIN_OVERLAP + 2
#: An image estimate below this confidence (peak minus runner-up correlation) is no signal.
MIN_IMAGE_CONFIDENCE = 0.15
#: ... and its peak correlation must reach this.
MIN_IMAGE_PEAK = 0.5
#: Estimates further apart than this (frames) are reported as a disagreement.
AGREE_FRAMES = 1.0
#: Offsets at the start and the end that differ by more than this (frames) are a drift.
DRIFT_SIGNIFICANT_FRAMES = 0.25
#: Frame rates that differ by more than this fraction are different rates.
FPS_TOLERANCE = 1e-3
#: Left frames the geometric check samples.
GEOMETRY_FRAMES = 8


@dataclass(frozen=True)
class Estimate:
    """One method's offset.

    Attributes
    ----------
    method : str
    offset_frames : float
        At left frame 0 (drift removed when it was measured).
    confidence : float
        0..1 (each method's own measure, in its docstring).
    details : dict
        Method-specific numbers (correlation peak, events, ...).
    """

    method: str
    offset_frames: float
    confidence: float
    details: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"method": self.method, "offset_frames": self.offset_frames,
                "confidence": self.confidence, **self.details}


@dataclass(frozen=True)
class SyncResult:
    """The offset of the right video against the left one (module docstring).

    Attributes
    ----------
    offset_frames, offset_s, confidence, method
        The chosen estimate.
    fps : float
    frames_left, frames_right : int
    estimates : tuple of Estimate
        Every method that found a signal.
    drift : dict or None
        ``offset_frames_start``, ``offset_frames_end`` at ``left_frames`` (the centres of the
        start and end windows), ``drift_ppm`` (right clock rate - 1, parts per million),
        ``drift_frames_per_minute``, ``method`` and ``significant`` (start and end differ by
        more than ``DRIFT_SIGNIFICANT_FRAMES``: only then is ``offset_frames`` moved to left
        frame 0 and the drift applied); None when the recording is too short to tell.
    geometry : GeometryCheck or None
    warnings : tuple of str
    """

    offset_frames: float
    offset_s: float
    confidence: float
    method: str
    fps: float
    frames_left: int
    frames_right: int
    estimates: tuple[Estimate, ...]
    drift: dict | None
    geometry: GeometryCheck | None
    warnings: tuple[str, ...]

    def offset_at(self, left_frame: float) -> float:
        """The offset at a left frame, with the drift where it is significant."""
        rate = 0.0 if self.drift is None or not self.drift["significant"] else \
            self.drift["drift_ppm"] * 1e-6
        return self.offset_frames + rate * left_frame

    def as_dict(self) -> dict:
        """The ``uwrange sync --json`` document."""
        return {"offset_frames": self.offset_frames, "offset_s": self.offset_s,
                "confidence": self.confidence, "method": self.method, "fps": self.fps,
                "frames_left": self.frames_left, "frames_right": self.frames_right,
                "estimates": [e.as_dict() for e in self.estimates], "drift": self.drift,
                "geometry": None if self.geometry is None else {
                    **self.geometry.as_dict(),
                    "accepted": self.geometry.accepts(self.offset_frames)},
                "warnings": list(self.warnings)}


def _flash_estimate(left: VideoSignals, right: VideoSignals, max_lag: int) -> Estimate | None:
    """Offset from matched brightness events; confidence = matched / events of the busier stream.

    With two or more matched events at least ``MIN_OVERLAP`` frames apart, the offset is a
    line ``o + drift i`` fitted through them and ``offset_frames`` is its value at frame 0.
    """
    ev_l, ev_r = find_events(left.brightness), find_events(right.brightness)
    pairs = match_events(ev_l, ev_r, max_lag=max_lag)
    if not pairs:
        return None
    t_l = np.array([l.time_frames for l, _ in pairs])
    lags = np.array([r.time_frames - l.time_frames for l, r in pairs])
    drift = None
    if len(pairs) >= 2 and np.ptp(t_l) >= MIN_OVERLAP:
        slope, offset = np.polyfit(t_l, lags, 1)
        drift = float(slope)
    else:
        offset = float(np.median(lags))
    details = {"events": [{"left_frame": float(l.time_frames), "right_frame": float(r.time_frames),
                           "kind": l.kind, "sign": l.sign} for l, r in pairs],
               "events_left": len(ev_l), "events_right": len(ev_r)}
    if drift is not None:
        details["drift_frames_per_frame"] = drift
    return Estimate("flash", float(offset), len(pairs) / max(len(ev_l), len(ev_r)), details)


def _window_lag(L: np.ndarray, R: np.ndarray, w0: int, w1: int, lag0: int) -> Correlation:
    """The lag of left samples ``[w0, w1)`` near ``lag0`` (within 3 samples)."""
    rs = max(0, w0 + lag0 - 3)
    re = min(len(R), w1 + lag0 + 3)
    expected = w0 + lag0 - rs
    c = correlate(L[w0:w1], R[rs:re], abs(expected) + 3, min_overlap=max(MIN_OVERLAP,
                                                                          (w1 - w0) * 3 // 4))
    shift = rs - w0
    return Correlation(c.lag + shift, c.lag_int + shift, c.peak, c.runner_up, c.lags + shift,
                       c.scores)


def _image_estimate(left: VideoSignals, right: VideoSignals, max_lag: int, min_overlap: int
                    ) -> tuple[Estimate | None, dict | None]:
    """Offset from the band-change signals, and the drift from their start and end windows.

    Confidence: the peak correlation minus the runner-up's
    (:attr:`uwrange.sync.xcorr.Correlation.confidence`).
    """
    L, R = left.change, right.change
    c = correlate(L, R, max_lag, min_overlap=min_overlap)
    if not (np.isfinite(c.peak) and c.peak >= MIN_IMAGE_PEAK
            and c.confidence >= MIN_IMAGE_CONFIDENCE):
        return None, None
    details = {"correlation_peak": c.peak, "correlation_runner_up": c.runner_up}
    i0, i1 = max(0, -c.lag_int), min(len(L), len(R) - c.lag_int)
    window = max(2 * MIN_OVERLAP, (i1 - i0) // 3)
    drift = None
    offset = c.lag
    if i1 - i0 >= 2 * window:
        start = _window_lag(L, R, i0, i0 + window, c.lag_int)
        end = _window_lag(L, R, i1 - window, i1, c.lag_int)
        if np.isfinite(start.peak) and np.isfinite(end.peak):
            # change samples [a, b) are centred on frame (a + b) / 2 (sample i is frame i + 0.5)
            centres = (i0 + window / 2.0, i1 - window / 2.0)
            rate = (end.lag - start.lag) / (centres[1] - centres[0])
            drift = {"offset_frames_start": start.lag, "offset_frames_end": end.lag,
                     "left_frames": list(centres), "drift_ppm": rate * 1e6,
                     "drift_frames_per_minute": rate * left.fps * 60.0, "method": "image",
                     "significant": bool(abs(end.lag - start.lag) > DRIFT_SIGNIFICANT_FRAMES)}
            if abs(end.lag - start.lag) > DRIFT_SIGNIFICANT_FRAMES:
                # the whole-overlap lag is the offset at the overlap's centre
                offset = c.lag - rate * (0.5 * (i0 + i1))
    return Estimate("image", float(offset), c.confidence, details), drift


def _flash_drift(est: Estimate, fps: float) -> dict | None:
    rate = est.details.get("drift_frames_per_frame")
    if rate is None:
        return None
    t = [e["left_frame"] for e in est.details["events"]]
    first, last = min(t), max(t)
    return {"offset_frames_start": est.offset_frames + rate * first,
            "offset_frames_end": est.offset_frames + rate * last,
            "left_frames": [first, last], "drift_ppm": rate * 1e6,
            "drift_frames_per_minute": rate * fps * 60.0, "method": "flash",
            "significant": bool(abs(rate * (last - first)) > DRIFT_SIGNIFICANT_FRAMES)}


def _motion_frames(left: VideoSignals, offset: float, rate: float, frames_right: int
                   ) -> list[int]:
    """Up to ``GEOMETRY_FRAMES`` left frames with the most motion, 3 apart, whose partners
    (and their neighbours one frame away) lie inside the right video."""
    motion = left.change.sum(axis=1)
    order = np.argsort(-motion)
    chosen: list[int] = []
    for i in order:
        i = int(i)
        at = i + offset + rate * i
        if i + 1 >= left.frames or math.floor(at - 1) < 0 or math.floor(at + 1) + 1 >= frames_right:
            continue
        if all(abs(i - j) >= 3 for j in chosen):
            chosen.append(i)
        if len(chosen) == GEOMETRY_FRAMES:
            break
    return sorted(chosen)


def _check_pair(left: VideoSignals, right: VideoSignals) -> None:
    if abs(left.fps - right.fps) > FPS_TOLERANCE * max(left.fps, right.fps):
        raise InputError(f"expected two videos of one frame rate, got {left.fps:g} fps "
                         f"({left.path}) and {right.fps:g} fps ({right.path}); record both at "
                         "one rate or resample one (e.g. ffmpeg -r)")
    for sig in (left, right):
        if sig.frames < MIN_FRAMES:
            raise InputError(f"expected at least {MIN_FRAMES} frames in each video, got "
                             f"{sig.frames} in {sig.path}; record longer or check the file")


def sync_videos(left: str | os.PathLike, right: str | os.PathLike, *,
                calibration: StereoCalibration | None = None, max_offset: int | None = None,
                audio: bool = True, progress=None) -> SyncResult:
    """Measure the offset of the right video against the left (module docstring).

    Parameters
    ----------
    left, right : str or path-like
        The two videos.
    calibration : StereoCalibration, optional
        The rig's calibration: enables the geometric check.
    max_offset : int, optional
        Largest ``|offset|`` searched, frames; default half the shorter video.
    audio : bool, optional
        Use the sound tracks when PyAV is installed and both files have one (confidence:
        :func:`uwrange.sync.audio.gcc_phat`).
    progress : callable, optional
        ``progress(done, total)`` while the videos are decoded.

    Returns
    -------
    SyncResult

    Raises
    ------
    ImageError
        A file that is not a video OpenCV can open.
    InputError
        Different frame rates; a video shorter than ``MIN_FRAMES``; ``max_offset`` < 1 or
        too large for the videos' lengths.
    NoSignalError
        No flash, sound or image change common to both videos.
    """
    totals = [video_info(path)[0] for path in (left, right)]
    total = None if None in totals else sum(totals)

    def stage(before: int):
        if progress is None:
            return None
        return lambda done, _count: progress(before + done, total)

    sig_l = read_signals(left, progress=stage(0))
    sig_r = read_signals(right, progress=stage(sig_l.frames))
    _check_pair(sig_l, sig_r)
    n = min(sig_l.frames, sig_r.frames)
    if max_offset is None:
        max_offset = n // 2
    if max_offset < 1 or min(sig_l.frames, sig_r.frames) - max_offset < MIN_OVERLAP + 1:
        raise InputError(f"expected --max-offset between 1 and {n - MIN_OVERLAP - 1} frames "
                         f"(the videos must overlap by {MIN_OVERLAP + 1} frames), got {max_offset}")
    min_overlap = max(MIN_OVERLAP, n - 1 - max_offset)
    estimates, warnings = [], []
    flash = _flash_estimate(sig_l, sig_r, max_offset)
    if flash is not None:
        estimates.append(flash)
    if audio:
        from uwrange.sync.audio import audio_estimate  # PyAV loads only here

        sound, note = audio_estimate(left, right, fps=sig_l.fps, max_offset_s=max_offset / sig_l.fps)
        if sound is not None:
            estimates.append(Estimate("audio", *sound))
        elif note:
            warnings.append(note)
    image, image_drift = _image_estimate(sig_l, sig_r, max_offset, min_overlap)
    if image is not None:
        estimates.append(image)
    if not estimates:
        raise NoSignalError(
            f"expected a signal common to {sig_l.path} and {sig_r.path} (a flash or LED, a "
            f"sound, or motion seen by both), got none within {max_offset} frames; flash a "
            "light in view of both cameras, or give a larger --max-offset")
    chosen = estimates[0]
    for other in estimates[1:]:
        if abs(other.offset_frames - chosen.offset_frames) > AGREE_FRAMES:
            warnings.append(f"the {other.method} estimate ({other.offset_frames:+.2f} frames) "
                            f"disagrees with the {chosen.method} one "
                            f"({chosen.offset_frames:+.2f}); check the videos")
    drift = _flash_drift(chosen, sig_l.fps) if chosen.method == "flash" else None
    if drift is None:
        drift = image_drift
    geometry = None
    if calibration is not None:
        o = chosen.offset_frames
        rate = 0.0 if drift is None or not drift["significant"] else drift["drift_ppm"] * 1e-6
        frames = _motion_frames(sig_l, o, rate, sig_r.frames)
        geometry = vertical_residuals(sig_l.path, sig_r.path, calibration, [o - 1, o, o + 1],
                                      frames, drift_per_frame=rate)
        if not geometry.accepts(o):
            warnings.append(f"the geometric check prefers offset {geometry.best_offset_frames:+.2f}"
                            f" (vertical residuals {geometry.vertical_rms_px}); check the "
                            "calibration and the offset")
    return SyncResult(chosen.offset_frames, chosen.offset_frames / sig_l.fps, chosen.confidence,
                      chosen.method, sig_l.fps, sig_l.frames, sig_r.frames, tuple(estimates),
                      drift, geometry, tuple(warnings))
