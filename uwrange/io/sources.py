"""Frame sources: stereo pairs from image files, folders, globs, videos and side-by-side streams.

A source turns what the user named on the command line into a lazy stream of stereo pairs,
one :class:`Frame` at a time, so that memory stays constant however long the dive:

==================  ==========================================================================
LEFT / RIGHT        pairs
==================  ==========================================================================
two image files     one pair (frame 0)
two folders         the images of each folder (by extension), matched by file name
two quoted globs    the files each pattern matches, matched like folders
two video files     frames paired by index (``cv2.VideoCapture``); both must have the same
                    frame count
one of the above    with ``side_by_side``: each image or video frame holds the left half and
                    the right half of one sensor (``calibrate --side-by-side`` does the same)
==================  ==========================================================================

File names match when they are equal after removing the side words: ``left``/``right``
anywhere in the name (any case) and the tokens ``l``/``r`` between separators, so
``left/0001.png`` ~ ``right/0001.png`` and ``cam_left_0001.png`` ~ ``cam_right_0001.png``.
Pairs are taken in sorted file-name order.

Thinning: ``every`` keeps every N-th frame; ``start`` / ``stop`` are a frame index
(``"120"``) or, for videos, a time in seconds (``"12.5s"``); ``start`` is inclusive, ``stop``
exclusive (like a Python slice), both counted in frames of the full sequence before ``every``.
"""

from __future__ import annotations

import glob as globlib
import math
import os
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import numpy as np

from uwrange.errors import ImageError, InputError

__all__ = [
    "IMAGE_EXTENSIONS",
    "VIDEO_EXTENSIONS",
    "Frame",
    "FrameError",
    "FrameSource",
    "Position",
    "open_source",
    "parse_position",
    "read_video",
    "video_info",
    "source_kind",
]

#: File suffixes taken as still images (lower case).
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".tif", ".tiff", ".bmp", ".pgm", ".ppm", ".pnm",
                    ".webp", ".jp2")
#: File suffixes taken as videos (lower case).
VIDEO_EXTENSIONS = (".avi", ".mp4", ".mov", ".mkv", ".m4v", ".mpg", ".mpeg", ".wmv", ".webm",
                    ".mts", ".m2ts", ".ts", ".flv", ".h264", ".h265", ".hevc")
_GLOB_CHARS = set("*?[")
_SHOWN = 5  # how many unmatched names an error lists


class Frame(NamedTuple):
    """One stereo pair of a sequence.

    Attributes
    ----------
    index : int
        Frame index in the full sequence (before ``every``/``start``), from 0.
    time_s : float or None
        Time of the frame in seconds from the start of a video (``index / fps``); None for
        images.
    left_label, right_label : str
        Where the halves came from: the image files, or the video file(s).
    left, right : ndarray
        BGR (H, W, 3) uint8 images.
    """

    index: int
    time_s: float | None
    left_label: str
    right_label: str
    left: np.ndarray
    right: np.ndarray


class FrameError(NamedTuple):
    """A frame that could not be read; yielded instead of a :class:`Frame` on request.

    ``error`` names the frame index and the file.
    """

    index: int
    time_s: float | None
    left_label: str
    right_label: str
    error: ImageError


@dataclass(frozen=True)
class Position:
    """A ``start``/``stop`` position: a frame index or a time in seconds (exactly one set)."""

    frame: int | None = None
    time_s: float | None = None

    def __post_init__(self) -> None:
        if (self.frame is None) == (self.time_s is None):
            raise InputError("expected a position as a frame index or a time, got both or neither")
        if self.frame is not None and self.frame < 0:
            raise InputError(f"expected a frame index >= 0, got {self.frame}")
        if self.time_s is not None and not (math.isfinite(self.time_s) and self.time_s >= 0):
            raise InputError(f"expected a time >= 0 s, got {self.time_s}")

    def to_frame(self, fps: float | None, option: str) -> int:
        """The first frame index at or after this position (``ceil(t fps)`` for a time).

        Raises
        ------
        InputError
            A time for a source without a frame rate (images).
        """
        if self.frame is not None:
            return self.frame
        if not fps:
            raise InputError(f"expected {option} as a frame index for images (they have no "
                             f"frame rate), got {self.time_s:g}s; give a number without 's'")
        # 1e-9: a time given as exactly k / fps selects frame k despite rounding
        return int(math.ceil(self.time_s * fps - 1e-9))


