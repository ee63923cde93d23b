"""Training images that teach the object, not the renderer: targets composited onto real photos.

The rendered scenes of :mod:`uwrange.training.samples` taught the bundled model a colour (it
fires on yellow fins and misses a grey ROV). Here the *object* is the constant and
everything else is drawn independently of it:

- **backgrounds** are real underwater photographs (``/work/shared/data/real-underwater``,
  any folder of images), randomly cropped, scaled and flipped; a quarter of the samples have
  no target at all (negatives: reef, fish, divers, sand);
- **targets** are cylinders seen from the side - pipes, piles, cables, ropes - and frames
  of 3-4 joined bars, 1-3 per image, at every angle, from 2 px wide at the model's 320x240
  (8 px at 1280x960) to a third of the image, long enough to leave the frame (partial views);
- **materials** are drawn independently of the background: grey steel, black, rust, painted
  (any hue), bio-fouled (green-brown, speckled), concrete; cylinder shading across the width
  (Lambert, random light direction, ambient 0.2-0.6) and a specular stripe on shiny ones;
- **water** between camera and target follows the image model of :mod:`uwrange.synth.medium`,
  ``I = J t + B (1 - t)``, ``t_c = exp(-beta_c r)``, with ``beta`` of a clear / coastal /
  turbid preset scaled 0.5-1.5, a path ``r`` limited so that the target keeps at least a
  quarter of its contrast (a target nobody can see is not labelled), and the veiling light
  ``B`` taken from the photograph itself (its blurred colour around the target), so the
  target takes the haze and colour cast of the water it is pasted into; forward scatter
  blurs it with ``r``;
- **photometric augmentation** of the whole image: white balance (per-channel gain
  0.7-1.3), a colour cast, gamma 0.6-1.6, Gaussian blur, vignetting, sensor noise and JPEG
  compression (quality 30-95).

Edges are anti-aliased (coverage from the distance to the bar's axis); the label is target
where the coverage exceeds one half. Every sample is a pure function of ``(background, seed)``.

Held-out splits: :func:`split_backgrounds` assigns each photograph to training or validation
by a hash of its path relative to the root, so a photograph (and every sample made from it)
is in exactly one split on every machine.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import DatasetError
from uwrange.io.images import read_image
from uwrange.segment.files import IMAGE_SUFFIXES
from uwrange.synth.medium import WATER_TYPES

__all__ = ["MATERIALS", "find_backgrounds", "split_backgrounds", "composite_sample",
           "photometric_augment", "make_composites"]

#: Material name -> (linear RGB albedo range low, high, shiny probability, texture strength).
MATERIALS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float], float, float]] = {
    "steel": ((0.30, 0.31, 0.32), (0.60, 0.61, 0.63), 0.6, 0.10),
    "black": ((0.02, 0.02, 0.02), (0.07, 0.07, 0.08), 0.5, 0.05),
    "rust": ((0.25, 0.08, 0.02), (0.50, 0.22, 0.08), 0.05, 0.35),
    "painted": ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), 0.4, 0.08),  # hue drawn separately
    "fouled": ((0.10, 0.12, 0.04), (0.30, 0.32, 0.15), 0.0, 0.60),
    "concrete": ((0.30, 0.30, 0.28), (0.55, 0.54, 0.50), 0.0, 0.25),
}
_WATERS = ("clear", "coastal", "turbid")


def find_backgrounds(root: str | Path) -> list[Path]:
    """Every image file under ``root`` (recursively, sorted; masks/ folders skipped).

    Raises
    ------
    DatasetError
        ``root`` is not a folder or holds no image.
    """
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"expected a folder of background photographs, got {root}")
    files = sorted(f for f in root.rglob("*") if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES
                   and "masks" not in f.relative_to(root).parts)
    if not files:
        raise DatasetError(f"expected background photographs under {root}, got none")
    return files


def split_backgrounds(files: Sequence[Path], root: str | Path, *, val_share: float = 0.2
                      ) -> tuple[list[Path], list[Path]]:
    """Training / validation backgrounds by SHA-1 of the path relative to ``root``.

    A file is held out when the first 32 bits of the hash, divided by 2^32, fall below
    ``val_share``: the same file lands in the same split on every machine, whatever else
    is in the folder.
    """
    root = Path(root)
    train, val = [], []
    for f in files:
        h = hashlib.sha1(f.relative_to(root).as_posix().encode("utf-8")).digest()
        (val if int.from_bytes(h[:4], "big") / 2**32 < val_share else train).append(f)
    return train, val


def _srgb_to_linear(v: np.ndarray) -> np.ndarray:
    return (v / 255.0) ** 2.2


def _linear_to_srgb(v: np.ndarray) -> np.ndarray:
    return np.clip(v, 0, 1) ** (1 / 2.2) * 255.0


def _crop(photo: np.ndarray, size_wh: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random crop of 55-100 % of the photo at the target aspect, resized, maybe flipped."""
    w, h = size_wh
    ph, pw = photo.shape[:2]
    aspect = w / h
    scale = rng.uniform(0.55, 1.0)
    cw = min(pw, int(scale * min(pw, ph * aspect)))
    ch = min(ph, int(cw / aspect))
    cw = max(8, cw)
    ch = max(8, ch)
    x0 = int(rng.integers(0, pw - cw + 1))
    y0 = int(rng.integers(0, ph - ch + 1))
    out = cv2.resize(photo[y0:y0 + ch, x0:x0 + cw], (w, h), interpolation=cv2.INTER_AREA)
    return out[:, ::-1].copy() if rng.random() < 0.5 else out


