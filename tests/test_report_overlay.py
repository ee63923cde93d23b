"""Overlay labels (placement, ± and size) and the progress helper."""

from __future__ import annotations

import io

import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.io.progress import Progress, format_duration
from uwrange.viz.overlay import draw_overlay, place_labels


def _overlaps(a, b):
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def test_labels_avoid_the_title_each_other_and_the_border():
    title = (0, 0, 200, 30)
    anchors = [(0, 0, 400, 300), (0, 0, 300, 200), (600, 450, 40, 30), (610, 0, 30, 30)]
    sizes = [(250, 30), (250, 30), (250, 30), (250, 30)]
    rects = place_labels((640, 480), anchors, sizes, reserved=[title])
    for k, r in enumerate(rects):
        assert 0 <= r[0] and r[0] + r[2] <= 640 and 0 <= r[1] and r[1] + r[3] <= 480, r
        assert not _overlaps(r, title)
        assert not any(_overlaps(r, o) for o in rects[:k])
    # A target at the top-left gets its label right under the title (not at the bottom).
    assert rects[0][1] == 30
    # Room above the target: the label sits just above it.
    assert place_labels((640, 480), [(100, 200, 50, 50)], [(80, 20)]) == [(100, 180, 80, 20)]


def test_top_left_target_label_leaves_the_title_readable():
    image = np.full((480, 640, 3), 90, np.uint8)
    mask = np.zeros((480, 640), bool)
    mask[:300, :400] = True
    titled = draw_overlay(image, [], [], title="uwrange measure")
    both = draw_overlay(image, [mask], ["#1 812 mm"], title="uwrange measure",
                        uncertainties_m=[0.012], sizes_m=[(0.34, 0.12)])
    # The title box (white) is drawn identically: no label covers it.
    ys, xs = np.nonzero((titled == 255).all(axis=2))
    box = (slice(0, ys.max() + 1), slice(0, xs.max() + 1))
    assert np.array_equal(titled[box], both[box])
    # The label (yellow box, BGR 0 255 255) is there, just below the title, inside the image,
    # and wide enough for the added "±12 mm, 340 x 120 mm". Inside the target (away from its
    # 2 px contour) yellow rows belong to the label only.
    def label_extent(img):
        inner = (img[4:290, 6:630] == (0, 255, 255)).all(axis=2)
        rows = np.nonzero(inner.sum(axis=1) > 40)[0] + 4
        # The label's top padding row, between the contour's vertical sides (x 0-2, 398-401).
        width = int((img[rows.min() + 1, 3:396] == (0, 255, 255)).all(axis=1).sum())
        return rows.min(), width

    top, width = label_extent(both)
    assert top == ys.max() + 1
    _, plain_width = label_extent(draw_overlay(image, [mask], ["#1 812 mm"],
                                               title="uwrange measure"))
    assert width > plain_width + 100


def test_overlay_extra_lengths_checked():
    image = np.zeros((40, 40), np.uint8)
    with pytest.raises(InputError, match="one uncertainty per mask"):
        draw_overlay(image, [np.ones((40, 40))], ["a"], uncertainties_m=[])
    with pytest.raises(InputError, match="one size per mask"):
        draw_overlay(image, [np.ones((40, 40))], ["a"], sizes_m=[(1, 2), (3, 4)])
    with pytest.raises(InputError, match="one suffix per mask"):
        draw_overlay(image, [np.ones((40, 40))], ["a"], suffixes=[])


def test_overlay_suffix_goes_last():
    """A target's suffix (its length, why it is unreliable) follows its distance, ± and size,
    so the ± stays next to the distance it belongs to: the label grows by the suffix only."""
    image = np.zeros((200, 400), np.uint8)
    mask = np.zeros((200, 400), bool)
    mask[60:160, 100:300] = True
    kw = dict(uncertainties_m=[0.004], sizes_m=[(0.127, 0.539)])

    def label_px(img):  # the label box is filled in the target's colour (palette 0, yellow)
        return int((img == (0, 255, 255)).all(axis=2).sum())

    plain = draw_overlay(image, [mask], ["#1 809 mm"], **kw)
    longer = draw_overlay(image, [mask], ["#1 809 mm"], suffixes=[", L 593+ mm"], **kw)
    assert label_px(longer) > label_px(plain)


class _Tty(io.StringIO):
    def isatty(self):
        return True


def _clock(times):
    it = iter(times)
    return lambda: next(it)


def test_progress_line_rate_eta_and_throttle():
    out = _Tty()
    p = Progress("detecting corners", 10, unit="pairs", stream=out, min_interval_s=1.0,
                 clock=_clock([0.0, 2.0, 2.5, 4.0, 30.0]))
    p(1, 10)       # t = 2: shown
    p(2, 10)       # t = 2.5: throttled
    p(4, 10)       # t = 4: shown
    p(10, 10)      # t = 30: final, always shown
    text = out.getvalue()
    assert text.count("\r") == 3
    assert "\rdetecting corners: 1/10, 0.50 pairs/s, ETA 0:18" in text
    assert "\rdetecting corners: 4/10, 1.00 pairs/s, ETA 0:06" in text
    assert text.endswith("detecting corners: 10/10, 0.33 pairs/s, took 0:30\n")


def test_progress_silent_off_a_terminal_unless_forced():
    out = io.StringIO()
    p = Progress("x", 3, stream=out, min_interval_s=0)
    p.update(3)
    assert out.getvalue() == ""
    p = Progress("bench", None, stream=out, force=True, min_interval_s=0,
                 clock=_clock([0.0, 5.0, 9.0]))
    p.update(1, message="speed: bm")
    p.finish()
    assert out.getvalue() == ("bench: 1, 0.20 /s, elapsed 0:05 (speed: bm)\n"
                              "bench: 1/1, 0.11 /s, took 0:09\n")
    with pytest.raises(InputError, match="total >= 0"):
        Progress("x", -1)
    assert format_duration(3725) == "1:02:05" and format_duration(float("nan")) == "?"