def parse_position(text: str | int | None, option: str = "--start") -> Position | None:
    """``"120"`` -> frame 120; ``"12.5s"`` -> 12.5 seconds; None stays None.

    Raises
    ------
    InputError
        Neither a non-negative integer nor a number of seconds ending in ``s``.
    """
    if text is None:
        return None
    if isinstance(text, int):
        return Position(frame=text)
    s = str(text).strip().lower()
    try:
        value = float(s[:-1]) if s.endswith("s") else int(s)
    except ValueError:
        raise InputError(f"expected {option} as a frame index (120) or seconds (12.5s), got "
                         f"{text!r}") from None
    return Position(time_s=value) if s.endswith("s") else Position(frame=value)


def _has_glob(text: str) -> bool:
    return any(c in _GLOB_CHARS for c in text)


def source_kind(path: str | os.PathLike) -> str:
    """What a LEFT/RIGHT argument names: ``"dir"``, ``"glob"``, ``"video"`` or ``"image"``.

    An existing folder is a ``dir``; a name with ``*``, ``?`` or ``[`` that is not an existing
    file is a ``glob``; a file with a video suffix (:data:`VIDEO_EXTENSIONS`) is a ``video``;
    anything else (including a missing file, so that reading it says so) is an ``image``.
    """
    p = Path(path)
    if p.is_dir():
        return "dir"
    if _has_glob(str(path)) and not p.exists():
        return "glob"
    if p.suffix.lower() in VIDEO_EXTENSIONS:
        return "video"
    return "image"


def _side_key(path: Path) -> str:
    """The name with the side words removed (``left``/``right``, tokens ``l``/``r``)."""
    stem = re.sub(r"left|right", "", path.stem.lower())
    tokens = re.split(r"([_\-. ]+)", stem)
    return "".join(t for t in tokens if t not in ("l", "r")).strip("_-. ")


def _list_images(arg: str, kind: str) -> list[Path]:
    if kind == "dir":
        files = [p for p in Path(arg).iterdir()
                 if p.is_file() and not p.name.startswith(".") and p.suffix.lower() in IMAGE_EXTENSIONS]
        where = f"the folder {arg}"
    else:
        files = [Path(p) for p in globlib.glob(arg) if Path(p).is_file()]
        where = f"the pattern {arg!r}"
    if not files:
        raise InputError(f"expected images ({', '.join(IMAGE_EXTENSIONS[:4])}, ...) in {where}, "
                         "got none; check the path (quote a glob so the shell does not expand it)")
    return sorted(files, key=lambda p: p.name)


def same_file_contents(left: str | os.PathLike, right: str | os.PathLike, *,
                    contents: bool = True) -> bool:
    """True if both names are one file (path or inode), or, with ``contents``, two files of
    identical bytes (compared only when their sizes are equal)."""
    try:
        if os.path.samefile(left, right):
            return True
        if not contents or os.path.getsize(left) != os.path.getsize(right):
            return False
        return Path(left).read_bytes() == Path(right).read_bytes()
    except OSError:
        return False


def refuse_same_pairs(pairs, *, contents: bool = True, hint: str = "") -> None:
    """Refuse left/right pairs whose two images are one file or the same image.

    Parameters
    ----------
    pairs : iterable of (path, path or None)
    contents : bool, optional
        Also compare the bytes of files of equal size (calibration sets: a few dozen files);
        a long sequence is checked by identity only.
    hint : str, optional
        What to change, appended to the message.

    Raises
    ------
    InputError
        The first such pair, named: a view of it has no baseline (every disparity 0).
    """
    for left, right in pairs:
        if right is not None and same_file_contents(left, right, contents=contents):
            how = "the same file" if same_file_contents(left, right, contents=False) else \
                "identical images"
            raise InputError(f"expected a left and a right image of each view, got {how} "
                             f"({os.fsdecode(left)} and {os.fsdecode(right)}): no baseline can "
                             f"be measured{'; ' + hint if hint else ''}")


