"""Reading the next stereo pair on a thread while this one is measured.

Decoding a 1280x960 JPEG pair costs about 20 ms on this project's reference machine
(docs/benchmarks.md), and much of a pair's measuring leaves one of two cores idle (Python
between the OpenCV and onnxruntime calls). :func:`read_ahead` runs an iterator of frames on a
background thread, at most ``depth`` items ahead: image decoding (``cv2.imread``,
``cv2.VideoCapture.read``) releases the GIL, so it overlaps with the caller's work. The items,
their order and any exception raised by the iterator reach the caller exactly as without it.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Iterable, Iterator
from typing import TypeVar

from uwrange.errors import InputError

__all__ = ["read_ahead"]

T = TypeVar("T")

#: Seconds between checks of the stop flag while the reader waits on a full queue.
_POLL_S = 0.05


class _Raised:
    """An exception raised by the source iterator, carried to the caller's thread."""

    def __init__(self, error: BaseException) -> None:
        self.error = error


_END = object()


def read_ahead(items: Iterable[T], depth: int = 1) -> Iterator[T]:
    """Yield ``items`` in order, producing up to ``depth`` of them ahead on a thread.

    Parameters
    ----------
    items : iterable
        The source (e.g. :meth:`uwrange.io.sources.FrameSource.frames`); iterated only on the
        reader thread, so it needs no locking, but must not be iterated elsewhere meanwhile.
    depth : int
        Items produced ahead of the caller (1: the next pair is decoded while this one is
        measured; more only costs memory).

    Yields
    ------
    The items of ``items``, in order.

    Raises
    ------
    InputError
        ``depth < 1``.
    Exception
        Whatever the source raised, re-raised in the caller's thread at the same place in the
        sequence.

    Notes
    -----
    Closing the generator early (an error, Ctrl-C, ``break``) stops the reader within
    :data:`_POLL_S` seconds; it never produces more than ``depth + 1`` items the caller did
    not take.
    """
    if depth < 1:
        raise InputError(f"expected a read-ahead depth >= 1, got {depth}")
    return _generate(items, depth)


def _generate(items: Iterable[T], depth: int) -> Iterator[T]:
    buffer: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                buffer.put(item, timeout=_POLL_S)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put(item):
                    return
        except BaseException as exc:  # carried to the caller, raised there
            put(_Raised(exc))
            return
        put(_END)

    reader = threading.Thread(target=produce, name="uwrange-read-ahead", daemon=True)
    reader.start()
    try:
        while True:
            item = buffer.get()
            if item is _END:
                return
            if isinstance(item, _Raised):
                raise item.error
            yield item
    finally:
        stop.set()
        reader.join()
        # The source's own clean-up (a video's capture released) in this thread, now that
        # the reader no longer runs it.
        close = getattr(items, "close", None)
        if callable(close):
            close()
