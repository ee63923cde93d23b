"""Seamless procedural textures with a physical scale (texture coordinates in metres).

Value noise on periodic lattices (so it tiles without seams), summed over octaves (fBm),
coloured into materials: rust, rock, sand, painted metal, generic noise, and the calibration
checkerboard. All functions are vectorised over (N, 2) coordinates and deterministic for a seed.
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["periodic_fbm_tile", "Material", "MATERIALS", "checkerboard_albedo", "material_albedo"]


class Material:
    """A named albedo function: ``albedo(uv_m) -> (N, 3)`` linear RGB in [0, 1].

    The fBm is baked once into a seamless tile (``TILE_PX`` texels of ``TEXEL_M`` metres, i.e.
    a 1.02 m period) and looked up with bilinear interpolation and wrap-around
    (``cv2.remap`` with ``BORDER_WRAP``): far cheaper than evaluating ten octaves per ray.
    The finest octave (about 1 mm) is still resolved at the closest working distance.
    """

    TILE_PX = 2048
    TEXEL_M = 0.0005

    def __init__(self, name: str, base_rgb, dark_rgb, *, base_per_m: float, octaves: int,
                 contrast: float, grain: float, seed: int) -> None:
        self.name = name
        self.base = np.asarray(base_rgb, dtype=np.float64)
        self.dark = np.asarray(dark_rgb, dtype=np.float64)
        self.base_per_m, self.octaves = base_per_m, octaves
        self.contrast, self.grain = contrast, grain
        self.seed = seed
        self._tile: np.ndarray | None = None

    def _bake(self) -> np.ndarray:
        """(TILE, TILE, 2) float32: colour mix and fine grain, periodic over the tile."""
        period_m = self.TILE_PX * self.TEXEL_M
        mix = periodic_fbm_tile(self.seed, self.TILE_PX, period_m, self.base_per_m,
                                self.octaves, 0.55)
        grain = periodic_fbm_tile(self.seed + 1000, self.TILE_PX, period_m, 300.0, 3, 0.7)
        return np.stack([mix, grain], axis=2)

    def albedo(self, uv_m: np.ndarray) -> np.ndarray:
        if self._tile is None:
            self._tile = self._bake()
        texel = (np.asarray(uv_m, dtype=np.float64) / self.TEXEL_M) % self.TILE_PX
        count = texel.shape[0]
        width = 4096
        pad = (-count) % width
        tx = np.pad(texel.astype(np.float32), ((0, pad), (0, 0))).reshape(-1, width, 2)
        looked = cv2.remap(self._tile, tx[..., 0], tx[..., 1], cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_WRAP).reshape(-1, 2)[:count].astype(np.float64)
        n, g = looked[:, 0], looked[:, 1]
        mix = np.clip(0.5 + self.contrast * (n - 0.5), 0.0, 1.0)[:, None]
        rgb = self.base[None, :] * (1 - mix) + self.dark[None, :] * mix
        return np.clip(rgb * (1.0 + self.grain * (g[:, None] - 0.5)), 0.0, 1.0)


def periodic_fbm_tile(seed: int, tile_px: int, period_m: float, base_per_m: float,
                      octaves: int, gain: float) -> np.ndarray:
    """A seamless fBm tile (tile_px, tile_px) float32 in about [0, 1].

    Octave k is value noise on a ``c_k x c_k`` lattice of uniform random values, with
    ``c_k = round(base_per_m * 2.1^k * period_m)`` cells per period, interpolated bicubically
    with wrap-around (so the tile repeats without seams) and weighted by ``gain^k``.
    """
    rng = np.random.default_rng(seed)
    coords = (np.arange(tile_px, dtype=np.float32) + 0.5) / tile_px
    total = np.zeros((tile_px, tile_px), dtype=np.float32)
    amp, norm, freq = 1.0, 0.0, base_per_m
    for _ in range(octaves):
        cells = max(2, round(freq * period_m))
        grid = rng.random((cells, cells)).astype(np.float32)
        x = np.broadcast_to(coords[None, :] * cells - 0.5, (tile_px, tile_px))
        y = np.broadcast_to(coords[:, None] * cells - 0.5, (tile_px, tile_px))
        total += amp * cv2.remap(grid, np.ascontiguousarray(x), np.ascontiguousarray(y),
                                 cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)
        norm += amp
        amp *= gain
        freq *= 2.1
    return total / norm


#: Materials by name (linear RGB albedos). "paint" is a nearly uniform colour, for targets
#: that are hard to match; the others carry texture at centimetre to millimetre scales.
MATERIALS: dict[str, Material] = {
    "rust": Material("rust", (0.55, 0.30, 0.14), (0.20, 0.09, 0.05), base_per_m=12.0, octaves=7,
                     contrast=2.2, grain=0.9, seed=11),
    "rock": Material("rock", (0.45, 0.44, 0.40), (0.12, 0.12, 0.11), base_per_m=6.0, octaves=7,
                     contrast=2.0, grain=0.8, seed=21),
    "sand": Material("sand", (0.70, 0.62, 0.45), (0.38, 0.33, 0.24), base_per_m=4.0, octaves=8,
                     contrast=1.8, grain=1.0, seed=31),
    "metal": Material("metal", (0.62, 0.60, 0.55), (0.25, 0.24, 0.22), base_per_m=10.0,
                      octaves=7, contrast=1.6, grain=0.8, seed=41),
    "yellow": Material("yellow", (0.85, 0.65, 0.10), (0.35, 0.25, 0.05), base_per_m=15.0,
                       octaves=7, contrast=1.5, grain=0.8, seed=51),
    "concrete": Material("concrete", (0.60, 0.60, 0.58), (0.30, 0.30, 0.29), base_per_m=8.0,
                         octaves=8, contrast=1.8, grain=0.9, seed=61),
    "wall": Material("wall", (0.75, 0.72, 0.66), (0.30, 0.28, 0.25), base_per_m=5.0, octaves=8,
                     contrast=1.7, grain=0.9, seed=71),
    "paint": Material("paint", (0.80, 0.12, 0.10), (0.75, 0.11, 0.09), base_per_m=2.0, octaves=1,
                      contrast=0.1, grain=0.0, seed=81),
}


def material_albedo(name: str, uv_m: np.ndarray) -> np.ndarray:
    """Albedo (N, 3) of material ``name`` at texture coordinates ``uv_m`` (N, 2), metres.

    Raises
    ------
    InputError
        If the material is unknown.
    """
    try:
        mat = MATERIALS[name]
    except KeyError as exc:
        raise InputError(f"expected a material in {sorted(MATERIALS)} or 'checker', got {name!r}") from exc
    return mat.albedo(uv_m)


def checkerboard_albedo(uv_m: np.ndarray, *, square_m: float, cols: int, rows: int,
                        border_m: float, black: float = 0.06, white: float = 0.86) -> np.ndarray:
    """Albedo (N, 3) of a printed checkerboard.

    Board coordinates: inner corner ``(i, j)`` is at ``(i * square_m, j * square_m)`` for
    ``i < cols``, ``j < rows``; there are ``cols + 1`` by ``rows + 1`` squares, surrounded by a
    white border of width ``border_m``. The square at the first inner corner's upper-left is black.
    """
    sq = np.floor(uv_m / square_m).astype(np.int64)
    inside = ((sq[:, 0] >= -1) & (sq[:, 0] <= cols - 1) & (sq[:, 1] >= -1) & (sq[:, 1] <= rows - 1))
    is_black = inside & ((sq[:, 0] + sq[:, 1]) % 2 == 0)
    value = np.where(is_black, black, white)
    return np.repeat(value[:, None], 3, axis=1)