def _pair_files(left: list[Path], right: list[Path], left_arg: str, right_arg: str
                ) -> list[tuple[Path, Path]]:
    """Pairs of files matched by name (see the module docstring).

    Raises
    ------
    InputError
        Unequal counts, or names that do not match; the first few are listed.
    """
    lk = {_side_key(p): p for p in left}
    rk = {_side_key(p): p for p in right}
    if len(lk) != len(left) or len(rk) != len(right):
        raise InputError(f"expected distinct frame names in {left_arg} and {right_arg}, got names "
                         "that differ only by left/right: rename them")
    only_l = sorted(set(lk) - set(rk))
    only_r = sorted(set(rk) - set(lk))
    if len(left) != len(right) or only_l or only_r:
        parts = []
        if only_l:
            parts.append(f"in LEFT only: {', '.join(lk[k].name for k in only_l[:_SHOWN])}"
                         + (f" (+{len(only_l) - _SHOWN} more)" if len(only_l) > _SHOWN else ""))
        if only_r:
            parts.append(f"in RIGHT only: {', '.join(rk[k].name for k in only_r[:_SHOWN])}"
                         + (f" (+{len(only_r) - _SHOWN} more)" if len(only_r) > _SHOWN else ""))
        counts = (f"unequal counts ({len(left)} in {left_arg}, {len(right)} in {right_arg})"
                  if len(left) != len(right) else f"{len(only_l) + len(only_r)} unmatched names")
        raise InputError(f"expected left and right images matched by file name, got {counts}; "
                         f"{'; '.join(parts)}; names match after removing left/right")
    return [(lk[k], rk[k]) for k in sorted(lk, key=lambda k: lk[k].name)]


def _video_capture(cv2, path: Path):
    """``cv2.VideoCapture`` of ``path``, also for names that are not UTF-8.

    OpenCV takes the name as UTF-8 text and may crash on other bytes; such a file is opened
    through a temporary symbolic link with an ASCII name (removed once open: the decoder holds
    the file, not the name).
    """
    try:
        os.fsdecode(path).encode("utf-8")
    except UnicodeEncodeError:
        import tempfile

        with tempfile.TemporaryDirectory(prefix="uwrange-video-") as tmp:
            link = Path(tmp) / f"video{path.suffix.encode('ascii', 'ignore').decode()}"
            os.symlink(os.path.abspath(path), link)
            return cv2.VideoCapture(str(link))
    return cv2.VideoCapture(str(path))


def _open_video(path: str):
    import cv2

    if not Path(path).is_file():
        raise ImageError(f"expected a video file at {path}, got no such file; check the name")
    cap = _video_capture(cv2, Path(path))
    if not cap.isOpened():
        cap.release()
        raise ImageError(f"expected a video OpenCV can open at {path}, got one it cannot (codec "
                         "or container not supported by this OpenCV build); convert it, e.g. "
                         "to FFV1 in .avi, or extract its frames into a folder of PNGs")
    count = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    return cap, (count if count > 0 else None), fps


def video_info(path: str | os.PathLike) -> tuple[int | None, float | None, tuple[int, int]]:
    """Frame count (None when the file does not say), frame rate and ``(width, height)``.

    Raises
    ------
    ImageError
        No such file, or a file OpenCV cannot open as a video.
    """
    import cv2

    cap, count, fps = _open_video(os.fspath(path))
    try:
        size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    finally:
        cap.release()
    return count, fps, size


