"""In-air and tank-like backgrounds for the composites (uwrange.training.inair)."""

import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.training.inair import (
    KINDS,
    VALIDATION_SEED_OFFSET,
    inair_background,
    make_inair_composites,
)


def test_background_is_seeded_and_every_kind_draws():
    a, kind = inair_background(5)
    b, kind_b = inair_background(5)
    assert kind == kind_b and np.array_equal(a, b)
    assert not np.array_equal(a, inair_background(6, kind=kind)[0])
    for k in KINDS:
        img, got = inair_background(11, kind=k, size_wh=(160, 120))
        assert got == k and img.shape == (120, 160, 3) and img.dtype == np.uint8
        assert img.std() > 2.0  # something drawn, not a flat fill
    # The seed draws every kind: over 70 seeds each of the 7 kinds appears (p of a miss ~1e-4).
    assert {inair_background(s, size_wh=(32, 24))[1] for s in range(70)} == set(KINDS)


def test_limb_and_board_draw_what_they_are_named_for():
    """A limb covers about its area in a skin tone; a board is dark and light squares."""
    from uwrange.training.inair import _board, _limb

    rng = np.random.default_rng(0)
    canvas = np.zeros((240, 320, 3))
    skin = np.array([195.0, 145.0, 110.0])
    _limb(rng, canvas, np.array([160.0, 120.0]), 20.0, 100.0, skin)
    covered = canvas.sum(2) > 30
    # Expected: the tapered capsule (mean width 20 * (1 - 0.35 / 2) px over 100 px) plus the
    # hand ellipse (pi * 12 * 9 px); the shading does not change the coverage.
    expected = 100 * 20 * (1 - 0.35 / 2) + np.pi * 12 * 9
    assert abs(covered.sum() - expected) < 0.25 * expected
    rgb = canvas[covered]
    assert np.all(rgb[:, 0] >= rgb[:, 1]) and np.all(rgb[:, 1] >= rgb[:, 2])  # R >= G >= B
    flat = np.full((240, 320, 3), 128.0)
    for seed in range(5):
        out = _board(np.random.default_rng(seed), 240, 320, flat.copy()).mean(2)
        changed = np.abs(out - 128) > 3
        assert changed.mean() > 0.05
        lo, hi = np.percentile(out[changed], [10, 90])
        assert lo < 0.7 * hi  # dark squares ~0-66, light 100-275 (light 0.6-1.1)


def test_composites_negatives_and_targets():
    seeds = range(6)
    none_im, none_lab = make_inair_composites(seeds, size_wh=(80, 60), negative_share=1.0)
    assert none_im.shape == (6, 60, 80, 3) and not none_lab.any()
    im, lab = make_inair_composites(seeds, size_wh=(80, 60), negative_share=0.0)
    # Every image gets 1-3 targets; a drawn target may leave the frame, so not all 6.
    assert (lab.reshape(6, -1).any(1)).sum() >= 4
    again, lab2 = make_inair_composites(seeds, size_wh=(80, 60), negative_share=0.0)
    assert np.array_equal(im, again) and np.array_equal(lab, lab2)


def test_real_photos_join_and_validation_seeds_are_apart():
    photo = np.full((300, 400, 3), (10, 200, 30), np.uint8)  # a green card: easy to spot
    im, _ = make_inair_composites(range(20), size_wh=(64, 48), negative_share=1.0,
                                  photos=[photo], photo_share=0.5)
    greenish = [(x[..., 1].astype(int) - x[..., 2]).mean() > 60 for x in im]
    assert 3 <= sum(greenish) <= 17
    # Training seeds are 0 .. n-1 with n in the thousands: far below the validation seeds.
    assert VALIDATION_SEED_OFFSET >= 1_000_000


def test_unknown_kind_is_refused():
    with pytest.raises(InputError, match="expected a background kind"):
        inair_background(0, kind="forest")
