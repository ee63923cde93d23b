"""In-air and tank-like backgrounds for the composites: what a camera sees when no pipe is there.

The composites of :mod:`uwrange.training.composite` are made on real *underwater*
photographs, and the model trained on them fires on what it never saw as background: office
walls, a monitor, a person's arm, plant leaves, a checkerboard held before a wall
(``docs/objectness.md``). This module draws such backgrounds procedurally, each a pure
function of its seed, in seven kinds (:data:`KINDS`):

- ``wall``: plaster / concrete / painted walls, smooth or rough, with a light gradient and
  stains;
- ``tiles``: tiled or panelled walls (grout grid, slight per-tile colour);
- ``board``: a checkerboard or ChArUco-like board (squares with small dark marks), in
  perspective, held before a wall, sometimes by a hand;
- ``office``: rectangles of furniture, shelves, windows, posters and monitors (dark screens
  with bright bezels or glowing content), a desk edge;
- ``plants``: long and broad leaves (tapered, veined, green to yellow-green) on a wall or
  on foliage;
- ``people``: skin-toned limbs (tapered capsules, shaded like a cylinder: the hard case),
  hands, a torso in clothing, a face-like oval, before a wall;
- ``tank``: a test-tank wall (blue, green, white or red paint) seen through water: strong
  colour cast, haze, caustic-like bright ripples, a floor edge.

The kinds overlap on purpose (a board in a tank, a limb before an office wall). They are
backgrounds only: the ``target`` class (pipes, piles, cables, ropes, frames) is painted on
them by :func:`uwrange.training.composite.composite_sample`, like on the photographs.

Optionally real in-air photographs join (``photos``), each held out by file in the caller.
Held-out seeds: training ``0 ..``, validation from :data:`VALIDATION_SEED_OFFSET`.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.training.composite import composite_sample

__all__ = ["KINDS", "VALIDATION_SEED_OFFSET", "inair_background", "make_inair_composites"]

KINDS = ("wall", "tiles", "board", "office", "plants", "people", "tank")
#: Seeds of the validation in-air composites start here (training seeds are 0 .. n-1).
VALIDATION_SEED_OFFSET = 2_500_000
# Background canvas (width, height): larger than the model's input, so that the
# composite's random crop (55-100 %) still holds whole objects.
_CANVAS_WH = (480, 360)
# Skin tones, sRGB (light to dark).
_SKIN = np.array([[235, 200, 175], [220, 175, 140], [195, 145, 110], [160, 110, 80],
                  [120, 80, 55], [85, 55, 40]], np.float64)


def _smooth_noise(rng: np.random.Generator, h: int, w: int, cell: int) -> np.ndarray:
    """Zero-mean, unit-ish smooth noise (H, W) with features about ``cell`` px across."""
    small = rng.normal(size=(max(2, h // cell), max(2, w // cell)))
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)


def _colour(rng: np.random.Generator, sat: tuple[int, int] = (0, 90),
            val: tuple[int, int] = (90, 245)) -> np.ndarray:
    """A random sRGB colour (3,) float from HSV ranges."""
    hsv = np.uint8([[[rng.integers(0, 180), rng.integers(*sat), rng.integers(*val)]]])
    return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64)


def _wall(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A wall (H, W, 3) sRGB float: base colour, rough texture, light gradient, stains."""
    base = _colour(rng)
    rough = rng.uniform(0.0, 0.12)
    tex = (1 + rough * (0.6 * _smooth_noise(rng, h, w, int(rng.integers(3, 30)))
                        + 0.4 * rng.normal(size=(h, w))))
    yy, xx = np.mgrid[0:h, 0:w] / max(h, w)
    g = rng.normal(size=2) * 0.4
    grad = 1 + g[0] * (xx - 0.5) + g[1] * (yy - 0.5)
    stains = 1 - rng.uniform(0, 0.25) * np.clip(_smooth_noise(rng, h, w, 60), 0, None)
    return base[None, None, :] * (tex * grad * stains)[..., None]


def _fill_poly(img: np.ndarray, pts: np.ndarray, colour: np.ndarray) -> None:
    cv2.fillPoly(img, [np.round(pts * 16).astype(np.int32)], colour.tolist(), cv2.LINE_AA, 4)


