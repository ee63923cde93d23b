"""The paper's image variants: what the matcher is shown (Sci. Rep. 2024, Tables 3-4).

``original`` the rectified image unchanged; ``target`` (the paper's *target map*) the
background black, the target's texture kept; ``mixed`` the target tinted 50 % red over the
kept background; ``generated`` the target filled with one red on black (textureless, so
matching must fail there: the paper's negative control).
"""

from __future__ import annotations

import numpy as np

from uwrange.errors import InputError

__all__ = ["VARIANTS", "apply_variant"]

#: The paper's image variants.
VARIANTS = ("original", "target", "mixed", "generated")
_RED_BGR = np.array([30, 30, 220], dtype=np.float32)


def apply_variant(image: np.ndarray, mask: np.ndarray, variant: str) -> np.ndarray:
    """One of the paper's image variants of a BGR image (H, W, 3) and its target mask (H, W) bool.

    Raises
    ------
    InputError
        Unknown variant.
    """
    if variant not in VARIANTS:
        raise InputError(f"expected a variant in {VARIANTS}, got {variant!r}")
    if variant == "original":
        return image
    out = image.astype(np.float32)
    m = mask.astype(bool)
    if variant == "target":
        out[~m] = 0
    elif variant == "mixed":
        out[m] = 0.5 * out[m] + 0.5 * _RED_BGR
    else:
        out[~m] = 0
        out[m] = _RED_BGR
    return np.clip(out, 0, 255).astype(np.uint8)
