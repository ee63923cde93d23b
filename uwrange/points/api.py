"""Points and lengths from a raw stereo pair: :func:`measure_points`, :func:`measure_length`.

The steps, per point: the left pixel is checked (inside the image, finite) and rectified by
the calibration's exact law; its right pixel is given (clicked in both images, EventMeasure
style: its epipolar residual is reported) or found (:func:`uwrange.points.finder.find_right_point`
along the rectified row, over the disparities of ``min_distance_m`` .. ``max_distance_m``);
the two rays are intersected (:class:`~uwrange.points.triangulate.PointTriangulator`); the
covariance follows (:mod:`uwrange.points.precision`); the rules are applied
(:mod:`uwrange.points.rules`).

Errors: a pixel outside the image or not finite, images of another size than the
calibration's, bad parameters: :class:`~uwrange.errors.InputError`. A point that has no
match (textureless, occluded, out of the working range) is *returned*, not raised, with NaN
coordinates and ``checks.accepted`` False and the reason: one bad end must not cost the
other measurements of a file. The command line turns "nothing measurable" into exit 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import Rectification, build_rectification, unrectify_points
from uwrange.calib.volume import depth_position
from uwrange.errors import InputError
from uwrange.io.images import to_gray
from uwrange.points.finder import DEFAULT_PATCH_PX, find_right_point
from uwrange.points.precision import (
    UNCERTAINTY_FROM_COVARIANCE,
    UNCERTAINTY_FROM_ERROR_MODEL,
    half_width_m,
    has_covariance,
    length_sigma_m,
    point_precision,
)
from uwrange.points.results import LengthMeasurement, PointMeasurement
from uwrange.points.rules import AcceptanceRules, Checks, length_reasons, point_reasons
from uwrange.points.triangulate import PointTriangulator
from uwrange.stereo.matching import disparity_search_range

__all__ = ["StereoPoints", "measure_points", "measure_length"]


@dataclass
class StereoPoints:
    """A calibration prepared for point measurements: its rectification tables, built once.

    Parameters
    ----------
    calibration : StereoCalibration

    Examples
    --------
    For many pairs or lengths with one calibration, build it once and pass it as
    ``prepared=`` to :func:`measure_points` / :func:`measure_length` (the tables of a
    1280x960 pair take about a second).
    """

    calibration: StereoCalibration
    rectification: Rectification = field(init=False, repr=False)
    triangulator: PointTriangulator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not isinstance(self.calibration, StereoCalibration):
            raise InputError(f"expected a StereoCalibration, got {type(self.calibration).__name__}")
        self.rectification = build_rectification(self.calibration)
        self.triangulator = PointTriangulator(self.calibration)

    def disparity_range_px(self, min_distance_m: float, max_distance_m: float
                           ) -> tuple[float, float]:
        """Rectified disparities of the working range, as ``measure`` searches them."""
        g = self.rectification.geometry
        lo, num = disparity_search_range(g.focal_px, g.baseline_m, min_distance_m,
                                         max_distance_m, doffs_px=g.doffs_px,
                                         centre_shift_m=g.centre_shift_m)
        return float(lo), float(lo + num - 1)


def _pixels(values, name: str, size_wh: tuple[int, int], *, allow_nan_rows: bool = False
            ) -> np.ndarray:
    """An (N, 2) array of raw pixels inside the image (checked), NaN rows where allowed."""
    try:
        uv = np.asarray(values, np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected {name} as numbers (u, v), got {values!r}") from exc
    if uv.ndim == 1 and uv.size == 2:
        uv = uv.reshape(1, 2)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise InputError(f"expected {name} of shape (N, 2), got {uv.shape}")
    w, h = size_wh
    for i, (u, v) in enumerate(uv):
        # Which point, for people: "point 1 of 2" (a length's from end) rather than a row.
        which = f" (point {i + 1} of {len(uv)})" if len(uv) > 1 else ""
        if allow_nan_rows and math.isnan(u) and math.isnan(v):
            continue
        if not (math.isfinite(u) and math.isfinite(v)):
            raise InputError(f"expected finite pixel coordinates in {name}{which}, got "
                             f"({u}, {v})")
        if not (-0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
            raise InputError(f"expected {name}{which} inside the {w}x{h} image, got "
                             f"({u:g}, {v:g}): pixels of the raw image, u to the right, v down")
    return uv


def _image(image, name: str, size_wh: tuple[int, int]) -> np.ndarray:
    img = np.asarray(image)
    w, h = size_wh
    if img.dtype != np.uint8 or img.ndim not in (2, 3) or img.shape[:2] != (h, w):
        raise InputError(f"expected the {name} image as {w}x{h} uint8 (the calibrated size), got "
                         f"shape {img.shape} {img.dtype}")
    return img


def measure_points(left, right, calibration: StereoCalibration, left_uv, *, right_uv=None,
                   min_distance_m: float = 0.3, max_distance_m: float = 10.0,
                   click_noise_px: float = 0.5, rules: AcceptanceRules = AcceptanceRules(),
                   patch_px: int = DEFAULT_PATCH_PX, prepared: StereoPoints | None = None
                   ) -> list[PointMeasurement]:
    """3D points of left-image pixels: their right pixels found (or given) and triangulated.

    Parameters
    ----------
    left, right : ndarray
        Raw BGR (H, W, 3) or grey (H, W) uint8 images, as :func:`uwrange.io.images.read_image`
        reads them, of the calibrated size.
    calibration : StereoCalibration
        :func:`uwrange.calib.file.read_calibration`; any model.
    left_uv : array-like, shape (N, 2)
        Raw left pixels.
    right_uv : array-like, shape (N, 2), optional
        Their raw right pixels; rows of NaN (or None for all) are found by matching.
    min_distance_m, max_distance_m : float, optional
        The working range: the disparities searched.
    click_noise_px : float, optional
        One sigma, per coordinate, of a clicked pixel (raw px): the left points and the
        given right points.
    rules : AcceptanceRules, optional
    patch_px : int, optional
        Side of the correlation patch (odd).
    prepared : StereoPoints, optional
        The calibration's tables, built once for many calls (must hold ``calibration``).

    Returns
    -------
    list of PointMeasurement
        In the order of ``left_uv``.

    Raises
    ------
    InputError
        Images not of the calibrated size or not uint8; a pixel outside the image or not
        finite; ``right_uv`` of another shape; a working range or click noise that is not
        positive; a ``prepared`` of another calibration.
    """
    return _measure(left, right, calibration, left_uv, right_uv, min_distance_m, max_distance_m,
                    click_noise_px, rules, patch_px, prepared)[0]


def _measure(left, right, calibration, left_uv, right_uv, min_distance_m, max_distance_m,
             click_noise_px, rules, patch_px, prepared):
    """:func:`measure_points` and each point's :class:`PointPrecision` (None if none)."""
    prep = _prepared(calibration, prepared)
    size = calibration.image_size
    # Grey once for all the points (the finder samples float32 grey images).
    left = to_gray(_image(left, "left", size)).astype(np.float32)
    right = to_gray(_image(right, "right", size)).astype(np.float32)
    lp_raw = _pixels(left_uv, "left_uv", size)
    n = lp_raw.shape[0]
    if right_uv is None:
        rp_given = np.full((n, 2), np.nan)
    else:
        rp_given = _pixels(right_uv, "right_uv", size, allow_nan_rows=True)
        if rp_given.shape[0] != n:
            raise InputError(f"expected as many right points as left points ({n}), got "
                             f"{rp_given.shape[0]}")
    if not (math.isfinite(click_noise_px) and click_noise_px >= 0):
        raise InputError(f"expected click_noise_px finite and >= 0, got {click_noise_px}")
    d_range = prep.disparity_range_px(min_distance_m, max_distance_m)
    tri = prep.triangulator
    rect = prep.rectification
    sign = -1.0 if rect.right_is_left else 1.0
    lp = tri.rectify(lp_raw, "left")
    given = np.isfinite(rp_given[:, 0])
    rp = np.full((n, 2), np.nan)
    if given.any():
        rp[given] = tri.rectify(rp_given[given], "right")
        # Rectified rows per raw row at each given point: the residual is reported in raw
        # right-image pixels (rectified ones are n_w times smaller for the refractive models).
        step = np.array([0.0, 0.5])
        rows_per_px = (tri.rectify(rp_given[given] + step, "right")[:, 1]
                       - tri.rectify(rp_given[given] - step, "right")[:, 1])
        epipolar = np.full(n, np.nan)
        epipolar[given] = (rp[given, 1] - lp[given, 1]) / rows_per_px
    matches = [None] * n
    match_cov = np.zeros((n, 2, 2))
    for i in np.nonzero(~given)[0]:
        m = find_right_point(left, right, rect, tuple(lp[i]), d_range, patch_px=patch_px,
                             min_texture_dn=rules.min_texture_dn, sign=sign)
        matches[i] = m
        if m.found:
            rp[i] = m.right_rect_uv
            match_cov[i] = np.asarray(m.cov_px2)
    rp_raw = rp_given.copy()
    found_ok = np.array([m is not None and m.found for m in matches])
    match_sigma = np.full(n, np.nan)
    if found_ok.any():
        rp_raw[found_ok] = unrectify_points(rp[found_ok], calibration, "right")
        # The match's sigma along the row in raw right-image px: the rule's unit for every
        # model (a refractive file's rectified pixels are not the raw image's).
        half = np.array([0.5, 0.0])
        raw_per_rect = np.linalg.norm(
            unrectify_points(rp[found_ok] + half, calibration, "right")
            - unrectify_points(rp[found_ok] - half, calibration, "right"), axis=1)
        match_sigma[found_ok] = np.sqrt(match_cov[found_ok, 0, 0]) * raw_per_rect
    ok = np.isfinite(rp[:, 0])
    xyz = np.full((n, 3), np.nan)
    miss = np.full(n, np.nan)
    if ok.any():
        xyz[ok], miss[ok] = tri.from_rectified(lp[ok], rp[ok])
    prec = [None] * n
    okp = ok & np.isfinite(xyz[:, 2])
    if okp.any():
        for i, p in zip(np.nonzero(okp)[0],
                        point_precision(tri, lp_raw[okp], lp[okp], rp_raw[okp], rp[okp],
                                        xyz[okp], ~given[okp], match_cov[okp], click_noise_px)):
            prec[i] = p
    basis = (UNCERTAINTY_FROM_COVARIANCE if has_covariance(calibration)
             else UNCERTAINTY_FROM_ERROR_MODEL)
    out = []
    for i in range(n):
        m = matches[i]
        cov = prec[i].cov_m2 if prec[i] is not None else np.full((3, 3), np.nan)
        lam = np.linalg.eigvalsh(cov)[-1] if np.all(np.isfinite(cov)) else float("nan")
        rng = float(np.linalg.norm(xyz[i]))
        epi = None if m is not None else float(epipolar[i])
        reasons = point_reasons(
            range_m=rng, miss_m=float(miss[i]),
            match_score=None if m is None else m.score,
            ambiguity=None if m is None else m.ambiguity,
            lr_error_px=None if m is None else m.lr_error_px,
            epipolar_residual_px=epi, no_match=None if m is None else m.reason, rules=rules,
            match_sigma_px=None if m is None or not m.found else float(match_sigma[i]))
        out.append(PointMeasurement(
            left_uv=tuple(float(x) for x in lp_raw[i]),
            right_uv=tuple(float(x) for x in rp_raw[i]), right_found=m is not None,
            xyz_m=tuple(float(x) for x in xyz[i]), depth_m=float(xyz[i, 2]), range_m=rng,
            miss_m=float(miss[i]), match_score=None if m is None else float(m.score),
            ambiguity=None if m is None else float(m.ambiguity),
            lr_error_px=None if m is None else float(m.lr_error_px),
            match_sigma_px=None if m is None else float(match_sigma[i]),
            epipolar_residual_px=epi,
            xyz_cov_m2=tuple(tuple(float(x) for x in row) for row in cov),
            uncertainty_m=half_width_m(float(np.sqrt(lam))) if lam >= 0 else float("nan"),
            uncertainty_basis=basis, checks=Checks.of(reasons),
            calibrated_depths=depth_position(float(xyz[i, 2]), calibration.board_depth_m)))
    return out, prec


