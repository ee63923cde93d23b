"""Flash and LED events in a brightness signal, timed below a frame, and matched across streams.

A step of the scene's brightness (a light switched on or off, an LED) that starts inside a
frame's exposure lights that frame in part. With the exposure a box over the frame period
(global shutter, shutter angle 360 degrees), frame ``k`` spans ``[k, k + 1)`` in frame units and
its brightness is ``b0 + f_k (b1 - b0)``, ``f_k`` the lit fraction; over a window of frames
``[a, c]`` with only dark frames before and only lit ones after, the onset is

    t_on = c + 1 - sum_{k=a}^{c} f_k ,   f_k = (b_k - b0) / (b1 - b0),

exact for any onset inside the window (an off step is the same with ``b0`` and ``b1``
swapped). A shorter exposure lights a frame either fully or not (to within the exposure): the
onset is then known to a frame. A pulse shorter than two frames (a photographic flash) is
timed by the centroid of its excess brightness.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FlashEvent", "find_events", "match_events"]

#: A step must exceed this many robust standard deviations of the frame-to-frame brightness
#: change (a scene that moves changes the mean brightness a little every frame).
NOISE_K = 8.0
#: ... and this fraction of the median brightness.
MIN_STEP_FRACTION = 0.04
#: Frames on each side that give the levels before and after a step.
LEVEL_FRAMES = 3


@dataclass(frozen=True)
class FlashEvent:
    """One brightness event.

    Attributes
    ----------
    time_frames : float
        When it happened, in frames of its stream (a step's onset; a pulse's centroid).
    sign : int
        +1 brighter, -1 darker.
    kind : str
        ``"step"`` or ``"pulse"``.
    amplitude : float
        Grey levels.
    """

    time_frames: float
    sign: int
    kind: str
    amplitude: float


def _groups(mask: np.ndarray) -> list[tuple[int, int]]:
    """Runs ``[g, h]`` (inclusive) of True in ``mask``."""
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(mask) - 1))
    return runs


def find_events(brightness: np.ndarray) -> list[FlashEvent]:
    """Steps and pulses of a per-frame brightness signal (module docstring).

    Parameters
    ----------
    brightness : ndarray, shape (N,)
        Mean grey level per frame.

    Returns
    -------
    list of FlashEvent
        In time order; empty when the brightness has no step above the thresholds.
    """
    b = np.asarray(brightness, np.float64)
    if b.size < 2 * LEVEL_FRAMES + 2:
        return []
    db = np.diff(b)
    sigma = 1.4826 * float(np.median(np.abs(db - np.median(db))))
    threshold = max(NOISE_K * sigma, MIN_STEP_FRACTION * float(np.median(b)), 1e-6)
    runs = _groups(np.abs(db) > threshold)
    events: list[FlashEvent] = []
    k = 0
    while k < len(runs):
        g, h = runs[k]
        sign = int(np.sign(db[g:h + 1].sum()))
        # An up step followed within two frames by a down step: a pulse.
        if k + 1 < len(runs) and runs[k + 1][0] - h <= 2 and sign != 0 and \
                int(np.sign(db[runs[k + 1][0]:runs[k + 1][1] + 1].sum())) == -sign:
            h2 = runs[k + 1][1]
            base = np.median(np.concatenate([b[max(0, g - LEVEL_FRAMES):g + 1],
                                             b[h2 + 1:h2 + 1 + LEVEL_FRAMES]]))
            frames = np.arange(g, h2 + 2)
            excess = np.clip(sign * (b[g:h2 + 2] - base), 0, None)
            if excess.sum() > 0:
                events.append(FlashEvent(float((frames * excess).sum() / excess.sum()), sign,
                                         "pulse", float(excess.max())))
            k += 2
            continue
        before = b[max(0, g - LEVEL_FRAMES):g]
        after = b[h + 2:h + 2 + LEVEL_FRAMES]
        if before.size and after.size:
            b0, b1 = float(np.median(before)), float(np.median(after))
            if abs(b1 - b0) > threshold:
                a, c = g, min(h + 1, b.size - 1)
                f = np.clip((b[a:c + 1] - b0) / (b1 - b0), 0.0, 1.0)
                events.append(FlashEvent(float(c + 1 - f.sum()), int(np.sign(b1 - b0)), "step",
                                         abs(b1 - b0)))
        k += 1
    return events


def match_events(left: list[FlashEvent], right: list[FlashEvent], *, max_lag: float,
                 tol_frames: float = 1.5) -> list[tuple[FlashEvent, FlashEvent]]:
    """Pairs of the same events in two streams.

    Every pairing of a left and a right event of the same sign and kind proposes a lag
    (``right - left``, within ``max_lag``); the lag that the most pairs agree with (within
    ``tol_frames``; drift shifts later events a little) is kept, and each left event is paired
    with the right event nearest to it under that lag.

    Returns
    -------
    list of (FlashEvent, FlashEvent)
        Left and right event of each pair, in time order; empty when none agree.
    """
    proposals = [r.time_frames - l.time_frames for l in left for r in right
                 if l.sign == r.sign and l.kind == r.kind
                 and abs(r.time_frames - l.time_frames) <= max_lag]
    if not proposals:
        return []
    support = [sum(abs(p - q) <= tol_frames for q in proposals) for p in proposals]
    best = max(range(len(proposals)), key=lambda i: (support[i], -abs(proposals[i])))
    lag = float(np.median([q for q in proposals if abs(q - proposals[best]) <= tol_frames]))
    pairs, used = [], set()
    for l in left:
        options = [(abs(r.time_frames - l.time_frames - lag), j) for j, r in enumerate(right)
                   if j not in used and r.sign == l.sign and r.kind == l.kind]
        if options:
            err, j = min(options)
            if err <= tol_frames:
                used.add(j)
                pairs.append((l, right[j]))
    return pairs
