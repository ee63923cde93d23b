"""Is a blob an object? The stereo pair tells an object from a piece of the surface behind it.

A segmenter can mark a patch of a wall, a floor or a board as the target class; a depth
measured there is a confident number for something that is not there. The coarse 1/4-size
disparity that ``measure`` has anyway can tell the two apart: an object's outline is a depth
edge (it stands in front of what lies around it), the outline of a patch of a surface is not.

:func:`object_evidence` compares, on the coarse grid, the blob with a ring of pixels around
it. A disparity counts only where it is a measurement: finite, and its block textured
(:func:`uwrange.stereo.texture.textured`; SGBM fills open water with the nearest
foreground's disparity).

1. **The background's plane.** A plane :math:`\\hat d = a u + b v + c` (disparity is affine
   in the image for any plane in space) is fitted robustly to the ring's measured
   disparities: the ring is the pixels between :data:`GAP_PX` and :data:`GAP_PX` +
   :data:`RING_PX` outside the contour (the gap skips the coarse matcher's fattening of a
   foreground edge). Every measured pixel gets its residual :math:`e = d - \\hat d`.
2. **Boundary pieces.** The contour is cut into pieces of :data:`SEGMENT_PX` contour pixels;
   every pixel belongs to the piece of its nearest contour pixel. A piece whose rim (mask
   pixels within :data:`RIM_PX` of the contour) and ring are both measured is a *front step*
   when the rim's median residual exceeds the ring's by more than the band :math:`\\tau`, a
   *back step* when it falls short by more than :math:`\\tau`, else *continuous* (the plane
   takes out a slanted floor's gradient across the outline, which would look like a step).
   A piece with its rim measured and a ring without texture is *open* (open water, a blank
   background: no surface there continues into the blob). Pieces on the image border are
   left out.
3. **Height.** The median residual over the blob's measured pixels: how far it stands proud
   of the background's plane.

The verdict (:class:`ObjectEvidence`): **object** when front steps and open pieces are at
least :data:`MIN_FRONT_SHARE` of the decided pieces and the front steps are no fewer than the
back steps, or when the blob stands at least :math:`\\tau` proud of the plane; **undecided**
(not shown to be an object) when fewer than :data:`MIN_VALID_PX` of its pixels are measured
or nothing around it is; else **surface** ("continuous with the surface behind it"). The band
:math:`\\tau` is :data:`STEP_PX` coarse px, or :data:`STEP_RELATIVE` of the blob's disparity
where that is larger (a step in disparity is a relative step of depth,
:math:`\\Delta d / d = \\Delta Z / Z`). The constants and the measurements behind them are in
``docs/objectness.md``.

:func:`uwrange.stereo.matching.coarse_disparity` computes the input the way ``measure``
computes its whole-frame coarse pass (one shifted SGBM window over the 1/4-size rectified pair, the ends of the
coarse range invalid).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.stereo.matching import coarse_disparity
from uwrange.stereo.texture import MIN_TEXTURE, textured

__all__ = ["ObjectEvidence", "object_evidence", "coarse_disparity", "SEGMENT_PX", "RIM_PX",
           "GAP_PX", "RING_PX", "STEP_PX", "STEP_RELATIVE", "MIN_FRONT_SHARE",
           "MIN_VALID_PX"]

#: Contour pixels per boundary piece (coarse px).
SEGMENT_PX = 8
#: Depth of the blob's rim compared with the ring, coarse px inside the contour.
RIM_PX = 3
#: Coarse px skipped outside the contour: the coarse SGBM carries a foreground's disparity
#: 3-5 coarse px beyond its outline (half a block plus the edge's own texture), so those
#: pixels still look like the blob. With 3 the pipe against open water of
#: ``water_corner_0.80`` read as continuous (docs/objectness.md).
GAP_PX = 5
#: Width of the ring, coarse px beyond the gap.
RING_PX = 6
#: The step band in coarse px (3 px at full size for a 1/4-size pass), the band of
#: :func:`uwrange.pipeline.refine.refine_mask`: about three times the coarse matcher's noise
#: on a textured surface.
STEP_PX = 0.75
#: The step band relative to the blob's disparity, where larger than :data:`STEP_PX` (near
#: targets: a rough or curved surface spreads more in disparity there).
STEP_RELATIVE = 0.04
#: Share of the decided boundary pieces that must be front steps or open (and the front steps
#: at least as many as the back steps). Rendered, every true target has 0.83-1.00, every patch
#: of a wall, floor or board 0.00-0.18, a box on the seabed (an object) 0.43: the threshold
#: lies in the gap (docs/objectness.md).
MIN_FRONT_SHARE = 0.3
#: Fewest valid coarse disparities in the blob to decide anything.
MIN_VALID_PX = 20
#: Fewest measurable pixels on either side of a boundary piece for it to count as measured.
_PIECE_MIN_PX = 4
#: A piece's ring with under this share of textured pixels is open (nothing to match there).
_OPEN_TEXTURED = 0.25


@dataclass(frozen=True)
class ObjectEvidence:
    """What the coarse disparity says about one blob, and the verdict.

    Attributes
    ----------
    is_object : bool
        The blob stands in front of its surroundings (or against none that can be measured).
    verdict : str
        ``"object"``, ``"surface"`` (continuous with what lies around it) or ``"undecided"``
        (too few valid disparities in the blob; ``is_object`` is False).
    reason : str
        One line for the user.
    area_px : int
        Blob pixels (coarse grid).
    valid_fraction : float
        Share of the blob's pixels with a valid disparity.
    ring_valid_fraction : float
        Share of the ring's pixels (inside the image) with a valid disparity.
    disparity_px : float
        Median disparity of the blob, coarse px (NaN when none is valid).
    step_band_px : float
        The band :math:`\\tau`, coarse px.
    boundary_pieces : int
        Boundary pieces with a ring outside them inside the image.
    decided_pieces : int
        Of those, pieces with the rim measured and the ring measured or textureless.
    front_share, back_share, open_share : float
        Share of the decided pieces that are front steps, back steps, or border a ring with
        no texture (open water, a blank background); NaN when none is decided.
    border_share : float
        Share of the contour on the image border (no ring there).
    proud_px : float
        Median height of the blob's disparity above the ring's fitted plane, coarse px (NaN
        when the ring has too few valid pixels to fit one).
    background_spread_px : float
        Robust spread (1.4826 MAD) of the ring's disparities about its plane, coarse px.
    """

    is_object: bool
    verdict: str
    reason: str
    area_px: int
    valid_fraction: float
    ring_valid_fraction: float
    disparity_px: float
    step_band_px: float
    boundary_pieces: int
    decided_pieces: int
    front_share: float
    back_share: float
    open_share: float
    border_share: float
    proud_px: float
    background_spread_px: float

    def to_dict(self) -> dict:
        """JSON-ready: floats rounded to 3 decimals, NaN as None."""
        out = {}
        for k, v in asdict(self).items():
            if isinstance(v, float):
                v = None if not math.isfinite(v) else round(v, 3)
            out[k] = v
        return out


def _group_medians(keys: np.ndarray, values: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Median of ``values`` per integer key in ``0..n-1`` (NaN where none) and the counts."""
    counts = np.bincount(keys, minlength=n)
    med = np.full(n, np.nan)
    if keys.size == 0:
        return med, counts
    order = np.lexsort((values, keys))
    v = values[order]
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    has = counts > 0
    lo = start[has] + (counts[has] - 1) // 2
    hi = start[has] + counts[has] // 2
    med[has] = 0.5 * (v[lo] + v[hi])
    return med, counts


