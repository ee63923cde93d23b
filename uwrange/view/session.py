"""What ``uwrange view`` serves: the frames it was given, their calibration, the measurements.

A :class:`ViewSession` holds no web code: the server (:mod:`uwrange.view.server`) turns each
request into one call here, and every call takes indices and numbers, never a path, so no
part of a request can reach the file system. Frames are read on demand from the source the
user named (a pair, folders, globs, videos: :mod:`uwrange.io.sources`), a couple kept in
memory; the calibration's tables (:class:`~uwrange.points.StereoPoints`: the rectification,
seconds to build at full size) are built once, in the background, as the page loads.
"""

from __future__ import annotations

import math
import os
import threading
import time
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.pipeline.config import RunConfig

__all__ = ["ViewSession", "ViewSettings"]

#: Frames (both halves, decoded) kept in memory: the one on screen and the one before.
_CACHED_FRAMES = 2


@dataclass(frozen=True, kw_only=True)
class ViewSettings:
    """What the page measures with: the working range and the click noise of a given point.

    Attributes
    ----------
    min_distance_m, max_distance_m : float
        Depths Z searched for a match (``measure``'s ``--min-distance``/``--max-distance``;
        the run config's defaults).
    click_noise_px : float
        Localisation noise (1 sigma) of a clicked point, px.
    """

    min_distance_m: float = RunConfig.min_distance_m
    max_distance_m: float = RunConfig.max_distance_m
    click_noise_px: float = 0.5

    def __post_init__(self) -> None:
        if not (math.isfinite(self.min_distance_m) and 0 < self.min_distance_m
                < self.max_distance_m):
            raise InputError(f"expected 0 < --min-distance < --max-distance, got "
                             f"{self.min_distance_m} and {self.max_distance_m} m")
        if not (math.isfinite(self.click_noise_px) and self.click_noise_px > 0):
            raise InputError(f"expected a click noise > 0 px, got {self.click_noise_px}")


class SessionStopping(RuntimeError):
    """Raised by :meth:`ViewSession.working` once :meth:`ViewSession.stop` has been called."""