def _tiles(rng, h, w):
    img = _wall(rng, h, w)
    size = rng.uniform(12, 70)
    aspect = rng.choice([1.0, 1.0, 2.0, 0.5])
    grout = _colour(rng, (0, 40), (60, 230))
    tw, th = size * aspect, size
    jitter = rng.uniform(0, 0.08)
    for y0 in np.arange(-th, h + th, th):
        off = (tw / 2) if rng.random() < 0.3 else 0.0
        for x0 in np.arange(-tw, w + tw, tw):
            f = 1 + jitter * rng.normal()
            x, y = int(x0 + off), int(y0)
            img[max(0, y):max(0, y + int(th)), max(0, x):max(0, x + int(tw))] *= f
    line = max(1, int(rng.integers(1, 4)))
    for y0 in np.arange(0, h, th):
        img[int(y0):int(y0) + line] = grout
    for x0 in np.arange(0, w, tw):
        img[:, int(x0):int(x0) + line] = grout
    return img


def _board(rng, h, w, img=None):
    """A checkerboard or ChArUco-like board in perspective on ``img`` (a wall if None)."""
    img = _wall(rng, h, w) if img is None else img
    cols, rows = int(rng.integers(5, 12)), int(rng.integers(4, 9))
    sq = 1.0 / max(cols, rows)
    board = np.zeros((rows * 40 + 40, cols * 40 + 40, 3))
    white = rng.uniform(170, 250) * np.ones(3)
    dark = rng.uniform(0, 60) * np.ones(3)
    board[:] = white
    charuco = rng.random() < 0.4
    for r in range(rows):
        for c in range(cols):
            y0, x0 = 20 + r * 40, 20 + c * 40
            if (r + c) % 2 == 0:
                board[y0:y0 + 40, x0:x0 + 40] = dark
            elif charuco:  # a coarse marker: a random 4x4 bit pattern in the white square
                bits = rng.random((4, 4)) < 0.5
                cell = cv2.resize(bits.astype(np.float64), (24, 24), interpolation=cv2.INTER_NEAREST)
                board[y0 + 8:y0 + 32, x0 + 8:x0 + 32] = np.where(cell[..., None] > 0.5, dark, white)
    bh, bw = board.shape[:2]
    scale = rng.uniform(0.35, 0.95) * min(w / bw, h / bh) / sq * sq
    cx, cy = rng.uniform(0.25, 0.75) * w, rng.uniform(0.25, 0.75) * h
    half = np.array([bw, bh]) * scale / 2
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], np.float64) * half
    corners += rng.normal(0, 0.12, (4, 2)) * half  # perspective
    angle = rng.uniform(-0.5, 0.5)
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    dst = (corners @ rot.T + [cx, cy]).astype(np.float32)
    src = np.float32([[0, 0], [bw, 0], [bw, bh], [0, bh]])
    hmat = cv2.getPerspectiveTransform(src, dst)
    warped = cv2.warpPerspective(board, hmat, (w, h), flags=cv2.INTER_LINEAR)
    cover = cv2.warpPerspective(np.ones((bh, bw)), hmat, (w, h), flags=cv2.INTER_LINEAR)
    light = rng.uniform(0.6, 1.1)
    img = img * (1 - cover[..., None]) + warped * light * cover[..., None]
    if rng.random() < 0.4:  # a hand holding it at an edge
        edge = dst[int(rng.integers(0, 4))]
        _limb(rng, img, edge, rng.uniform(0.04, 0.08) * w, rng.uniform(0.15, 0.4) * w)
    return img


def _office(rng, h, w):
    img = _wall(rng, h, w)
    for _ in range(int(rng.integers(3, 10))):
        kind = rng.choice(["furniture", "window", "poster", "monitor", "shelf"])
        rw, rh = rng.uniform(0.08, 0.5) * w, rng.uniform(0.06, 0.5) * h
        x0, y0 = rng.uniform(-0.1, 1.0) * w, rng.uniform(-0.1, 1.0) * h
        pts = np.array([[x0, y0], [x0 + rw, y0], [x0 + rw, y0 + rh], [x0, y0 + rh]])
        pts += rng.normal(0, 0.02 * w, pts.shape)
        if kind == "monitor":
            bezel = rng.uniform(0, 60) * np.ones(3) if rng.random() < 0.7 else rng.uniform(180, 240) * np.ones(3)
            _fill_poly(img, pts, bezel)
            inner = pts + np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]]) * 0.06 * min(rw, rh)
            screen = _colour(rng, (0, 120), (10, 255)) if rng.random() < 0.6 else np.full(3, 15.0)
            _fill_poly(img, inner, screen)
            stand = np.array([[x0 + rw * 0.45, y0 + rh], [x0 + rw * 0.55, y0 + rh],
                              [x0 + rw * 0.55, y0 + rh * 1.25], [x0 + rw * 0.45, y0 + rh * 1.25]])
            _fill_poly(img, stand, bezel)
        elif kind == "window":
            _fill_poly(img, pts, np.clip(_colour(rng, (0, 60), (200, 255)) * 1.05, 0, 255))
        elif kind == "shelf":
            _fill_poly(img, pts, _colour(rng, (20, 120), (60, 200)))
            for k in range(int(rng.integers(2, 12))):  # books
                bx = x0 + rw * rng.uniform(0, 0.95)
                bw = rw * rng.uniform(0.02, 0.08)
                book = np.array([[bx, y0 + rh * 0.1], [bx + bw, y0 + rh * 0.1],
                                 [bx + bw, y0 + rh * 0.9], [bx, y0 + rh * 0.9]])
                _fill_poly(img, book, _colour(rng, (40, 220), (40, 230)))
        else:
            _fill_poly(img, pts, _colour(rng, (0, 200), (30, 240)))
    if rng.random() < 0.5:  # a desk edge across the lower part
        y = rng.uniform(0.55, 0.9) * h
        _fill_poly(img, np.array([[0, y], [w, y + rng.normal(0, 0.05 * h)], [w, h], [0, h]]),
                   _colour(rng, (0, 120), (50, 220)))
    return img


