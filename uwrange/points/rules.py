"""Acceptance rules of a measured point or length, with the stereo-video field's defaults.

SeaGIS EventMeasure rule sets for fish lengths (and CheckEM, which applies them afterwards)
reject a length when the range is over 8 m, the rays' intersection "RMS" over 20 mm, the
precision over 10 % of the length or the length's direction over 45 degrees to the image
plane; VIAME's stereo measurement uses ``max_stereo_rms 20`` (mm) the same way. uwrange adds
the rules of its own matcher (the right point found, not clicked): ambiguity, score,
left-right consistency, texture; and for a clicked right point its distance from the
epipolar line. Each failed rule gives one sentence; a measurement is accepted when none fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

from uwrange.errors import InputError

__all__ = ["AcceptanceRules", "Checks", "point_reasons", "length_reasons"]


@dataclass(frozen=True, kw_only=True)
class AcceptanceRules:
    """Thresholds of :func:`point_reasons` and :func:`length_reasons`.

    Attributes
    ----------
    max_range_m : float
        Largest range of either end, m (EventMeasure's field rule: 8 m).
    max_miss_m : float
        Largest miss distance of the two rays of either end, m (EventMeasure RMS 20 mm).
    max_precision_ratio : float
        Largest ``length_uncertainty_m / length_m`` (10 %).
    max_direction_deg : float
        Largest angle of the length to the image plane, degrees (45; 0 = parallel).
    max_epipolar_px : float
        Largest vertical residual of a given (clicked) right point after rectification, px.
        2 px: with 0.5 px of click noise per coordinate in each image the residual has a
        standard deviation of 0.71 px, so 2 px rejects 0.5 % of right clicks that are right.
    max_ambiguity : float
        Largest runner-up / peak correlation of a found match (0.9): above it the texture
        repeats within the search range (a checkerboard, scales) and the peak may be the
        wrong one.
    min_match_score : float
        Smallest normalised correlation of a found match (0.6): below it the right patch
        does not look like the left one (occluded, specular, out of the field of view).
    max_lr_px : float
        Largest left-right inconsistency of a found match, px (1 px).
    max_match_sigma_px : float
        Largest one-sigma of a found match along the epipolar line, in raw right-image px
        (0.25 px): the fit's covariance, widened where its residual is correlated
        (:func:`uwrange.points.finder.find_right_point`). Above it the two views of the patch
        differ by more than a shift and a warp (a curved surface seen obliquely) and the
        match may be off by more than its interval says (docs/lengths-accuracy.md).
    min_texture_dn : float
        Smallest grey-level standard deviation of the left patch for a search (2 grey
        levels, a little above the sensor noise of the rendered scenes, 1.5).
    """

    max_range_m: float = 8.0
    max_miss_m: float = 0.020
    max_precision_ratio: float = 0.10
    max_direction_deg: float = 45.0
    max_epipolar_px: float = 2.0
    max_ambiguity: float = 0.9
    min_match_score: float = 0.6
    max_lr_px: float = 1.0
    max_match_sigma_px: float = 0.25
    min_texture_dn: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise InputError(f"expected {f.name} as a finite number >= 0, got {value!r}")
        if self.max_ambiguity > 1 or self.min_match_score > 1:
            raise InputError(f"expected max_ambiguity and min_match_score in [0, 1], got "
                             f"{self.max_ambiguity:g} and {self.min_match_score:g}")


@dataclass(frozen=True, kw_only=True)
class Checks:
    """The outcome of the rules.

    Attributes
    ----------
    accepted : bool
        True when no rule failed.
    reasons : tuple of str
        One sentence per failed rule; empty when accepted.
    """

    accepted: bool
    reasons: tuple[str, ...]

    @classmethod
    def of(cls, reasons) -> "Checks":
        reasons = tuple(reasons)
        return cls(accepted=not reasons, reasons=reasons)


def point_reasons(*, range_m: float, miss_m: float, match_score: float | None,
                  ambiguity: float | None, lr_error_px: float | None,
                  epipolar_residual_px: float | None, no_match: str | None,
                  rules: AcceptanceRules, match_sigma_px: float | None = None) -> list[str]:
    """The failed rules of one point, as sentences.

    Parameters
    ----------
    range_m, miss_m : float
        The point's range and its rays' miss distance (NaN when not triangulated).
    match_score, ambiguity, lr_error_px, match_sigma_px : float or None
        Of a found right point (None for a given one).
    epipolar_residual_px : float or None
        Of a given right point (None for a found one).
    no_match : str or None
        Why no right point was found (then nothing else is checked).
    rules : AcceptanceRules

    Returns
    -------
    list of str
    """
    if no_match:
        return [f"no right-image match: {no_match}"]
    out = []
    if epipolar_residual_px is not None and abs(epipolar_residual_px) > rules.max_epipolar_px:
        out.append(f"the given right point is {epipolar_residual_px:+.2f} px off the epipolar "
                   f"line (more than {rules.max_epipolar_px:g} px): it is not the same point, "
                   "or the calibration does not fit")
    if ambiguity is not None and ambiguity > rules.max_ambiguity:
        out.append(f"ambiguous match: a second correlation peak reaches {ambiguity:.2f} of the "
                   f"best (more than {rules.max_ambiguity:g}; repeated texture along the "
                   "epipolar line); give the right point")
    if match_score is not None and match_score < rules.min_match_score:
        out.append(f"weak match: correlation {match_score:.2f} (less than "
                   f"{rules.min_match_score:g}; occluded or changed in the right image)")
    if lr_error_px is not None and not (lr_error_px <= rules.max_lr_px):
        out.append(f"left-right check failed: the right patch matches back {lr_error_px:.1f} px "
                   f"from the left point (more than {rules.max_lr_px:g} px)")
    if match_sigma_px is not None and match_sigma_px > rules.max_match_sigma_px:
        out.append(f"poorly conditioned match: its one-sigma along the epipolar line is "
                   f"{match_sigma_px:.2f} px (more than {rules.max_match_sigma_px:g} px; the "
                   "two views of the patch differ, e.g. a curved surface seen obliquely); "
                   "give the right point")
    if not math.isfinite(range_m):
        out.append("the two rays do not meet in front of the cameras")
        return out
    if range_m > rules.max_range_m:
        out.append(f"range {range_m:.2f} m is over {rules.max_range_m:g} m")
    if miss_m > rules.max_miss_m:
        out.append(f"the rays miss each other by {1000 * miss_m:.1f} mm (more than "
                   f"{1000 * rules.max_miss_m:g} mm)")
    return out


def length_reasons(*, length_m: float, length_uncertainty_m: float, direction_deg: float,
                   end_reasons: tuple[tuple[str, ...], tuple[str, ...]],
                   rules: AcceptanceRules) -> list[str]:
    """The failed rules of a length: its ends' (named "from" and "to") and its own."""
    out = [f"{name} end: {r}" for name, reasons in zip(("from", "to"), end_reasons)
           for r in reasons]
    if not math.isfinite(length_m):
        return out or ["the length could not be triangulated"]
    ratio = length_uncertainty_m / length_m if length_m > 0 else math.inf
    if not (ratio <= rules.max_precision_ratio):
        out.append(f"precision {100 * ratio:.1f} % of the length is over "
                   f"{100 * rules.max_precision_ratio:g} %")
    if direction_deg > rules.max_direction_deg:
        out.append(f"the length points {direction_deg:.0f} degrees out of the image plane "
                   f"(more than {rules.max_direction_deg:g})")
    return out