def read_video(path: str | os.PathLike, *, keep: Callable[[int], bool] | None = None
               ) -> Iterator[tuple[int, np.ndarray | None]]:
    """Decode one video in order: ``(index, BGR frame)``, the frame None where ``keep`` says no.

    Every frame is grabbed (so indices stay exact); only those ``keep(index)`` accepts are
    decoded to BGR. The stream ends at the first frame that cannot be grabbed.

    Raises
    ------
    ImageError
        No such file, or a file OpenCV cannot open as a video.
    """
    cap = _open_video(os.fspath(path))[0]
    try:
        index = 0
        while cap.grab():
            frame = None
            if keep is None or keep(index):
                ok, frame = cap.retrieve()
                if not ok:
                    return
            yield index, frame
            index += 1
    finally:
        cap.release()


def _split(image: np.ndarray, label: str) -> tuple[np.ndarray, np.ndarray]:
    w = image.shape[1]
    if w % 2:
        raise ImageError(f"expected a side-by-side frame of even width at {label}, got "
                         f"{w} px: the left and right halves must be the same size")
    return image[:, : w // 2], image[:, w // 2:]


class FrameSource:
    """A lazy stream of stereo pairs (see the module docstring for what LEFT/RIGHT may be).

    Use :func:`open_source` to build one. Iterating yields :class:`Frame` objects and raises
    :class:`~uwrange.errors.ImageError` (naming the frame and file) on a frame that cannot be
    read; :meth:`frames` with ``errors="yield"`` yields a :class:`FrameError` instead and
    goes on. Each iteration opens the files or videos afresh; only one pair is in memory.

    Attributes
    ----------
    kind : str
        ``image``, ``dir``, ``glob`` or ``video``.
    side_by_side : bool
    fps : float or None
        Frame rate of a video source.
    total_frames : int or None
        Frames in the full sequence (None when a video does not say).
    right_gray : bool
        Image files: the right images are decoded in grey (:func:`open_source`).
    """

    def __init__(self, kind: str, left: str, right: str | None, *, side_by_side: bool,
                 pairs: list[tuple[Path, Path | None]] | None, total_frames: int | None,
                 fps: float | None, every: int, start: int, stop: int | None,
                 offset_frames: int = 0, right_gray: bool = False) -> None:
        self.kind, self.left, self.right, self.side_by_side = kind, left, right, side_by_side
        self.right_gray = right_gray
        self._pairs = pairs
        self.total_frames, self.fps = total_frames, fps
        self.every, self.start, self.stop = every, start, stop
        self.offset_frames = offset_frames

    # ------------------------------------------------------------------ selection
    def indices(self) -> range:
        """The selected frame indices (open-ended videos: up to the claimed count)."""
        end = self.total_frames if self.stop is None else (
            self.stop if self.total_frames is None else min(self.stop, self.total_frames))
        return range(self.start, end if end is not None else self.start, self.every)

    def __len__(self) -> int:
        """Number of selected frames (0 for a video that does not give its count)."""
        return len(self.indices())

    def _wanted(self, index: int) -> bool:
        return index >= self.start and (index - self.start) % self.every == 0 and (
            self.stop is None or index < self.stop)

    def _time(self, index: int) -> float | None:
        return index / self.fps if self.fps else None

    # ------------------------------------------------------------------ iteration
    def __iter__(self) -> Iterator[Frame]:
        for item in self.frames(errors="raise"):
            yield item  # type: ignore[misc]

    def frames(self, *, errors: str = "raise") -> Iterator[Frame | FrameError]:
        """Yield the selected frames; ``errors="yield"`` yields a :class:`FrameError` for a
        frame that cannot be read instead of raising."""
        if errors not in ("raise", "yield"):
            raise InputError(f"expected errors 'raise' or 'yield', got {errors!r}")
        gen = self._video_frames() if self.kind == "video" else self._file_frames()
        for item in gen:
            if isinstance(item, FrameError) and errors == "raise":
                raise item.error
            yield item

    def _file_frames(self) -> Iterator[Frame | FrameError]:
        from uwrange.io.images import read_image

        assert self._pairs is not None
        for index in self.indices():
            lp, rp = self._pairs[index]
            right_label = str(rp if rp is not None else lp)
            try:
                if self.side_by_side:
                    left, right = _split(read_image(lp), str(lp))
                else:
                    left = read_image(lp)
                    right = read_image(rp, mode="gray" if self.right_gray else "color")
            except ImageError as exc:
                yield FrameError(index, None, str(lp), right_label,
                                 ImageError(f"frame {index}: {exc}"))
                continue
            yield Frame(index, None, str(lp), right_label, left, right)

    def _video_frames(self) -> Iterator[Frame | FrameError]:
        caps = [_open_video(self.left)[0]]
        if not self.side_by_side:
            caps.append(_open_video(self.right)[0])
        names = [self.left] + ([] if self.side_by_side else [self.right])
        right_label = self.left if self.side_by_side else self.right
        # Known length: up to the last selected frame; unknown: until the stream ends.
        end = (self.indices()[-1] + 1 if len(self) else 0) if self.total_frames is not None \
            else self.stop
        try:
            index, failures = 0, 0
            # A right video that started later (offset < 0) has no partner for the first left
            # frames; one that started earlier (offset > 0) has frames before left frame 0.
            for cap, skip in zip(caps, (max(0, -self.offset_frames), max(0, self.offset_frames))):
                for _ in range(skip):
                    cap.grab()
            index = max(0, -self.offset_frames)
            while end is None or index < end:
                wanted = self._wanted(index)
                images, failed = [], None
                for cap, name in zip(caps, names):
                    # grab() for every frame, retrieve() (decode to BGR) only for wanted
                    # ones: thinning a long dive stays cheap.
                    ok = cap.grab()
                    image = cap.retrieve()[1] if ok and wanted else None
                    if not ok or (wanted and image is None):
                        failed = failed or name
                    images.append(image)
                if failed is not None:
                    if self.total_frames is None:
                        return  # the end of a video that does not give its length
                    failures += 1
                    if failures > 1:  # two in a row: the file ends early, say so once
                        yield FrameError(index, self._time(index), self.left, right_label,
                                         ImageError(f"frame {index}: {failed} cannot be "
                                                    f"decoded from frame {index - 1} on (it claims "
                                                    f"{self.total_frames} frames): truncated?"))
                        return
                    if wanted:
                        yield FrameError(index, self._time(index), self.left, right_label,
                                         ImageError(f"frame {index}: could not decode frame "
                                                    f"{index} of {failed} (it claims "
                                                    f"{self.total_frames} frames)"))
                    index += 1
                    continue
                failures = 0
                if wanted:
                    if self.side_by_side:
                        try:
                            left, right = _split(images[0], f"{self.left} frame {index}")
                        except ImageError as exc:
                            yield FrameError(index, self._time(index), self.left, right_label,
                                             ImageError(f"frame {index}: {exc}"))
                            index += 1
                            continue
                    else:
                        left, right = images
                    yield Frame(index, self._time(index), self.left, right_label, left, right)
                index += 1
        finally:
            for cap in caps:
                cap.release()

    def describe(self) -> str:
        """One line for messages: what the source is and how many frames it yields."""
        what = {"image": "image pair", "dir": "folders", "glob": "globs", "video": "videos"}[self.kind]
        if self.side_by_side:
            what = f"side-by-side {what.rstrip('s') if self.kind != 'image' else 'image'}"
        return f"{what} {self.left}" + ("" if self.right is None else f" + {self.right}") + \
            f": {len(self)} frames"


def open_source(left: str | os.PathLike, right: str | os.PathLike | None = None, *,
                side_by_side: bool = False, every: int = 1, start: str | int | None = None,
                stop: str | int | None = None, offset_frames: int = 0,
                right_gray: bool = False) -> FrameSource:
    """Open a stream of stereo pairs from what LEFT and RIGHT name (module docstring).

    Parameters
    ----------
    left, right : str or path-like
        Image files, folders, quoted globs or videos (both of one kind); with
        ``side_by_side`` only ``left`` (``right`` must be None).
    side_by_side : bool
        Each frame holds the left half and the right half of one sensor.
    every : int
        Keep every N-th frame (>= 1).
    start, stop : str or int, optional
        Frame index (``120``) or, for videos, seconds (``"12.5s"``); ``stop`` exclusive.
    offset_frames : int
        Two free-running videos: right frame ``i + offset_frames`` shows what left frame ``i``
        shows (``uwrange sync``). Left frame ``i`` is paired with that right frame, over the
        frames both videos have (their counts may then differ); frame indices and times are
        the left video's.
    right_gray : bool
        Image files (not side by side): decode the right images in grey, (H, W). What the
        matcher needs of them, at about a third of the cost of decoding a colour JPEG; the
        left images stay in colour (the segmenter's input).

    Returns
    -------
    FrameSource
        Lazy; files are only listed (and videos opened to read their length) here.

    Raises
    ------
    InputError
        Mixed kinds, no images, unequal counts or unmatched names (the first few listed),
        videos with different frame counts (without an offset), bad ``every``/``start``/``stop``,
        an offset for anything but two videos, or one that leaves no common frame.
    ImageError
        A video OpenCV cannot open.
    """
    if every < 1:
        raise InputError(f"expected --every >= 1, got {every}")
    start_pos, stop_pos = parse_position(start, "--start"), parse_position(stop, "--stop")
    left_s = os.fspath(left)
    kind = source_kind(left_s)
    if side_by_side:
        if right is not None:
            raise InputError("expected one LEFT source with --side-by-side (its frames hold both "
                             f"halves), got RIGHT too ({right}); drop it")
        right_s = None
    else:
        if right is None:
            raise InputError("expected LEFT and RIGHT (or one source with --side-by-side), got "
                             "only LEFT")
        right_s = os.fspath(right)
        rkind = source_kind(right_s)
        if rkind != kind:
            raise InputError(f"expected LEFT and RIGHT of the same kind, got a {kind} ({left_s}) "
                             f"and a {rkind} ({right_s}); give two folders, two globs, two "
                             "videos or two images")
    if offset_frames and (kind != "video" or right_s is None):
        raise InputError(f"expected two videos (LEFT and RIGHT) with --offset, got a {kind}"
                         f"{' with --side-by-side' if side_by_side else ''}: an offset pairs "
                         "frames of two free-running cameras")
    fps = None
    pairs: list[tuple[Path, Path | None]] | None = None
    if kind == "video":
        cap, total, fps = _open_video(left_s)
        cap.release()
        if right_s is not None:
            cap_r, total_r, _ = _open_video(right_s)
            cap_r.release()
            if offset_frames and total is not None and total_r is not None:
                total = min(total, total_r - offset_frames)  # left frames with a right partner
                if total <= max(0, -offset_frames):
                    raise InputError(f"expected an --offset that leaves frames in common, got "
                                     f"{offset_frames} for videos of {total_r} right frames")
            elif total != total_r:
                raise InputError(f"expected two videos with the same number of frames, got "
                                 f"{total} in {left_s} and {total_r} in {right_s} (frames are "
                                 "paired by index); trim the longer one")
    elif kind == "image":
        pairs = [(Path(left_s), None if right_s is None else Path(right_s))]
        total = 1
    else:
        left_files = _list_images(left_s, kind)
        if right_s is None:
            pairs = [(p, None) for p in left_files]
        else:
            pairs = list(_pair_files(left_files, _list_images(right_s, kind), left_s, right_s))
        total = len(pairs)
    first = 0 if start_pos is None else start_pos.to_frame(fps, "--start")
    first = max(first, -offset_frames)  # left frames before the right video began
    end = None if stop_pos is None else stop_pos.to_frame(fps, "--stop")
    if end is not None and end <= first:
        raise InputError(f"expected --stop after --start, got frames {first}..{end}")
    if total is not None and first >= total:
        raise InputError(f"expected --start before the end of the sequence ({total} frames), "
                         f"got frame {first}")
    if kind in ("dir", "glob") and right_s is not None:
        refuse_same_pairs(pairs, contents=False, hint="LEFT and RIGHT name the same images")
    return FrameSource(kind, left_s, right_s, side_by_side=side_by_side, pairs=pairs,
                       total_frames=total, fps=fps, every=every, start=first, stop=end,
                       offset_frames=offset_frames, right_gray=right_gray)