def _leaf(rng, img, centre, length, width, colour):
    """A tapered, veined leaf (polygon) of ``length`` px along a random direction."""
    a = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    t = np.linspace(-1, 1, 24)
    bend = rng.normal(0, 0.15) * length
    prof = width / 2 * np.sqrt(np.clip(1 - t**2, 0, 1)) * (1 - 0.3 * t)
    axis = centre + np.outer(t * length / 2, d) + np.outer(bend * t**2, n)
    side1 = axis + prof[:, None] * n
    side2 = axis - prof[:, None] * n
    _fill_poly(img, np.vstack([side1, side2[::-1]]), colour)
    vein = np.clip(colour * 1.25, 0, 255)
    cv2.polylines(img, [np.round(axis * 16).astype(np.int32)], False, vein.tolist(),
                  max(1, int(width / 12)), cv2.LINE_AA, 4)


def _plants(rng, h, w):
    img = _wall(rng, h, w) if rng.random() < 0.6 else _colour(rng, (60, 200), (20, 90))[None, None, :] * np.ones((h, w, 1))
    for _ in range(int(rng.integers(4, 30))):
        green = np.array([rng.uniform(30, 140), rng.uniform(80, 200), rng.uniform(20, 90)])
        long_leaf = rng.random() < 0.5  # aloe / grass-like: long and narrow, the hard case
        length = rng.uniform(0.15, 0.7) * w if long_leaf else rng.uniform(0.05, 0.2) * w
        width = length * (rng.uniform(0.06, 0.18) if long_leaf else rng.uniform(0.3, 0.7))
        _leaf(rng, img, np.array([rng.uniform(0, w), rng.uniform(0, h)]), length, width,
              green * rng.uniform(0.6, 1.2))
    return img


def _limb(rng, img, start, width, length, colour=None):
    """A skin-toned, tapered limb with cylinder-like shading, from ``start``."""
    colour = _SKIN[int(rng.integers(0, len(_SKIN)))] * rng.uniform(0.85, 1.1) if colour is None else colour
    h, w = img.shape[:2]
    a = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    rx, ry = xx - start[0], yy - start[1]
    along = (rx * d[0] + ry * d[1]) / length
    taper = width / 2 * (1 - 0.35 * np.clip(along, 0, 1))
    across = (rx * n[0] + ry * n[1]) / np.maximum(taper, 1)
    inside = (along >= 0) & (along <= 1)
    cov = np.clip(taper * (1 - np.abs(across)) + 0.5, 0, 1) * inside
    s = np.clip(across, -1, 1)
    shade = 0.55 + 0.45 * np.sqrt(1 - s**2) + 0.15 * s * rng.normal()
    img[:] = img * (1 - cov[..., None]) + (colour[None, None, :] * shade[..., None]) * cov[..., None]
    end = np.asarray(start) + d * length  # a hand-like blob at the end
    cv2.ellipse(img, (int(end[0]), int(end[1])), (max(1, int(width * 0.6)), max(1, int(width * 0.45))),
                float(np.degrees(a)), 0, 360, (colour * 0.95).tolist(), -1, cv2.LINE_AA)