class ViewSession:
    """The frames, calibration and measurement list behind one ``uwrange view`` page.

    Parameters
    ----------
    left, right : str or path-like
        What ``measure`` takes: two images, two folders, two quoted globs or two videos
        (``right`` None with ``side_by_side``).
    calib : str or path-like
        The calibration file.
    store : MeasurementStore
        Where the measurements are kept (:mod:`uwrange.view.store`).
    settings : ViewSettings, optional
    side_by_side : bool, optional
    every, start, stop : optional
        Thinning of a sequence, as ``measure`` takes it (:func:`~uwrange.io.sources.open_source`).
    run_config : RunConfig, optional
        The pipeline's configuration for "click a target" (its model, matcher); its working
        distances are replaced by ``settings``'.

    Raises
    ------
    InputError, ImageError, CalibrationFileError
        From opening the source or reading the calibration; a frame of another size than
        the calibration's.
    """

    def __init__(self, left, right, calib, store, *, settings: ViewSettings = ViewSettings(),
                 side_by_side: bool = False, every: int = 1, start=None, stop=None,
                 run_config: RunConfig | None = None) -> None:
        from uwrange.calib.file import read_calibration
        from uwrange.io.sources import open_source

        self.settings = settings
        self.store = store
        self.calib_path = Path(calib)
        self.calibration = read_calibration(calib)
        self._open = lambda **kw: open_source(left, right, side_by_side=side_by_side, **kw)
        store.bind({"left": os.path.abspath(os.fsdecode(left)),
                    "right": None if right is None else os.path.abspath(os.fsdecode(right)),
                    "side_by_side": bool(side_by_side)})
        source = self._open(every=every, start=start, stop=stop)
        self.source_kind = source.kind
        self.description = source.describe()
        self.frame_indices: tuple[int, ...] = tuple(source.indices())  # never empty: open_source
        self._frames: OrderedDict[int, tuple] = OrderedDict()
        self._grey: OrderedDict[int, tuple] = OrderedDict()
        self._frame_lock = threading.Lock()
        self._prepared = None
        self._rect_error: BaseException | None = None
        self._rect_ready = threading.Event()
        self._rect_lock = threading.Lock()
        self._rect_started = False
        self._measure_lock = threading.Lock()
        self._run_config = (run_config or RunConfig()).with_overrides(
            min_distance_m=settings.min_distance_m, max_distance_m=settings.max_distance_m)
        self._pipeline = None
        self._pipeline_lock = threading.Lock()
        self._work = threading.Condition()
        self._working = 0
        self._stopping = False
        self.frame(0)  # fail now, not in the browser, on an unreadable or mis-sized first pair

    # ------------------------------------------------------------------ frames
    def _position(self, position: int) -> int:
        if not isinstance(position, int) or isinstance(position, bool) or not (
                0 <= position < len(self.frame_indices)):
            raise InputError(f"expected a frame position 0..{len(self.frame_indices) - 1}, got "
                             f"{position!r}")
        return self.frame_indices[position]

    def frame(self, position: int) -> tuple[int, np.ndarray, np.ndarray, str, str]:
        """``(frame index, left, right, left label, right label)`` of the ``position``-th frame.

        Raises
        ------
        InputError
            A position outside the sequence, or a frame of another size than the calibration.
        ImageError
            The frame cannot be read.
        """
        index = self._position(position)
        with self._frame_lock:
            if index in self._frames:
                self._frames.move_to_end(index)
                return self._frames[index]
        frame = next(iter(self._open(start=index, stop=index + 1)))
        w, h = self.calibration.image_size
        for side, image in (("left", frame.left), ("right", frame.right)):
            if image.shape[:2] != (h, w):
                raise InputError(f"expected {side} images of {w}x{h} px (the calibrated size), "
                                 f"got {image.shape[1]}x{image.shape[0]} at frame {index}")
        item = (frame.index, frame.left, frame.right, frame.left_label, frame.right_label)
        with self._frame_lock:
            self._frames[index] = item
            while len(self._frames) > _CACHED_FRAMES:
                self._frames.popitem(last=False)
        return item

    def _gray_frame(self, position: int) -> tuple[int, np.ndarray, np.ndarray]:
        """``(frame index, left, right)`` in grey, once per frame: the matcher correlates grey
        levels (the same ``to_gray`` it applies to colour), so every click skips the
        conversion."""
        from uwrange.io.images import to_gray

        index = self._position(position)
        with self._frame_lock:
            if index in self._grey:
                return self._grey[index]
        _, left, right, _, _ = self.frame(position)
        item = (index, to_gray(left), to_gray(right))
        with self._frame_lock:
            self._grey[index] = item
            while len(self._grey) > _CACHED_FRAMES:
                self._grey.popitem(last=False)
        return item

    def frame_png(self, position: int, side: str) -> bytes:
        """One half of a frame as PNG bytes: exactly the pixels that are measured.

        Raises
        ------
        InputError
            ``side`` is not ``left`` or ``right``; see :meth:`frame`.
        """
        if side not in ("left", "right"):
            raise InputError(f"expected side 'left' or 'right', got {side!r}")
        _, left, right, _, _ = self.frame(position)
        ok, data = cv2.imencode(".png", left if side == "left" else right,
                                [cv2.IMWRITE_PNG_COMPRESSION, 1])
        if not ok:  # pragma: no cover - OpenCV encodes any uint8 BGR image
            raise InputError(f"could not encode the {side} image of frame {position} as PNG")
        return data.tobytes()

    # ------------------------------------------------------------------ calibration tables
    def start(self) -> None:
        """Build the calibration's tables, then the target pipeline's, in a background thread
        (the page loads meanwhile; the first click does not wait for them)."""
        threading.Thread(target=self._warm_up, name="uwrange-view-tables", daemon=True).start()

    def _warm_up(self) -> None:
        try:
            with self.working():
                self.prepared()
                self._target_pipeline()
        except Exception:  # noqa: BLE001 - stopping, or the request that needs them raises it
            pass

    # ------------------------------------------------------------------ stopping
    @contextmanager
    def working(self):
        """Hold the session open while the block runs (a request, the warm-up).

        :meth:`stop` waits for every such block to end. The reason: the interpreter must not
        exit while a daemon thread is inside OpenCV or onnxruntime, whose native threads then
        end the process with ``std::terminate`` (exit -6 instead of a clean stop).

        Raises
        ------
        SessionStopping
            :meth:`stop` has been called: no new work starts.
        """
        with self._work:
            if self._stopping:
                raise SessionStopping("the viewer is stopping")
            self._working += 1
        try:
            yield
        finally:
            with self._work:
                self._working -= 1
                self._work.notify_all()

    def busy(self) -> bool:
        """True while a request or the warm-up is running."""
        with self._work:
            return self._working > 0

    def stop(self, timeout_s: float | None = None) -> bool:
        """Refuse new work and wait for the running work to end.

        Parameters
        ----------
        timeout_s : float or None, optional
            The longest wait in seconds; None waits as long as it takes.

        Returns
        -------
        bool
            True when nothing runs any more; False when ``timeout_s`` passed first.
        """
        with self._work:
            self._stopping = True
            return self._work.wait_for(lambda: self._working == 0, timeout_s)

    def prepared(self):
        """The calibration's :class:`~uwrange.points.StereoPoints` (built once; waits for them).

        Raises
        ------
        Exception
            Whatever building them raised (a calibration whose rectification fails).
        """
        from uwrange.points import StereoPoints

        with self._rect_lock:
            build_here, self._rect_started = not self._rect_started, True
        if build_here:
            try:
                self._prepared = StereoPoints(self.calibration)
            except BaseException as exc:  # reported to every request that needs it
                self._rect_error = exc
            finally:
                self._rect_ready.set()
        self._rect_ready.wait()
        if self._rect_error is not None:
            raise self._rect_error
        return self._prepared

    # ------------------------------------------------------------------ geometry
    def info(self) -> dict:
        """What the page needs to lay itself out."""
        w, h = self.calibration.image_size
        labels = [os.path.basename(self.frame(0)[3]), os.path.basename(self.frame(0)[4])]
        return {"frames": list(self.frame_indices), "image_size": [w, h],
                "source": self.description, "kind": self.source_kind,
                "files": labels, "calibration": self.calib_path.name,
                "refraction_model": self.calibration.refraction_model,
                "min_distance_m": self.settings.min_distance_m,
                "max_distance_m": self.settings.max_distance_m,
                "store": str(self.store.path)}

    def epipolar(self, position: int, left_uv) -> dict:
        """The epipolar curve of a raw left pixel in the raw right image (JSON-ready).

        Raises
        ------
        InputError
            A bad position or pixel (:func:`~uwrange.view.epipolar.epipolar_curve`).
        """
        from uwrange.view.epipolar import epipolar_curve

        self._position(position)
        curve = epipolar_curve(self.calibration, self.prepared().rectification, left_uv,
                               min_distance_m=self.settings.min_distance_m,
                               max_distance_m=self.settings.max_distance_m)
        return curve.to_json()

    # ------------------------------------------------------------------ measurements
    def measurements(self) -> list[dict]:
        """The list, in the order made (each a record of :meth:`measure`)."""
        return self.store.records()

    def measure(self, position: int, left, right=None, *, label: str | None = None) -> dict:
        """Measure one point (its 3D position) or two (a length) and save the list.

        Parameters
        ----------
        position : int
            The frame's position in the sequence (0 for a pair).
        left : sequence of 1 or 2 (u, v)
            Raw left pixels.
        right : sequence of (u, v) or None, optional
            Raw right pixels given by the user, one per left pixel; None (or a None entry):
            found by the matcher.
        label : str or None, optional

        Returns
        -------
        dict
            The saved record: ``id``, ``frame`` (index), ``kind`` (``point``/``length``),
            ``label``, ``left``, ``right`` (as given), ``result`` (``point_to_json`` /
            ``length_to_json``) and ``timing_ms`` (``measure``, ``save``).

        Raises
        ------
        InputError
            Not one or two pixels of two finite numbers, a right list of another length, a
            pixel outside the image (from the measurement).
        NoTargetError
            Nothing measurable at the pixels (the matcher's reason).
        """
        left_uv = _pixels(left, "left", allow_none=False)
        if len(left_uv) not in (1, 2):
            raise InputError(f"expected 1 point (a position) or 2 (a length) in 'left', got "
                             f"{len(left_uv)}")
        right_uv = [None] * len(left_uv) if right is None else _pixels(right, "right")
        if len(right_uv) != len(left_uv):
            raise InputError(f"expected as many 'right' entries as 'left' ({len(left_uv)}), got "
                             f"{len(right_uv)}")
        started = time.perf_counter()
        index, result, measurement = self._measure(position, left_uv, right_uv, label)
        measured = time.perf_counter()
        record = self.store.add(_record(index, left_uv, right_uv, label, result, measurement))
        # Where the time went (the page's latency report); not part of the saved list.
        record["timing_ms"] = {"measure": 1000 * (measured - started),
                               "save": 1000 * (time.perf_counter() - measured)}
        return record

    def _measure(self, position, left_uv, right_uv, label):
        """``(frame index, JSON document, measurement object)`` of one point or length."""
        from uwrange.points import length_to_json, measure_length, measure_points, point_to_json

        index, left, right = self._gray_frame(position)
        s = self.settings
        common = dict(min_distance_m=s.min_distance_m, max_distance_m=s.max_distance_m,
                      click_noise_px=s.click_noise_px, prepared=self.prepared())
        with self._measure_lock:  # one at a time: the matcher is CPU-bound anyway
            if len(left_uv) == 1:
                given = None if right_uv[0] is None else np.array([right_uv[0]], np.float64)
                point = measure_points(left, right, self.calibration,
                                       np.array(left_uv, np.float64), right_uv=given, **common)[0]
                return index, point_to_json(point), point
            length = measure_length(left, right, self.calibration, left_uv[0], left_uv[1],
                                    from_right_uv=right_uv[0], to_right_uv=right_uv[1],
                                    label=label, **common)
            return index, length_to_json(length), length

    def restore(self) -> int:
        """Measure the store's saved measurements again on this run's frames (a reopened job).

        Returns
        -------
        int
            How many were restored (the files are not rewritten until the next change).

        Raises
        ------
        InputError
            A saved measurement of a frame this run does not have (another source?).
        """
        count = 0
        for saved in self.store.saved():
            if saved.frame not in self.frame_indices:
                raise InputError(f"expected the saved measurements of {self.store.path} to be of "
                                 f"frames of {self.description}, got frame {saved.frame}; open "
                                 "the same LEFT RIGHT, or another --out folder")
            position = self.frame_indices.index(saved.frame)
            _, result, measurement = self._measure(position, list(saved.left), list(saved.right),
                                                   saved.label)
            self.store.add(_record(saved.frame, saved.left, saved.right, saved.label, result,
                                   measurement), save=False)
            count += 1
        return count

    def update(self, ident: int, *, label: str | None = None, right=None, relabel: bool = False,
               remeasure: bool = False) -> dict:
        """Relabel a measurement, or measure it again with right pixels given (a dragged match).

        Raises
        ------
        InputError
            No measurement ``ident``; a bad ``right`` (see :meth:`measure`).
        """
        record = self.store.get(ident)
        label = label if relabel else record["label"]
        right_uv = record["right"] if not remeasure else _pixels(right, "right")
        if len(right_uv) != len(record["left"]):
            raise InputError(f"expected {len(record['left'])} 'right' entries, got {len(right_uv)}")
        position = self.frame_indices.index(record["frame"])
        # Measured again for a new label too: the label is part of a length's result.
        index, result, measurement = self._measure(
            position, [tuple(p) for p in record["left"]],
            [None if p is None else tuple(p) for p in right_uv], label)
        return self.store.replace(ident, _record(index, record["left"], right_uv, label, result,
                                                 measurement))

    def target(self, position: int, left_uv) -> dict:
        """The target under a raw left pixel: ``measure --target-at`` through the pipeline.

        Parameters
        ----------
        position : int
        left_uv : sequence of 2 float

        Returns
        -------
        dict
            ``frame``, ``at``, ``target`` (the pipeline's target measurement: depth, range,
            size, 95 % uncertainty, valid fraction, reliability) and ``outline``: the target
            mask's outer contours as raw left-image polygons (lists of ``[u, v]``).

        Raises
        ------
        InputError
            A pixel that is not two finite numbers inside the image.
        NoTargetError
            Nothing measurable there (the pipeline's reason).
        """
        from uwrange.pipeline.request import MeasureRequest, TargetSource

        uv = _pixels([left_uv], "at", allow_none=False)[0]
        w, h = self.calibration.image_size
        if not (-0.5 <= uv[0] <= w - 0.5 and -0.5 <= uv[1] <= h - 0.5):
            raise InputError(f"expected a pixel inside the {w}x{h} left image, got "
                             f"({uv[0]:g}, {uv[1]:g})")
        index, left, right, _, _ = self.frame(position)
        pipeline = self._target_pipeline()
        with self._measure_lock:
            result = pipeline.measure_pair(
                left, right, MeasureRequest(source=TargetSource("target-at", seed_uv=uv)))
        return {"frame": index, "at": list(uv), "target": result.targets[0].to_dict(),
                "outline": _outline(result.target_masks[0], self.calibration)}

    def _target_pipeline(self):
        """The :class:`~uwrange.pipeline.run.Pipeline` of "click a target", built once."""
        from uwrange.pipeline.run import Pipeline

        with self._pipeline_lock:
            if self._pipeline is None:
                self._pipeline = Pipeline(self.calibration, self._run_config)
            return self._pipeline

    def delete(self, ident: int) -> None:
        """Remove a measurement from the list and the file.

        Raises
        ------
        InputError
            No measurement ``ident``.
        """
        self.store.delete(ident)