def _albedo(rng: np.random.Generator) -> tuple[np.ndarray, str, float, float]:
    name = str(rng.choice(list(MATERIALS)))
    lo, hi, p_shiny, texture = MATERIALS[name]
    if name == "painted":
        hsv = np.uint8([[[rng.integers(0, 180), rng.integers(120, 256), rng.integers(120, 256)]]])
        rgb = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0].astype(np.float64)
        albedo = _srgb_to_linear(rgb) * rng.uniform(0.5, 0.9)
    else:
        t = rng.random()
        albedo = np.asarray(lo) + t * (np.asarray(hi) - np.asarray(lo))
        albedo = albedo * rng.uniform(0.9, 1.1, 3)
    return albedo, name, float(rng.random() < p_shiny), texture


def _bar_fields(size_wh, p0, direction, half_width, length):
    """Per pixel: distance across the bar's axis (signed) and along it, for a segment."""
    w, h = size_wh
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    d = np.asarray(direction) / np.linalg.norm(direction)
    n = np.array([-d[1], d[0]])
    rx, ry = xx - p0[0], yy - p0[1]
    along = rx * d[0] + ry * d[1]
    across = rx * n[0] + ry * n[1]
    inside_len = (along >= -length / 2) & (along <= length / 2)
    return across / half_width, along, inside_len, n