def _people(rng, h, w):
    img = _office(rng, h, w) if rng.random() < 0.4 else _wall(rng, h, w)
    for _ in range(int(rng.integers(1, 3))):
        skin = _SKIN[int(rng.integers(0, len(_SKIN)))] * rng.uniform(0.85, 1.1)
        cx, cy = rng.uniform(0.1, 0.9) * w, rng.uniform(0.3, 1.1) * h
        tw, th = rng.uniform(0.15, 0.45) * w, rng.uniform(0.3, 0.8) * h
        if rng.random() < 0.7:  # torso in clothing
            cloth = _colour(rng, (0, 220), (20, 230))
            cv2.ellipse(img, (int(cx), int(cy)), (int(tw / 2), int(th / 2)), 0, 0, 360,
                        cloth.tolist(), -1, cv2.LINE_AA)
            cv2.ellipse(img, (int(cx), int(cy - th / 2 - tw * 0.25)),
                        (int(tw * 0.22), int(tw * 0.3)), 0, 0, 360, skin.tolist(), -1, cv2.LINE_AA)
        for _ in range(int(rng.integers(1, 4))):
            start = np.array([cx + rng.normal(0, tw / 3), cy - rng.uniform(0, th / 2)])
            _limb(rng, img, start, rng.uniform(0.05, 0.12) * w, rng.uniform(0.2, 0.5) * w, skin)
    return img


def _tank(rng, h, w):
    paint = np.array([[60, 120, 190], [70, 170, 160], [225, 225, 220], [180, 60, 50],
                      [200, 200, 80]], np.float64)[int(rng.integers(0, 5))]
    img = _wall(rng, h, w) * 0 + paint[None, None, :] * (1 + 0.08 * _smooth_noise(rng, h, w, 20))[..., None]
    if rng.random() < 0.5:
        img = _tiles(rng, h, w) * 0.3 + img * 0.7
    if rng.random() < 0.4:
        img = _board(rng, h, w, img)
    if rng.random() < 0.5:  # the floor
        y = rng.uniform(0.5, 0.9) * h
        _fill_poly(img, np.array([[0, y], [w, y + rng.normal(0, 0.08 * h)], [w, h], [0, h]]),
                   paint * rng.uniform(0.5, 0.9))
    ripple = np.abs(np.sin(_smooth_noise(rng, h, w, int(rng.integers(8, 30))) * 3))
    img = img * (1 + rng.uniform(0, 0.3) * (1 - ripple) ** 4)[..., None]
    water = np.array([rng.uniform(0, 80), rng.uniform(80, 200), rng.uniform(90, 220)])
    haze = rng.uniform(0.1, 0.6)
    return img * (1 - haze) * rng.uniform([0.5, 0.8, 0.8], [1.0, 1.1, 1.2]) + water * haze


_DRAW = {"wall": _wall, "tiles": _tiles, "board": _board, "office": _office, "plants": _plants,
         "people": _people, "tank": _tank}


def inair_background(seed: int, *, size_wh: tuple[int, int] = _CANVAS_WH,
                     kind: str | None = None) -> tuple[np.ndarray, str]:
    """One procedural background ``(H, W, 3)`` uint8 BGR and its kind (see the module docstring).

    Parameters
    ----------
    seed : int
        The same seed gives the same image.
    size_wh : tuple of int, optional
        Canvas (width, height).
    kind : str, optional
        One of :data:`KINDS`; drawn from the seed when None.

    Raises
    ------
    InputError
        ``kind`` is not one of :data:`KINDS`.
    """
    if kind is not None and kind not in _DRAW:
        raise InputError(f"expected a background kind in {KINDS}, got {kind!r}")
    rng = np.random.default_rng([seed, 31])
    kind = str(rng.choice(KINDS)) if kind is None else kind
    w, h = size_wh
    img = _DRAW[kind](rng, h, w)
    if rng.random() < 0.5:  # depth of field / motion
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 2.0))
    out = np.clip(np.rint(img), 0, 255).astype(np.uint8)[..., ::-1]
    return np.ascontiguousarray(out), kind


def make_inair_composites(seeds: Sequence[int], *, size_wh: tuple[int, int] = (320, 240),
                          negative_share: float = 0.5,
                          photos: Sequence[np.ndarray] = (), photo_share: float = 0.15
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Composites on in-air / tank backgrounds: ``len(seeds)`` images and labels.

    Sample ``s`` is :func:`~uwrange.training.composite.composite_sample` on
    :func:`inair_background` ``(s)``, or, with probability ``photo_share``, on one of
    ``photos`` (real in-air photographs, BGR). A half of them (``negative_share``) hold no
    target: the kinds above are what the model must learn to leave alone; the other half
    keep the target class the same on these backgrounds.

    Returns
    -------
    images : (N, H, W, 3) uint8 BGR
    labels : (N, H, W) uint8
    """
    images, labels = [], []
    for s in seeds:
        rng = np.random.default_rng([int(s), 32])
        if photos and rng.random() < photo_share:
            bg = photos[int(rng.integers(0, len(photos)))]
        else:
            bg, _ = inair_background(int(s))
        im, lab = composite_sample(bg, int(s) + 7_000_000, size_wh=size_wh,
                                   negative_share=negative_share)
        images.append(im)
        labels.append(lab)
    return np.stack(images), np.stack(labels)
