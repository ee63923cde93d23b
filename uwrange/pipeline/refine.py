"""Target masks checked by geometry: the coarse disparity decides what belongs to a target.

A segmentation mask can split one pipe into two blobs, leak onto the floor beside it or cover
only part of it (one pipe at 3 m came out as two blobs plus a blob of floor, and the
distance was then 2.5 % off). The coarse 1/4-size disparity that ``measure`` computes anyway
tells these cases apart, cheaply, at coarse resolution:

1. **One surface model per group of blobs.** For every blob (8-connected, at coarse size)
   with enough valid disparities a plane ``d = a u + b v + c`` is fitted by RANSAC
   (inlier band ``tau``) and refitted by least squares on its inliers. For an elongated
   blob (minor / major standard deviation of its pixel coordinates below
   ``elongation``: a pipe, pile or cable seen from the side) the model used to extrapolate
   is linear along its principal axis with a parabolic profile across it,
   ``d = c + g t + k s + q s^2`` (``t``, ``s``: coordinates along and across the axis): a
   plane fitted to a thin strip has an ill-determined slope across it, and a near pipe
   bulges towards the camera.
2. **Blobs on one continuous surface are one target**: blob ``j`` joins blob ``i`` when
   the median residual of ``j``'s disparities under ``i``'s model is below ``tau`` and ``j``
   lies in ``i``'s corridor (its axis, widened by its half width plus one coarse pixel) -
   or, for compact blobs, within one blob size. Merged blobs are joined along the corridor.
3. **Leaks are dropped**: mask pixels whose valid disparity leaves the group's surface
   (residual above ``2 tau``) are removed - a blob of floor behind the pipe, a rock beside it.
4. **Partial masks grow**: from the cleaned mask, neighbouring pixels whose disparity fits
   the model (residual below ``tau``) are added repeatedly, for an elongated group only inside
   its corridor (so that growth runs along the pipe, not along the floor row where the floor
   happens to be at the pipe's depth), for a compact one within half its size.

Pixels without a valid disparity (NaN: textureless water, occlusions) are never removed and
never grown into, except in the gap between two merged blobs of one elongated target. A target
is left as it is (and its record says why) when under ``min_valid_fraction`` of its coarse
pixels have a valid disparity (:func:`refine_mask` states the measurement).
Changes are made at coarse size and applied to the full-size mask (each coarse pixel covers
``s x s`` pixels): unchanged pixels keep their full-resolution edges.

:func:`refine_mask` is pure (arrays in, arrays and a record out); ``uwrange measure
--refine-mask`` is meant to call it after the coarse pass (see ``docs/segmentation.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["GroupRecord", "RefineRecord", "RefineResult", "refine_mask", "fit_surface"]


@dataclass(frozen=True)
class GroupRecord:
    """What the refinement did to one target (a group of merged blobs).

    Attributes
    ----------
    blobs_merged : int
        Blobs of the input mask that form this target (1 = no merge).
    pixels_added, pixels_removed : int
        Full-resolution pixels added (growth, joined gaps) and removed (leaks).
    model : str
        ``"axis"`` (elongated: line along the principal axis) or ``"plane"``.
    inlier_fraction : float
        Share of the group's valid coarse disparities within ``tau`` of the model.
    valid_fraction : float
        Share of the group's coarse pixels with a valid disparity.
    skipped : str or None
        Why the group was left as it was (too few valid disparities to decide); None when it
        was refined.
    """

    blobs_merged: int
    pixels_added: int
    pixels_removed: int
    model: str
    inlier_fraction: float
    valid_fraction: float = 1.0
    skipped: str | None = None

    def to_dict(self) -> dict:
        d = {"blobs_merged": self.blobs_merged, "pixels_added": self.pixels_added,
             "pixels_removed": self.pixels_removed, "model": self.model,
             "inlier_fraction": round(self.inlier_fraction, 3),
             "valid_fraction": round(self.valid_fraction, 3)}
        if self.skipped is not None:
            d["skipped"] = self.skipped
        return d


@dataclass(frozen=True)
class RefineRecord:
    """The whole refinement: totals and one :class:`GroupRecord` per refined target."""

    blobs_in: int
    blobs_out: int
    pixels_added: int
    pixels_removed: int
    groups: tuple[GroupRecord, ...] = field(default_factory=tuple)
    skipped_blobs: int = 0

    def to_dict(self) -> dict:
        return {"blobs_in": self.blobs_in, "blobs_out": self.blobs_out,
                "pixels_added": self.pixels_added, "pixels_removed": self.pixels_removed,
                "skipped_blobs": self.skipped_blobs, "targets": [g.to_dict() for g in self.groups]}


@dataclass(frozen=True)
class RefineResult:
    """The refined ``(H, W)`` bool mask and what was done."""

    mask: np.ndarray
    record: RefineRecord


@dataclass(frozen=True)
class _Model:
    kind: str  # "axis" or "plane"
    coef: tuple[float, ...]  # axis: (c, g); plane: (a, b, c)
    centre: tuple[float, float]
    axis: tuple[float, float]  # unit vector along the major axis
    half_width: float  # coarse px across the axis (elongated) or half the size (compact)
    t_range: tuple[float, float]  # extent along the axis of the pixels it was fitted on

    def predict(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        if self.kind == "axis":
            t, s = self.along(u, v), self.across(u, v)
            return self.coef[0] + self.coef[1] * t + self.coef[2] * s + self.coef[3] * s * s
        return self.coef[0] * u + self.coef[1] * v + self.coef[2]

    def across(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return -(u - self.centre[0]) * self.axis[1] + (v - self.centre[1]) * self.axis[0]

    def along(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return (u - self.centre[0]) * self.axis[0] + (v - self.centre[1]) * self.axis[1]


def fit_surface(u: np.ndarray, v: np.ndarray, d: np.ndarray, *, tau: float,
                elongation: float = 0.35, iterations: int = 200, seed: int = 0
                ) -> tuple[_Model, np.ndarray]:
    """Robust disparity model of one blob's pixels ``(u, v)`` with valid disparities ``d``.

    RANSAC over planes (3-point samples, ``iterations``, seeded), least squares on the
    inliers; an elongated pixel set gets the line-along-the-axis model, fitted on the
    plane's inliers (module docstring).

    Returns
    -------
    model : _Model
    inliers : numpy.ndarray
        Bool per point, residual below ``tau`` under the returned model.
    """
    u, v, d = (np.asarray(a, np.float64) for a in (u, v, d))
    rng = np.random.default_rng(seed)
    A = np.column_stack([u, v, np.ones_like(u)])
    n = len(d)
    best = None
    if n > 3:
        # All hypotheses at once, scored on at most 2000 points (the consensus of a plane is
        # a share; a subsample estimates it to +-1 %): ~5 ms instead of ~250 for 20 000 px.
        idx = rng.integers(0, n, (iterations, 3))
        M, y = A[idx], d[idx]
        ok = np.abs(np.linalg.det(M)) > 1e-6
        if ok.any():
            coefs = np.linalg.solve(M[ok], y[ok][..., None])[..., 0]
            probe = rng.choice(n, min(n, 2000), replace=False)
            counts = (np.abs(A[probe] @ coefs.T - d[probe, None]) < tau).sum(axis=0)
            best = coefs[int(np.argmax(counts))]
    inl = np.ones(n, bool) if best is None else np.abs(A @ best - d) < tau
    if inl.sum() < 3:
        inl = np.ones(n, bool)
    # The least-squares fits below use at most 3000 points (a few coefficients are fixed as
    # well by them; lstsq on 20 000 was most of refine_mask's time on a loaded machine).
    fit = np.ones(n, bool)
    if n > 3000:
        fit = np.zeros(n, bool)
        fit[rng.choice(n, 3000, replace=False)] = True
    cu, cv = float(u[inl].mean()), float(v[inl].mean())
    cov = np.cov(np.vstack([u[inl] - cu, v[inl] - cv])) if inl.sum() > 2 else np.eye(2)
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    t = (u - cu) * major[0] + (v - cv) * major[1]
    s = -(u - cu) * major[1] + (v - cv) * major[0]
    # PCA tilts the axis of a cut-off piece (a parallelogram) towards its cut; the centres of
    # the slices across the axis lie on the true axis: turn the axis onto their line.
    for _ in range(2):
        bins = np.floor(t[inl]).astype(np.int64)
        bins -= bins.min()
        count = np.bincount(bins)
        centre = np.bincount(bins, weights=s[inl]) / np.maximum(count, 1)
        # Only slices at least 90 % as long as the median: a slice crossing the cut end of a
        # piece is truncated on one side and would bias the axis (docs/matching.md, "Constants").
        good = count >= 0.9 * np.median(count[count > 0])
        if good.sum() < 3:
            break
        slope, offset = np.polyfit(np.flatnonzero(good) + np.floor(t[inl]).min(), centre[good], 1)
        angle = np.arctan(slope)
        c, sn = np.cos(angle), np.sin(angle)
        major = np.array([major[0] * c - major[1] * sn, major[0] * sn + major[1] * c])
        cu, cv = cu - offset * major[1], cv + offset * major[0]
        t = (u - cu) * major[0] + (v - cv) * major[1]
        s = -(u - cu) * major[1] + (v - cv) * major[0]
    if True:  # the axis model for every blob (see the module docstring)
        # d = c + g t + k s + q s^2: linear along the axis (inverse depth is affine along a
        # 3-D line), and the cylinder's bulge across it (a near pipe's centre is up to its
        # radius nearer than its silhouette: 12 % of the disparity for r = 0.1 m at 0.8 m).
        B = np.column_stack([np.ones_like(t), t, s, s * s])
        sel = inl
        for _ in range(3):
            use = sel & fit if (sel & fit).sum() >= 4 else sel
            coef4 = np.linalg.lstsq(B[use], d[use], rcond=None)[0]
            new = np.abs(B @ coef4 - d) < 2 * tau
            if new.sum() < 4 or np.array_equal(new, sel):
                break
            sel = new
        model = _Model("axis", tuple(float(x) for x in coef4), (cu, cv),
                       (float(major[0]), float(major[1])), _half_width(t[sel], s[sel]),
                       (float(t[sel].min()), float(t[sel].max())))
    else:
        coef = np.linalg.lstsq(A[inl & fit], d[inl & fit], rcond=None)[0]
        model = _Model("plane", tuple(float(x) for x in coef), (cu, cv),
                       (float(major[0]), float(major[1])),
                       0.5 * float(max(np.ptp(u[inl]), np.ptp(v[inl]))) + 1.0,
                       (float(t[inl].min()), float(t[inl].max())))
    return model, np.abs(model.predict(u, v) - d) < tau


def _half_width(t: np.ndarray, s: np.ndarray) -> float:
    """Typical half width across the axis: the median over 1-px slices along it of the
    slice's largest ``|s|``, plus one pixel. A leak widens a few slices, not the median."""
    bins = np.floor(t).astype(np.int64)
    bins -= bins.min()
    widest = np.zeros(int(bins.max()) + 1)
    np.maximum.at(widest, bins, np.abs(s))
    return float(np.median(widest[widest > 0])) + 1.0 if (widest > 0).any() else 1.0