def _robust_plane(u: np.ndarray, v: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, float]:
    """Plane ``d = a u + b v + c`` by least squares with iterated 3-sigma trimming (sigma from
    the median absolute deviation); a strip too thin to fix the slope across it gets a line
    along it instead. Returns the coefficients and the robust spread of the residuals."""
    cu, cv = u.mean(), v.mean()
    x, y = u - cu, v - cv
    cov = np.cov(np.vstack([x, y])) if u.size > 2 else np.eye(2)
    evals, evecs = np.linalg.eigh(cov)
    if math.sqrt(max(evals[0], 0.0)) < max(1.0, 0.15 * math.sqrt(max(evals[1], 1e-12))):
        t = x * evecs[0, 1] + y * evecs[1, 1]
        A = np.column_stack([t, np.ones_like(t)])
        expand = lambda c: np.array([c[0] * evecs[0, 1], c[0] * evecs[1, 1], c[1]])  # noqa: E731
    else:
        A = np.column_stack([x, y, np.ones_like(x)])
        expand = lambda c: c  # noqa: E731
    keep = np.ones(d.size, bool)
    coef = np.zeros(A.shape[1])
    for _ in range(5):
        coef = np.linalg.lstsq(A[keep], d[keep], rcond=None)[0]
        r = d - A @ coef
        sigma = 1.4826 * float(np.median(np.abs(r[keep] - np.median(r[keep]))))
        new = np.abs(r) <= max(3.0 * sigma, 0.1)
        if new.sum() < A.shape[1] + 1 or np.array_equal(new, keep):
            break
        keep = new
    a, b, c = expand(coef)
    spread = 1.4826 * float(np.median(np.abs(r[keep])))
    return np.array([a, b, c - a * cu - b * cv]), spread


