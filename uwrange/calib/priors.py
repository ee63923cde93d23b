"""Priors of the refractive bundle adjustment: what the housing's datasheet and an air
calibration say, with their tolerances.

A prior ``x ~ N(mu, sd^2)`` enters the adjustment as one weighted residual
``r = s_px (x - mu) / sd``, where ``s_px`` is the corners' noise (px): at the solution the
prior then weighs as one observation of ``x`` with standard deviation ``sd``, and the
covariance ``(J_d^T J_d / s^2 + diag(1/sd^2))^-1`` (``J_d`` the corners' Jacobian, ``s^2`` their
residual variance) carries the prior's width into every stated standard deviation
(B. Triggs et al., "Bundle adjustment: a modern synthesis", 2000, §4.2).

A quantity whose standard deviation after the adjustment is nearly its prior's
(:data:`UNDETERMINED_RATIO`) was not determined by the views: it is held at its prior, and
the report says so.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from uwrange.errors import InputError

__all__ = ["Prior", "HousingPriors", "parse_prior", "DEFAULT_LENS_SD", "UNDETERMINED_RATIO"]

#: Posterior sd / prior sd above which a parameter counts as set by its prior, not the views.
UNDETERMINED_RATIO = 0.7

#: Stated tolerance of an air calibration's lens parameters when the file carries none:
#: about three times what a Zhang calibration of 20-40 views holds (fx 0.07 %, a few 0.001
#: in k3; docs/refractive-calibration.md), so that the water views can move the lens where
#: the air views did not reach (the image corners).
DEFAULT_LENS_SD = {"fx": 2.0, "fy": 2.0, "cx": 2.0, "cy": 2.0, "k1": 0.005, "k2": 0.02,
                   "p1": 0.0005, "p2": 0.0005, "k3": 0.02}


@dataclass(frozen=True)
class Prior:
    """A value and its standard deviation; ``sd`` None: held fixed at ``value``."""

    value: float
    sd: float | None = None

    @property
    def fixed(self) -> bool:
        return self.sd is None


@dataclass(frozen=True)
class HousingPriors:
    """The housing's datasheet: port distance (m), glass thickness (m) and glass index.

    Each is a :class:`Prior` (fixed when its ``sd`` is None) or None (estimated freely:
    the glass index is then fixed at the adjustment's ``glass_index``).
    """

    port_distance: Prior | None = None
    glass_thickness: Prior | None = None
    glass_index: Prior | None = None


_PM = re.compile(r"^(.*?)\s*(?:\+-|\+/-|±)\s*(.*)$")


def parse_prior(text: str, parse_value, parse_sd=None) -> Prior:
    """``"10mm+-3mm"`` (also ``+/-``, ``±``) or ``"10mm"`` into a :class:`Prior`.

    Parameters
    ----------
    text : str
    parse_value : callable
        Converts one part (``"10mm"``) into a number, raising :class:`InputError`.
    parse_sd : callable, optional
        Converts the tolerance (default ``parse_value``): a tolerance need not lie in the
        value's range.

    Raises
    ------
    InputError
        A part does not parse, or the tolerance is not positive.
    """
    match = _PM.match(str(text).strip())
    if match is None:
        return Prior(float(parse_value(str(text).strip())))
    value = parse_value(match.group(1))
    sd = (parse_value if parse_sd is None else parse_sd)(match.group(2))
    if not sd > 0:
        raise InputError(f"expected a positive tolerance after +-, got {text!r}")
    return Prior(float(value), float(sd))