def refine_mask(mask: np.ndarray, coarse_disparity: np.ndarray, *, tau_px: float = 0.75,
                min_valid_px: int = 30, elongation: float = 0.35, seed: int = 0,
                min_valid_fraction: float = 0.5) -> RefineResult:
    """Merge, clean and grow a target mask by the continuity of the coarse disparity.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool target mask (rectified left frame, full resolution).
    coarse_disparity : numpy.ndarray
        ``(h, w)`` float disparity of the same frame at ``1/s`` size (``H = s h``,
        ``W = s w``), in coarse pixels; NaN (or any non-finite value) = invalid.
    tau_px : float, optional
        Inlier band of the surface model, coarse pixels (0.75 coarse px = 3 px at full size
        for ``s = 4``, about three times the coarse matcher's noise on textured targets).
    min_valid_px : int, optional
        Blobs with fewer valid coarse disparities are left as they are.
    elongation : float, optional
        Minor / major axis ratio below which a blob is treated as elongated (module docstring).
    seed : int, optional
        Seeds RANSAC (the result is deterministic).
    min_valid_fraction : float, optional
        A target (group of blobs) with a smaller share of valid coarse disparities is left as
        it is (``GroupRecord.skipped`` says why): below that a decision rests on a minority
        of the target's pixels (the measurements behind 0.5: ``docs/matching.md``,
        "Constants").

    Returns
    -------
    RefineResult

    Raises
    ------
    InputError
        Arrays of the wrong rank, sizes that are not an integer multiple, or ``tau_px`` /
        ``min_valid_px`` out of range.
    """
    mask = np.asarray(mask, bool)
    disp = np.asarray(coarse_disparity, np.float64)
    if mask.ndim != 2 or disp.ndim != 2 or disp.size == 0:
        raise InputError(f"expected a 2-D mask and a 2-D coarse disparity, got shapes {mask.shape} "
                         f"and {disp.shape}")
    H, W = mask.shape
    h, w = disp.shape
    s = H // h
    if s < 1 or H != s * h or W != s * w:
        raise InputError(f"expected the mask to be an integer multiple of the coarse disparity "
                         f"({w}x{h}), got {W}x{H}")
    if not tau_px > 0 or min_valid_px < 3:
        raise InputError(f"expected tau_px > 0 and min_valid_px >= 3, got {tau_px} and {min_valid_px}")
    if not 0 <= min_valid_fraction <= 1:
        raise InputError(f"expected min_valid_fraction in [0, 1], got {min_valid_fraction}")
    valid = np.isfinite(disp)
    # Full-resolution mask pixels per coarse pixel: INTER_AREA averages whole s x s blocks, so
    # of a mask worth s^2 per pixel it gives the count exactly (in uint8 while s^2 <= 255).
    mask8 = np.ascontiguousarray(mask).view(np.uint8)
    if s == 1:
        in_block = mask.astype(np.int64)
    elif s * s <= 255:
        in_block = cv2.resize(mask8 * np.uint8(s * s), (w, h),
                              interpolation=cv2.INTER_AREA).astype(np.int64)
    else:
        in_block = np.rint(cv2.resize(mask.astype(np.float32), (w, h),
                                      interpolation=cv2.INTER_AREA) * (s * s)).astype(np.int64)
    small = in_block * 2 > s * s
    n_blobs, labels = cv2.connectedComponents(small.astype(np.uint8), connectivity=8)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    models: dict[int, _Model] = {}
    inliers: dict[int, np.ndarray] = {}
    skipped = 0
    for b in range(1, n_blobs):
        sel = (labels == b) & valid
        if sel.sum() < min_valid_px:
            skipped += 1
            continue
        models[b], inliers[b] = fit_surface(uu[sel], vv[sel], disp[sel],
                                            tau=_band(disp[sel], tau_px), elongation=elongation,
                                            seed=seed)
    # Group blobs on one surface (union-find over pairwise agreement).
    parent = {b: b for b in models}

    def root(b: int) -> int:
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        return b

    keys = sorted(models)
    for i in keys:
        for j in keys:
            if i >= j or root(i) == root(j):
                continue
            tau = _band(disp[((labels == i) | (labels == j)) & valid], tau_px)
            if _agrees(models[i], labels == j, uu, vv, disp, valid, tau) or \
                    _agrees(models[j], labels == i, uu, vv, disp, valid, tau):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for b in keys:
        groups.setdefault(root(b), []).append(b)
    records = []
    for members in groups.values():
        region = np.isin(labels, members)
        sel = region & valid
        tau = _band(disp[sel], tau_px)
        if len(members) == 1:  # the same pixels, band and seed as the blob's own fit
            model, inl = models[members[0]], inliers[members[0]]
        else:
            model, inl = fit_surface(uu[sel], vv[sel], disp[sel], tau=tau, elongation=elongation,
                                     seed=seed)
        resid = np.abs(model.predict(uu, vv) - disp)
        fits = valid & (resid < tau)
        # Refine only what the coarse disparity can decide.
        valid_fraction = float(sel.sum() / max(1, region.sum()))
        if valid_fraction < min_valid_fraction:
            none = np.zeros((h, w), bool)
            records.append((members, model.kind, float(inl.mean()), none, none, valid_fraction,
                            f"{100 * valid_fraction:.0f} % of its coarse pixels have a valid "
                            f"disparity, under {100 * min_valid_fraction:.0f} %: too few to decide"))
            continue
        # Inside the target's typical width a pixel goes when it leaves the surface by 2 tau;
        # beyond that width (where leaks are) already when it leaves it by tau.
        across = np.abs(model.across(uu, vv))
        wide = across > model.half_width
        leak = _outer(region & valid & ((resid > 2 * tau) | (wide & (resid > tau))), region)
        kept = region & ~leak
        if model.kind == "axis":
            corridor = ~wide
            # Growth stays within the mask's own width (the corridor's extra coarse pixel is
            # for recognising a blob, not for growing): across a pipe's silhouette the coarse
            # SGBM fattens the foreground by about a coarse pixel, so a wider grown end takes
            # in background.
            grow_corridor = across <= model.half_width - _GROW_INSET_PX
        else:
            corridor = cv2.dilate(region.astype(np.uint8), np.ones((3, 3), np.uint8),
                                  iterations=max(1, int(0.5 * model.half_width))).astype(bool)
            grow_corridor = corridor
        joined = np.zeros((h, w), bool)
        allowed = fits & grow_corridor
        if model.kind == "axis":
            # Grow along the axis only: where the mask already crosses the target, its width is
            # trusted (coarse blocks would only fatten the edges); gaps and the ends are open.
            t = model.along(uu, vv)
            t_bin = np.floor(t).astype(np.int64)
            lo_bin = int(t_bin.min())
            counts = np.bincount((t_bin[kept] - lo_bin), minlength=int(t_bin.max()) - lo_bin + 1)
            full = counts >= 0.6 * np.median(counts[counts > 0])
            covered = full[t_bin - lo_bin]
            allowed &= ~covered
            if len(members) > 1:
                t_in = t[kept]
                joined = corridor & (t >= t_in.min()) & (t <= t_in.max()) & ~covered & (~valid | fits)
        grown = _reconstruct(kept | joined, allowed)
        kernel = np.ones((3, 3), np.uint8)
        added = grown & ~region
        # Coarse pixels of the mask that touch an addition are filled whole at full size:
        # a partly covered seam pixel would otherwise leave a gap of a few rows between the
        # original piece and what grew from it (two blobs where there is one target).
        added |= kept & cv2.dilate(added.astype(np.uint8), kernel).astype(bool)
        records.append((members, model.kind, float(inl.mean()), added, leak, valid_fraction,
                        None))
    # Apply the coarse changes to the full-resolution mask: one code per coarse pixel (0 keep,
    # 1 remove, 2 add: an addition wins), brought up once. The pixel counts come from the
    # mask's pixels per coarse block (each coarse pixel covers s x s full ones).
    remove_small = np.any([r[4] for r in records], axis=0) if records else np.zeros((h, w), bool)
    add_small = np.any([r[3] for r in records], axis=0) if records else np.zeros((h, w), bool)
    code = np.where(add_small, 2, remove_small.astype(np.uint8)).astype(np.uint8)
    code_full = cv2.resize(code, (W, H), interpolation=cv2.INTER_NEAREST) if s > 1 else code
    out = np.where(code_full == 0, mask, code_full == 2)
    out, slivers_px = _drop_slivers(out, code_full == 1, s)
    empty = s * s - in_block  # full pixels of each coarse block outside the mask
    groups_out = []
    for members, kind, inlier_frac, added, removed, valid_frac, skip in records:
        groups_out.append(GroupRecord(
            blobs_merged=len(members),
            pixels_added=int(empty[added].sum()),
            pixels_removed=int(in_block[removed].sum()),
            model=kind, inlier_fraction=inlier_frac, valid_fraction=valid_frac,
            skipped=skip))
    groups_out.sort(key=lambda g: -(g.pixels_added + g.pixels_removed))
    n_out = cv2.connectedComponents(out.view(np.uint8), connectivity=8)[0] - 1
    n_in = cv2.connectedComponents(mask8, connectivity=8)[0] - 1
    record = RefineRecord(blobs_in=n_in, blobs_out=n_out,
                          pixels_added=int(empty[add_small].sum()),
                          pixels_removed=int(in_block[remove_small & ~add_small].sum()) + slivers_px,
                          groups=tuple(groups_out), skipped_blobs=skipped)
    return RefineResult(mask=out, record=record)