def measure_length(left, right, calibration: StereoCalibration, from_uv, to_uv, *,
                   from_right_uv=None, to_right_uv=None, min_distance_m: float = 0.3,
                   max_distance_m: float = 10.0, click_noise_px: float = 0.5,
                   rules: AcceptanceRules = AcceptanceRules(), label: str | None = None,
                   patch_px: int = DEFAULT_PATCH_PX, prepared: StereoPoints | None = None
                   ) -> LengthMeasurement:
    """The length between two left-image points, with its 95 % interval and the rules.

    Parameters
    ----------
    left, right, calibration
        As :func:`measure_points`.
    from_uv, to_uv : tuple of float
        The two ends, raw left pixels.
    from_right_uv, to_right_uv : tuple of float, optional
        Their raw right pixels; found when not given.
    min_distance_m, max_distance_m, click_noise_px, rules, patch_px, prepared
        As :func:`measure_points`; the precision ratio and direction rules act here.
    label : str, optional
        Carried into the result.

    Returns
    -------
    LengthMeasurement
        ``length_m`` NaN when an end has no match (and ``checks`` says why).

    Raises
    ------
    InputError
        As :func:`measure_points`.
    """
    def given(v):
        return (math.nan, math.nan) if v is None else v

    (p0, p1), (q0, q1) = _measure(
        left, right, calibration, [from_uv, to_uv], [given(from_right_uv), given(to_right_uv)],
        min_distance_m, max_distance_m, click_noise_px, rules, patch_px, prepared)
    x0, x1 = np.asarray(p0.xyz_m), np.asarray(p1.xyz_m)
    diff = x1 - x0
    length = float(np.linalg.norm(diff))
    if q0 is not None and q1 is not None and length > 0:
        sigma = length_sigma_m(q0, q1, x0, x1, np.asarray(calibration.parameter_covariance))
        direction = math.degrees(math.asin(min(1.0, abs(float(diff[2])) / length)))
    else:
        sigma = direction = math.nan
    if not math.isfinite(length):
        length = math.nan
    u95 = half_width_m(sigma)
    reasons = length_reasons(length_m=length, length_uncertainty_m=u95, direction_deg=direction,
                             end_reasons=(p0.checks.reasons, p1.checks.reasons), rules=rules)
    return LengthMeasurement(ends=(p0, p1), length_m=length, length_uncertainty_m=u95,
                             uncertainty_confidence=0.95, direction_deg=direction,
                             checks=Checks.of(reasons), label=label,
                             uncertainty_basis=p0.uncertainty_basis)


def _prepared(calibration: StereoCalibration, prepared: StereoPoints | None) -> StereoPoints:
    if prepared is None:
        return StereoPoints(calibration)
    if prepared.calibration is not calibration:
        raise InputError("expected prepared= built from the same calibration, got another one")
    return prepared
