"""Known spans on OpenCV's real stereo chessboard pairs, leave-one-out (skipped without ../shared)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from uwrange.bench.chessboard_lengths import board_spans

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "opencv-stereo-chessboard"


def test_board_spans_are_the_rows_columns_and_diagonals():
    spans = board_spans(9, 6)
    assert len(spans) == 6 + 9 + 2
    assert spans[0] == (0, 8, 8.0) and spans[6] == (0, 45, 5.0)
    assert spans[-1] == (8, 45, pytest.approx(math.hypot(8, 5)))


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason="needs ../shared/data/opencv-stereo-chessboard")
def test_leave_one_out_spans_on_real_pairs():
    from uwrange.bench.chessboard_lengths import chessboard_lengths

    doc = chessboard_lengths(DATA, held_out=2)
    s = doc["summary"]
    assert len(doc["rows"]) == 2 * 17 * 3
    # Measured on all 13 held-out pairs (docs/lengths.md): median 0.18 % (left only, the kept
    # 76 %), 0.21 % both given, 0.22 % glue; worst 1.3-1.7 %. Two pairs: the same scale.
    for method in ("uwrange, both given", "OpenCV glue, both given"):
        assert s[method]["all"]["median_abs_error_pct"] < 0.5
        assert s[method]["all"]["worst_abs_error_pct"] < 2.5
    kept = s["uwrange, left only"]["accepted"]
    assert kept["measured"] >= 17 and kept["median_abs_error_pct"] < 0.5
    assert kept["worst_abs_error_pct"] < 2.5  # no wrong match kept
    assert s["uwrange, left only"]["right_error_px"]["median"] < 0.5