#: Growth across an elongated target's axis stops this far (coarse px) inside the corridor.
_GROW_INSET_PX = 1.0

#: A piece cut off by a removal under this share of the largest piece is a sliver.
_SLIVER_SHARE = 0.02


def _drop_slivers(mask: np.ndarray, removed: np.ndarray, scale: int) -> tuple[np.ndarray, int]:
    """``mask`` without the slivers a removal cut off: pieces touching a removed block that
    are under one coarse pixel (``scale^2`` px) or under 2 % of the largest piece. A coarse
    pixel removed at a mask's edge leaves the full-resolution pixels of the edge beyond it
    as thin pieces (20-70 of them along a near pipe), which are no target; a piece that a
    removed leak bridge separates from another target is far larger than 2 %."""
    if scale <= 1 or not removed.any():
        return mask, 0
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.view(np.uint8), connectivity=8)
    near = cv2.dilate(removed.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    touches = np.zeros(n, bool)
    touches[np.unique(labels[near & mask])] = True
    area = stats[:, cv2.CC_STAT_AREA]
    largest = int(area[1:].max()) if n > 1 else 0
    drop = touches & ((area < scale * scale) | (area < _SLIVER_SHARE * largest))
    drop[0] = False
    gone = drop[labels]
    return mask & ~gone, int(gone.sum())


def _outer(off_surface: np.ndarray, region: np.ndarray) -> np.ndarray:
    """The off-surface pixels that form a leak: their 8-connected pieces that reach the
    region's edge. A leak onto the floor or a rock is a piece of the mask at its border; an
    off-surface pixel inside the target (a mismatch on a near, magnified, smoothly curved
    pipe) is not, and removing those pixels cut undamaged near masks into 25-70 blobs."""
    if not off_surface.any():
        return off_surface
    edge = region & ~cv2.erode(region.astype(np.uint8), np.ones((3, 3), np.uint8),
                               borderType=cv2.BORDER_CONSTANT, borderValue=0).astype(bool)
    n, labels = cv2.connectedComponents(off_surface.astype(np.uint8), connectivity=8)
    touching = np.zeros(n, bool)
    touching[np.unique(labels[edge & off_surface])] = True
    touching[0] = False
    return touching[labels]


def _reconstruct(seed: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """``seed`` grown over the ``allowed`` pixels 8-connected to it (repeated 3x3 dilation
    inside ``allowed`` until nothing changes, in one labelling)."""
    n, labels = cv2.connectedComponents((seed | allowed).astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[np.unique(labels[seed])] = True
    keep[0] = False
    return keep[labels] | seed


def _band(d: np.ndarray, tau_px: float) -> float:
    """Inlier band: ``tau_px``, narrowed to 10 % of the median disparity for far targets
    (a band of fixed width spans ever more depth as the disparity falls), never below 0.3."""
    return float(np.clip(0.1 * abs(np.median(d)), 0.3, tau_px))


def _agrees(model: _Model, other: np.ndarray, uu, vv, disp, valid, tau: float) -> bool:
    """Do the valid disparities of blob ``other`` lie on ``model``'s surface and in its reach?"""
    sel = other & valid
    if sel.sum() < 3:
        return False
    resid = np.abs(model.predict(uu[sel], vv[sel]) - disp[sel])
    if np.median(resid) >= tau:
        return False
    if model.kind == "axis":
        return bool(np.median(np.abs(model.across(uu[sel], vv[sel]))) <= model.half_width)
    dist = np.hypot(uu[sel] - model.centre[0], vv[sel] - model.centre[1])
    return bool(np.min(dist) <= 3 * model.half_width)
