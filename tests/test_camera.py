"""Pixel <-> normalised conversions with converged undistortion."""

import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.optics.camera import (
    normalised_to_pixels,
    normalised_to_rays,
    pixels_to_normalised,
)

K = np.array([[914.0, 0, 643.5], [0, 913.2, 478.0], [0, 0, 1]])
# strong pincushion, like a flat port in water absorbed by the polynomial (docs/optics.md §2b)
D = np.array([0.39, 0.21, 0.001, -0.0005, 0.22])


def test_round_trip_to_corners():
    u, v = np.meshgrid(np.linspace(0, 1279, 33), np.linspace(0, 959, 25))
    uv = np.stack([u.ravel(), v.ravel()], axis=1)
    back = normalised_to_pixels(pixels_to_normalised(uv, K, D), K, D)
    # converged criteria: OpenCV's default 5 iterations leave 0.1-0.2 px at these corners
    assert np.abs(back - uv).max() < 1e-6


def test_rays_are_unit_and_shapes_checked():
    r = normalised_to_rays(np.array([[0.3, -0.2], [0.0, 0.0]]))
    assert np.allclose(np.linalg.norm(r, axis=1), 1)
    assert pixels_to_normalised(np.zeros((0, 2)), K, D).shape == (0, 2)
    with pytest.raises(InputError, match="shape"):
        pixels_to_normalised(np.zeros((3, 3)), K, D)
