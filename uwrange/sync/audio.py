"""The offset of two videos from their sound tracks (PyAV), by phase-transform cross-correlation.

OpenCV reads no audio; PyAV (FFmpeg's libraries, ``pip install av``) decodes the first sound
track of each file, resampled to mono ``RATE_HZ``. The lag is the peak of the generalised
cross-correlation with phase transform (GCC-PHAT; Knapp & Carter, IEEE TASSP 24(4), 1976),
which whitens the spectra so that two different microphones (and housings) still give one
sharp peak at the common delay. Each track's start is taken relative to its video's first
frame (the streams' ``start_time``), so

    offset_s = lag_s + (a_R - v_R) - (a_L - v_L),   offset_frames = offset_s * fps,

with ``a``, ``v`` the audio and video start times of each file. The sound reaches both
cameras of one rig at the same time (centimetres apart); a camera that writes its sound late
against its video shifts the result by that latency, which the image and flash estimates
(reported beside it) show.
"""

from __future__ import annotations

import os

import numpy as np

from uwrange.errors import ImageError

__all__ = ["RATE_HZ", "MAX_SECONDS", "MIN_CONFIDENCE", "read_audio", "gcc_phat",
           "audio_estimate"]

#: Sample rate the tracks are resampled to.
RATE_HZ = 16000
#: Seconds of each track used (the offset is measured near the start).
MAX_SECONDS = 120.0
#: Below this confidence a sound estimate is no signal.
MIN_CONFIDENCE = 0.3
#: Lags this close to the peak (s) count as the peak when the runner-up is sought.
_PEAK_HALF_WIDTH_S = 0.005


def read_audio(path: str | os.PathLike) -> tuple[np.ndarray, float] | None:
    """The first sound track, mono float32 at ``RATE_HZ``, and its start after the video's (s).

    Returns
    -------
    (ndarray, float) or None
        None when the file has no sound track.

    Raises
    ------
    ImageError
        A file FFmpeg cannot open.
    """
    import av

    try:
        container = av.open(os.fspath(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise ImageError(f"expected a video file FFmpeg can open at {os.fspath(path)}, got "
                         f"{type(exc).__name__}: {exc}") from None
    with container:
        if not container.streams.audio:
            return None
        stream = container.streams.audio[0]

        def start_s(s) -> float:
            return float(s.start_time * s.time_base) if s.start_time is not None else 0.0

        lead = start_s(stream) - (start_s(container.streams.video[0])
                                  if container.streams.video else 0.0)
        resampler = av.AudioResampler(format="flt", layout="mono", rate=RATE_HZ)
        chunks, total = [], 0
        for frame in container.decode(stream):
            for out in resampler.resample(frame):
                chunk = out.to_ndarray().reshape(-1)
                chunks.append(chunk)
                total += chunk.size
            if total >= MAX_SECONDS * RATE_HZ:
                break
        for out in resampler.resample(None):
            chunks.append(out.to_ndarray().reshape(-1))
    if not chunks:
        return None
    samples = np.concatenate(chunks)[: int(MAX_SECONDS * RATE_HZ)].astype(np.float32)
    return samples, lead


def gcc_phat(left: np.ndarray, right: np.ndarray, max_lag: int) -> tuple[float, float]:
    """Lag (samples, sub-sample) with ``left[n] ~ right[n + lag]``, and its confidence.

    Confidence: ``1 - runner_up / peak`` of the whitened correlation, the runner-up being the
    highest value more than ``_PEAK_HALF_WIDTH_S`` from the peak (0: no unique delay).
    """
    n = left.size + right.size
    nfft = 1 << (n - 1).bit_length()
    spec = np.conj(np.fft.rfft(left, nfft)) * np.fft.rfft(right, nfft)
    spec /= np.maximum(np.abs(spec), 1e-12)
    cc = np.fft.irfft(spec, nfft)
    lags = np.r_[np.arange(0, max_lag + 1), np.arange(-max_lag, 0)]
    values = cc[lags % nfft]
    k = int(np.argmax(values))
    peak = float(values[k])
    if peak <= 0:
        return float("nan"), 0.0
    far = np.abs(lags - lags[k]) > _PEAK_HALF_WIDTH_S * RATE_HZ
    runner = float(values[far].max()) if far.any() else 0.0
    lag = float(lags[k])
    y0, y1, y2 = (cc[(lags[k] + d) % nfft] for d in (-1, 0, 1))
    den = y0 - 2 * y1 + y2
    if den < 0:  # parabola through the peak and its neighbours
        lag += 0.5 * (y0 - y2) / den
    return lag, float(np.clip(1.0 - max(runner, 0.0) / peak, 0.0, 1.0))


def audio_estimate(left: str | os.PathLike, right: str | os.PathLike, *, fps: float,
                   max_offset_s: float):
    """The sound tracks' offset, and a note.

    Returns
    -------
    ((offset_frames, confidence, details) or None, str or None)
        None and no note when PyAV is not installed or a file has no sound track; None and a
        note when the tracks share no sound.
    """
    try:
        import av  # noqa: F401
    except ImportError:
        return None, None

    tracks = [read_audio(p) for p in (left, right)]
    if any(t is None for t in tracks):
        return None, None
    (a_l, lead_l), (a_r, lead_r) = tracks
    if min(a_l.size, a_r.size) < RATE_HZ // 10 or not (a_l.std() > 0 and a_r.std() > 0):
        return None, "audio: a sound track is silent or shorter than 0.1 s; not used"
    lag, confidence = gcc_phat(a_l, a_r, int(max_offset_s * RATE_HZ))
    if not np.isfinite(lag) or confidence < MIN_CONFIDENCE:
        return None, (f"audio: the sound tracks share no sound within {max_offset_s:.2f} s "
                      f"(confidence {confidence:.2f}); not used")
    offset_s = float(lag / RATE_HZ + lead_r - lead_l)
    return (offset_s * fps, confidence,
            {"offset_s": offset_s, "audio_start_after_video_s": [lead_l, lead_r]}), None
