"""Image formation in water: attenuation, backscatter, forward scatter, lamp, sensor noise.

A simplified Jaffe-McGlamery model per colour channel c over the in-water path length r:

    I_c = J_c exp(-beta_c r) + B_inf,c (1 - exp(-beta_c r))

J is the scene radiance (albedo x illumination), beta the attenuation coefficient (1/m) and
B_inf the veiling light. Forward scatter blurs the direct term with a weight growing with r.

References
----------
J. S. Jaffe, "Computer modeling and the design of optimal underwater imaging systems",
IEEE J. Oceanic Eng. 15(2), 1990; D. Akkaynak and T. Treibitz, "A revised underwater image
formation model", CVPR 2018.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["WaterOptics", "WATER_TYPES", "water_optics", "AIR", "apply_forward_scatter",
           "to_8bit_bgr"]


@dataclass(frozen=True)
class WaterOptics:
    """Optical properties of the medium (linear RGB order).

    Parameters
    ----------
    beta_per_m : tuple of 3 floats
        Attenuation coefficient per channel (R, G, B), 1/m.
    veiling_rgb : tuple of 3 floats
        Backscatter at infinity B_inf (linear, 0-1).
    forward_scatter : float
        Maximum weight of the blurred direct term (0 = none).
    blur_sigma_px : float
        Gaussian sigma of the forward-scatter blur at the reference resolution (1280 px wide).
    """

    name: str
    beta_per_m: tuple[float, float, float]
    veiling_rgb: tuple[float, float, float]
    forward_scatter: float
    blur_sigma_px: float


#: Presets. "air" is the no-water case (no attenuation; a grey lab background for misses).
WATER_TYPES: dict[str, WaterOptics] = {
    "air": WaterOptics("air", (0.0, 0.0, 0.0), (0.55, 0.56, 0.58), 0.0, 0.0),
    "clear": WaterOptics("clear", (0.45, 0.09, 0.12), (0.04, 0.22, 0.30), 0.05, 1.0),
    "coastal": WaterOptics("coastal", (0.60, 0.28, 0.36), (0.07, 0.28, 0.26), 0.15, 1.5),
    "turbid": WaterOptics("turbid", (1.30, 0.95, 1.05), (0.22, 0.33, 0.28), 0.45, 3.0),
}

AIR = WATER_TYPES["air"]


def water_optics(name: str) -> WaterOptics:
    """The preset called ``name`` (air, clear, coastal, turbid).

    Raises
    ------
    InputError
        If the preset is unknown.
    """
    try:
        return WATER_TYPES[name]
    except KeyError as exc:
        raise InputError(f"expected a water type in {sorted(WATER_TYPES)}, got {name!r}") from exc


def attenuate(radiance_rgb: np.ndarray, path_m: np.ndarray, optics: WaterOptics
              ) -> tuple[np.ndarray, np.ndarray]:
    """Split the observed light into (direct, backscatter) for radiance J over path r.

    Parameters
    ----------
    radiance_rgb : ndarray, shape (N, 3)
        Scene radiance J at the hit (linear).
    path_m : ndarray, shape (N,)
        In-water path length r; ``inf`` for rays that hit nothing.
    """
    beta = np.asarray(optics.beta_per_m)[None, :]
    r = path_m[:, None]
    with np.errstate(invalid="ignore"):
        trans = np.where(np.isfinite(r), np.exp(-beta * np.where(np.isfinite(r), r, 0.0)), 0.0)
    direct = np.where(np.isfinite(r), radiance_rgb * trans, 0.0)
    back = np.asarray(optics.veiling_rgb)[None, :] * (1.0 - trans)
    return direct, back


def apply_forward_scatter(direct: np.ndarray, path_m: np.ndarray, optics: WaterOptics,
                          scale: float) -> np.ndarray:
    """Blend the direct image (H, W, 3) with its blur, weight ``fs (1 - exp(-beta_g r))``."""
    if optics.forward_scatter <= 0:
        return direct
    sigma = max(optics.blur_sigma_px * scale, 0.3)
    blurred = cv2.GaussianBlur(direct.astype(np.float32), (0, 0), sigma)
    r = np.where(np.isfinite(path_m), path_m, 50.0)
    w = optics.forward_scatter * (1.0 - np.exp(-optics.beta_per_m[1] * 4.0 * r))
    return direct * (1 - w[..., None]) + blurred * w[..., None]


def to_8bit_bgr(linear_rgb: np.ndarray, *, noise_sigma: float, rng: np.random.Generator,
                exposure: float = 1.0) -> np.ndarray:
    """Gamma-encode (1/2.2), add sensor noise (shot + read, in 8-bit DN) and quantise to BGR uint8."""
    v = np.clip(linear_rgb * exposure, 0.0, 1.0) ** (1.0 / 2.2) * 255.0
    if noise_sigma > 0:
        shot = np.sqrt(np.maximum(v, 0.0) / 255.0) * noise_sigma
        v = v + rng.standard_normal(v.shape) * np.sqrt(noise_sigma**2 * 0.5 + shot**2)
    return np.clip(np.rint(v), 0, 255).astype(np.uint8)[..., ::-1].copy()