def _outline(mask_rect: np.ndarray, calib) -> list[list[list[float]]]:
    """Outer contours of a rectified-frame mask as raw left polygons (1.5 px simplified)."""
    from uwrange.calib.rectification import unrectify_points

    contours, _ = cv2.findContours(np.ascontiguousarray(mask_rect, np.uint8), cv2.RETR_EXTERNAL,
                                   cv2.CHAIN_APPROX_SIMPLE)
    polygons = []
    for contour in contours:
        simple = cv2.approxPolyDP(contour, 1.5, True).reshape(-1, 2).astype(np.float64)
        if len(simple) >= 3:
            raw = unrectify_points(simple, calib, "left")
            polygons.append(np.round(raw[np.all(np.isfinite(raw), axis=1)], 2).tolist())
    return polygons


def _record(frame: int, left_uv, right_uv, label, result: dict, measurement) -> dict:
    return {"frame": frame, "kind": "point" if len(left_uv) == 1 else "length", "label": label,
            "left": [list(p) for p in left_uv],
            "right": [None if p is None else list(p) for p in right_uv], "result": result,
            "measurement": measurement}


def _pixels(value, what: str, *, allow_none: bool = True) -> list:
    """A JSON list of ``[u, v]`` (or null where allowed) as tuples of finite floats."""
    if not isinstance(value, (list, tuple)) or not value:
        raise InputError(f"expected '{what}' as a list of [u, v] pixels, got {value!r}")
    out = []
    for item in value:
        if item is None and allow_none:
            out.append(None)
            continue
        if not (isinstance(item, (list, tuple)) and len(item) == 2 and all(
                isinstance(c, (int, float)) and not isinstance(c, bool) for c in item)):
            raise InputError(f"expected each '{what}' pixel as [u, v], got {item!r}")
        u, v = float(item[0]), float(item[1])
        if not (math.isfinite(u) and math.isfinite(v)):
            raise InputError(f"expected finite pixel coordinates in '{what}', got {item!r}")
        out.append((u, v))
    return out
