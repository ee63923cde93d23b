"""uwrange.io.read_ahead: the same items, in order, errors where they happened, early stop."""

import threading
import time

import pytest

from uwrange.errors import InputError
from uwrange.io.read_ahead import read_ahead


def test_items_arrive_in_order_and_complete():
    assert list(read_ahead(range(100), depth=3)) == list(range(100))
    assert list(read_ahead([], depth=1)) == []


def test_source_error_is_raised_after_the_items_before_it():
    def source():
        yield 1
        yield 2
        raise ValueError("frame 3 unreadable")

    got = []
    with pytest.raises(ValueError, match="frame 3 unreadable"):
        for item in read_ahead(source()):
            got.append(item)
    assert got == [1, 2]


def test_reader_runs_ahead_on_another_thread_at_most_depth_plus_one():
    produced, threads = [], set()

    def source():
        for i in range(50):
            threads.add(threading.get_ident())
            produced.append(i)
            yield i

    it = read_ahead(source(), depth=2)
    assert next(it) == 0
    time.sleep(0.3)  # the reader fills the queue, then waits
    assert threading.get_ident() not in threads
    # taken 1, two queued, one held by the blocked put
    assert len(produced) <= 1 + 2 + 1
    it.close()


def test_closing_early_stops_the_reader_and_closes_the_source():
    closed = threading.Event()

    def source():
        try:
            for i in range(10 ** 6):
                yield i
        finally:
            closed.set()

    before = threading.active_count()
    it = read_ahead(source(), depth=1)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()
    assert closed.is_set()
    assert threading.active_count() == before


def test_depth_below_one_is_refused():
    with pytest.raises(InputError, match="read-ahead depth >= 1, got 0"):
        read_ahead(range(3), depth=0)