def object_evidence(mask: np.ndarray, disparity_px: np.ndarray, left_gray: np.ndarray, *,
                    block_px: int = 5, min_texture: float = MIN_TEXTURE) -> ObjectEvidence:
    """Does the coarse disparity show the blob ``mask`` as an object in front of its surroundings?

    Parameters
    ----------
    mask : numpy.ndarray
        ``(h, w)`` bool, one blob (target) in the rectified left frame at the coarse pass's
        size.
    disparity_px : numpy.ndarray
        ``(h, w)`` float coarse disparity of the same frame (:func:`coarse_disparity`), coarse
        px; NaN (any non-finite value) invalid.
    left_gray : numpy.ndarray
        ``(h, w)`` the coarse rectified left grey image the disparity was matched on: a
        disparity counts only where its block is textured
        (:func:`uwrange.stereo.texture.textured`).
    block_px : int, optional
        The coarse matcher's block size.
    min_texture : float, optional
        Texture threshold, grey levels per px (:data:`uwrange.stereo.texture.MIN_TEXTURE`).

    Returns
    -------
    ObjectEvidence
        The numbers and the verdict (module docstring). An empty mask is ``"undecided"``.

    Raises
    ------
    InputError
        An array not 2-D or empty, or the three of different shapes.

    Notes
    -----
    A robust plane :math:`\\hat d(u, v)` is fitted to the ring's measured disparities (least
    squares, trimmed at 3 sigma) and every measured pixel gets its residual
    :math:`e = d - \\hat d`. A boundary piece with rim and ring medians :math:`e_{rim}`,
    :math:`e_{ring}` is a front step when :math:`e_{rim} - e_{ring} > \\tau`, a back step when
    :math:`e_{ring} - e_{rim} > \\tau`, else continuous; the plane takes out the gradient of a
    slanted floor across the boundary, which would otherwise look like a step. With
    :math:`\\tilde d` the blob's median disparity, :math:`\\tau = \\max(\\tau_0, r\\, \\tilde d)`,
    :math:`\\tau_0` = :data:`STEP_PX`, :math:`r` = :data:`STEP_RELATIVE`. The height above the
    background is the median :math:`e` over the blob. Disparity is affine in the image for a
    plane in space (a plane induces a homography between the views; for a rectified pair the
    disparity is :math:`d = a u + b v + c`: Hartley & Zisserman, *Multiple View Geometry*,
    2nd ed., 2004, §13.1), so a patch of a flat wall or floor lies on its ring's plane.
    """
    m = np.asarray(mask)
    d_all = np.asarray(disparity_px, dtype=np.float64)
    gray = np.asarray(left_gray)
    if m.ndim != 2 or d_all.ndim != 2 or gray.ndim != 2 or 0 in (m.size, d_all.size, gray.size):
        raise InputError(f"expected a 2-D mask, coarse disparity and grey image, got shapes "
                         f"{m.shape}, {d_all.shape} and {gray.shape}")
    if not m.shape == d_all.shape == gray.shape:
        raise InputError(f"expected a mask and a grey image of the coarse disparity's shape "
                         f"{d_all.shape}, got {m.shape} and {gray.shape}")
    m = m.astype(bool)
    area = int(m.sum())
    nan = math.nan
    if area == 0:
        return ObjectEvidence(False, "undecided", "empty mask: nothing to test", 0, 0.0, 0.0,
                              nan, nan, 0, 0, nan, nan, nan, 0.0, nan, nan)
    H, W = m.shape
    reach = GAP_PX + RING_PX + block_px
    ys, xs = np.nonzero(m)
    y0, y1 = max(0, ys.min() - reach), min(H, ys.max() + reach + 1)
    x0, x1 = max(0, xs.min() - reach), min(W, xs.max() + reach + 1)
    sub = m[y0:y1, x0:x1]
    d = d_all[y0:y1, x0:x1]
    tex = textured(gray[y0:y1, x0:x1], block_px, min_texture)
    measurable = np.isfinite(d) & tex
    h, w = sub.shape

    # Boundary pieces: the contour in order, cut every SEGMENT_PX pixels; every pixel of the
    # crop is given the piece of its nearest contour pixel and its distance to it.
    contours, _ = cv2.findContours(sub.astype(np.uint8), cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
    piece = np.zeros((h, w), np.int32)
    n_pieces = 0
    for c in contours:
        pts = c.reshape(-1, 2)
        ids = n_pieces + 1 + np.arange(len(pts)) // SEGMENT_PX
        piece[pts[:, 1], pts[:, 0]] = ids
        n_pieces = int(ids.max())
    edge = piece > 0
    ey, ex = np.nonzero(edge)
    on_border = (ex + x0 == 0) | (ey + y0 == 0) | (ex + x0 == W - 1) | (ey + y0 == H - 1)
    border_share = float(on_border.mean())
    dist, labels = cv2.distanceTransformWithLabels((~edge).astype(np.uint8), cv2.DIST_L2,
                                                   cv2.DIST_MASK_5, labelType=cv2.DIST_LABEL_PIXEL)
    lut = np.zeros(int(labels.max()) + 1, np.int32)
    lut[labels[ey, ex]] = piece[ey, ex]
    near = lut[labels]
    # Pieces on the image border have nothing measured beyond them: left out.
    piece_border = np.zeros(n_pieces + 1, bool)
    piece_border[piece[ey, ex][on_border]] = True
    # The ring inside the image only: the crop was cut at the image's edge.
    rim = sub & (dist <= RIM_PX)
    ring_all = ~sub & (dist > GAP_PX) & (dist <= GAP_PX + RING_PX)
    ring = ring_all & measurable
    blob = sub & measurable
    n_valid = int(blob.sum())
    valid_fraction = n_valid / area
    ring_valid_fraction = float(ring.sum() / max(1, ring_all.sum()))
    d_blob = float(np.median(d[blob])) if n_valid else nan
    tau = max(STEP_PX, STEP_RELATIVE * abs(d_blob)) if n_valid else nan

    # Residuals from the background's plane (raw disparities when the ring cannot fix one).
    resid = d
    proud = spread = nan
    if ring.sum() >= MIN_VALID_PX and n_valid:
        vv, uu = np.nonzero(ring)
        # A plane's three coefficients are fixed as well by 3000 of the ring's pixels (a
        # near target's ring holds up to 10 000): every k-th, in scan order.
        k = -(-vv.size // 3000)
        coef, spread = _robust_plane(uu[::k].astype(np.float64), vv[::k].astype(np.float64),
                                     d[vv[::k], uu[::k]])
        resid = d - (coef[0] * np.arange(w)[None, :] + coef[1] * np.arange(h)[:, None] + coef[2])
        proud = float(np.median(resid[blob]))
    n = n_pieces + 1
    med_in, cnt_in = _group_medians(near[rim & measurable], resid[rim & measurable], n)
    med_out, cnt_out = _group_medians(near[ring], resid[ring], n)
    ring_px = np.bincount(near[ring_all], minlength=n)
    ring_tex = np.bincount(near[ring_all & tex], minlength=n)
    usable = np.arange(1, n)[~piece_border[1:]]
    rim_ok = usable[cnt_in[usable] >= _PIECE_MIN_PX]
    measured = rim_ok[cnt_out[rim_ok] >= _PIECE_MIN_PX]
    # Open: the ring beside the piece has no texture at all to match (open water, a blank
    # background), so no surface there continues into the blob.
    open_ = rim_ok[(cnt_out[rim_ok] < _PIECE_MIN_PX)
                   & (ring_tex[rim_ok] < _OPEN_TEXTURED * np.maximum(ring_px[rim_ok], 1))]
    diff = med_in[measured] - med_out[measured]
    n_front, n_back = int((diff > tau).sum()), int((diff < -tau).sum())
    decided = measured.size + open_.size
    front = n_front / decided if decided else nan
    back = n_back / decided if decided else nan
    open_share = open_.size / decided if decided else nan

    def verdict(kind: str, reason: str) -> ObjectEvidence:
        return ObjectEvidence(kind == "object", kind, reason, area, valid_fraction,
                              ring_valid_fraction, d_blob, tau, int(usable.size), int(decided),
                              front, back, open_share, border_share, proud, spread)

    if n_valid < MIN_VALID_PX:
        return verdict("undecided", f"only {n_valid} of its {area} coarse pixels have a "
                       "measurable disparity: the stereo pair cannot tell whether it is an object")
    if decided and front + open_share >= MIN_FRONT_SHARE and front >= back:
        what = (f"{100 * front:.0f} % of its outline is a depth step in front of what lies "
                "around it") if front >= open_share else (
                f"{100 * (front + open_share):.0f} % of its outline is a depth step or "
                "borders open water / a blank background")
        return verdict("object", what)
    if math.isfinite(proud) and proud >= tau:
        return verdict("object", f"it stands {proud:.2f} px of disparity proud of the surface "
                       "around it")
    if not decided and not math.isfinite(proud):
        return verdict("undecided", "nothing measurable around it (it fills the view or the "
                       "image border cuts it): the stereo pair cannot tell whether it is an object")
    outline = f"no depth step on {100 * (1 - front - open_share):.0f} % of its outline and " \
        if decided else ""
    height = f"{proud:+.2f} px" if math.isfinite(proud) else "an unknown height"
    return verdict("surface", f"continuous with the surface behind it: {outline}{height} of "
                   f"disparity from the surface around it (band {tau:.2f} px)")