def _draw_target(size_wh, rng, kind):
    """Coverage (H, W) in [0, 1] and radiance (H, W, 3) of one target (before the water)."""
    w, h = size_wh
    albedo, material, shiny, texture = _albedo(rng)
    light = rng.normal(size=2)
    light /= np.linalg.norm(light) + 1e-9
    ambient = rng.uniform(0.2, 0.6)
    coverage = np.zeros((h, w))
    radiance = np.zeros((h, w, 3))
    if kind == "frame":
        cx, cy = rng.uniform(0, w), rng.uniform(0, h)
        r = rng.uniform(0.2, 0.7) * w
        k = int(rng.integers(3, 5))
        a0 = rng.uniform(0, 2 * np.pi)
        corners = [(cx + r * np.cos(a0 + 2 * np.pi * i / k), cy + r * np.sin(a0 + 2 * np.pi * i / k))
                   for i in range(k)]
        half = np.exp(rng.uniform(np.log(1.0), np.log(0.04 * w)))
        segs = [(corners[i], corners[(i + 1) % k]) for i in range(k)]
    else:
        thin = kind in ("cable", "rope")
        half = (np.exp(rng.uniform(np.log(1.0), np.log(4.0))) if thin
                else np.exp(rng.uniform(np.log(1.5), np.log(0.17 * w))))
        p0 = (rng.uniform(0.0, 1.0) * w, rng.uniform(0.0, 1.0) * h)
        angle = rng.uniform(0, np.pi)
        length = rng.uniform(0.4, 2.5) * w
        d = (np.cos(angle), np.sin(angle))
        segs = [((p0[0] - d[0] * length / 2, p0[1] - d[1] * length / 2),
                 (p0[0] + d[0] * length / 2, p0[1] + d[1] * length / 2))]
    noise_lo = cv2.resize(rng.normal(size=(max(2, h // 16), max(2, w // 16))), (w, h),
                          interpolation=cv2.INTER_CUBIC)
    noise_hi = rng.normal(size=(h, w))
    tex = 1 + texture * (0.6 * noise_lo + 0.4 * noise_hi * (material in ("fouled", "concrete", "rust")))
    for a, b in segs:
        direction = (b[0] - a[0], b[1] - a[1])
        length = float(np.hypot(*direction))
        if length < 1:
            continue
        mid = ((a[0] + b[0]) / 2, (a[1] + b[1]) / 2)
        s, along, inside, nrm = _bar_fields(size_wh, mid, direction, half, length)
        cov = np.clip(half * (1 - np.abs(s)) + 0.5, 0, 1) * inside
        if kind == "rope":  # twisted strands: a periodic brightness along the rope
            tex_here = tex * (0.85 + 0.15 * np.cos(2 * np.pi * (along / max(2.0, 3 * half) + s)))
        else:
            tex_here = tex
        sc = np.clip(s, -1, 1)
        normal_dot = sc * (nrm[0] * light[0] + nrm[1] * light[1]) + np.sqrt(1 - sc**2) * 0.7
        shade = ambient + (1 - ambient) * np.clip(normal_dot, 0, 1)
        rad = albedo[None, None, :] * (shade * tex_here)[..., None]
        if shiny:
            rad = rad + 0.5 * np.exp(-((sc - rng.uniform(-0.5, 0.5)) / 0.12) ** 2)[..., None]
        newer = cov > coverage
        radiance[newer] = rad[newer]
        coverage = np.maximum(coverage, cov)
    return coverage, radiance


def composite_sample(background_bgr: np.ndarray, seed: int, *, size_wh: tuple[int, int] = (320, 240),
                     negative_share: float = 0.25) -> tuple[np.ndarray, np.ndarray]:
    """One training image ``(H, W, 3)`` uint8 BGR and its labels ``(H, W)`` uint8 (1 = target).

    See the module docstring for what is drawn. Deterministic in ``(background, seed)``.
    """
    rng = np.random.default_rng(seed)
    w, h = size_wh
    bg = _srgb_to_linear(_crop(background_bgr, size_wh, rng)[..., ::-1].astype(np.float64))
    image = bg.copy()
    label = np.zeros((h, w), np.uint8)
    if rng.random() >= negative_share:
        veil = cv2.GaussianBlur(bg, (0, 0), 0.08 * w)
        brightness = float(np.clip(veil.mean() * rng.uniform(2.0, 5.0), 0.05, 1.2))
        for _ in range(int(rng.integers(1, 4))):
            kind = str(rng.choice(["pipe", "pipe", "pile", "cable", "rope", "frame"]))
            cov, rad = _draw_target(size_wh, rng, kind)
            if cov.max() < 0.5:
                continue
            optics = WATER_TYPES[str(rng.choice(_WATERS))]
            beta = np.asarray(optics.beta_per_m) * rng.uniform(0.5, 1.5)
            r_max = np.log(4.0) / beta.mean()  # keep at least a quarter of the contrast
            r = rng.uniform(0.2, max(0.3, r_max))
            t = np.exp(-beta * r)
            seen = rad * brightness * t[None, None, :] + veil * (1 - t[None, None, :])
            sigma = 0.3 + optics.forward_scatter * r * 1.5
            seen = cv2.GaussianBlur(seen, (0, 0), sigma)
            cov = cv2.GaussianBlur(cov, (0, 0), max(0.3, 0.5 * sigma))
            image = image * (1 - cov[..., None]) + seen * cov[..., None]
            label[cov > 0.5] = 1
    out = _linear_to_srgb(image)[..., ::-1]
    return photometric_augment(out, rng), label


def photometric_augment(image_bgr: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """White balance, colour cast, gamma, blur, vignetting, noise and JPEG of a float BGR image."""
    h, w = image_bgr.shape[:2]
    v = image_bgr.astype(np.float64) / 255.0
    v = v * rng.uniform(0.7, 1.3, 3)[None, None, :]
    v = v + rng.uniform(-0.06, 0.06, 3)[None, None, :]
    v = np.clip(v, 0, 1) ** rng.uniform(0.6, 1.6)
    if rng.random() < 0.4:
        v = cv2.GaussianBlur(v, (0, 0), rng.uniform(0.3, 1.5))
    if rng.random() < 0.5:
        yy, xx = np.mgrid[0:h, 0:w]
        rr = ((xx - w / 2) ** 2 + (yy - h / 2) ** 2) / ((w / 2) ** 2 + (h / 2) ** 2)
        v = v * (1 - rng.uniform(0.1, 0.6) * rr)[..., None]
    v = v * 255.0 + rng.normal(0, rng.uniform(0, 6), v.shape)
    out = np.clip(np.rint(v), 0, 255).astype(np.uint8)
    if rng.random() < 0.7:
        ok, enc = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(30, 96))])
        out = cv2.imdecode(enc, cv2.IMREAD_COLOR)
    return out


def make_composites(backgrounds: Sequence[Path], seeds: Sequence[int], *,
                    size_wh: tuple[int, int] = (320, 240)) -> tuple[np.ndarray, np.ndarray]:
    """``len(seeds)`` samples, sample ``i`` on background ``seeds[i] mod len(backgrounds)``.

    Returns
    -------
    images : (N, H, W, 3) uint8 BGR
    labels : (N, H, W) uint8
    """
    if not backgrounds:
        raise DatasetError("expected at least one background photograph, got none")
    photos = [read_image(f, what="a background photograph", error=DatasetError) for f in backgrounds]
    images, labels = [], []
    for s in seeds:
        im, lab = composite_sample(photos[int(s) % len(photos)], int(s), size_wh=size_wh)
        images.append(im)
        labels.append(lab)
    return np.stack(images), np.stack(labels)
