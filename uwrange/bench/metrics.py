"""Stereo accuracy metrics: disparity errors (EPE, D1-all, bad-N) and depth errors.

Every metric is computed on the *valid* pixels only: the truth is finite and positive, the
estimate is finite (and, for depth, positive), and the pixel is inside the optional ``mask``.
The number of valid pixels and the estimate's density (valid / truth-valid) are returned with
the numbers, so a sparse estimate cannot hide behind a small error. Definitions, formulas and
references are in ``docs/metrics.md``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from uwrange.errors import InputError

__all__ = [
    "DisparityMetrics",
    "DepthMetrics",
    "valid_pixels",
    "bad_pixel_fraction",
    "disparity_metrics",
    "depth_metrics",
]


@dataclass(frozen=True)
class DisparityMetrics:
    """Disparity errors of an estimate against the truth, on the valid pixels.

    Attributes
    ----------
    n_valid : int
        Pixels where the truth and the estimate are both valid (and inside the mask).
    n_truth : int
        Pixels where the truth is valid (and inside the mask).
    density : float
        ``n_valid / n_truth``, in [0, 1]; NaN when ``n_truth`` is 0.
    epe_px : float
        End-point error: mean absolute disparity error, pixels.
    median_abs_error_px : float
        Median absolute disparity error, pixels.
    rmse_px : float
        Root-mean-square disparity error, pixels.
    d1_all : float
        KITTI 2015 D1: fraction (in [0, 1]) of pixels with error > 3 px **and** > 5 % of the
        true disparity.
    bad_1px, bad_2px, bad_3px : float
        Middlebury bad-N: fraction (in [0, 1]) of pixels with absolute error > N px.
    """

    n_valid: int
    n_truth: int
    density: float
    epe_px: float
    median_abs_error_px: float
    rmse_px: float
    d1_all: float
    bad_1px: float
    bad_2px: float
    bad_3px: float

    def as_dict(self) -> dict[str, float | int]:
        """Return the metrics as a plain ``dict`` (field name -> value)."""
        return asdict(self)


@dataclass(frozen=True)
class DepthMetrics:
    """Depth errors of an estimate against the truth, on the valid pixels.

    Attributes
    ----------
    n_valid : int
        Pixels where the truth and the estimate are both valid (and inside the mask).
    n_truth : int
        Pixels where the truth is valid (and inside the mask).
    density : float
        ``n_valid / n_truth``, in [0, 1]; NaN when ``n_truth`` is 0.
    mae_m : float
        Mean absolute depth error, metres.
    rmse_m : float
        Root-mean-square depth error, metres.
    imae_per_km : float
        Mean absolute error of inverse depth, 1/km (KITTI depth benchmark).
    irmse_per_km : float
        Root-mean-square error of inverse depth, 1/km.
    silog : float
        Scale-invariant logarithmic error x 100 (KITTI definition).
    abs_rel : float
        Mean relative error ``|Z_est - Z_true| / Z_true`` (a fraction, not percent).
    """

    n_valid: int
    n_truth: int
    density: float
    mae_m: float
    rmse_m: float
    imae_per_km: float
    irmse_per_km: float
    silog: float
    abs_rel: float

    def as_dict(self) -> dict[str, float | int]:
        """Return the metrics as a plain ``dict`` (field name -> value)."""
        return asdict(self)


def _as_float_map(values: np.ndarray, name: str) -> np.ndarray:
    """Return ``values`` as a 2-D float64 array or raise :class:`InputError`."""
    array = np.asarray(values)
    if array.ndim != 2:
        raise InputError(f"expected {name} as a (H, W) array, got shape {array.shape}")
    if not np.issubdtype(array.dtype, np.number) or np.issubdtype(array.dtype, np.complexfloating):
        raise InputError(f"expected {name} of a real numeric dtype, got {array.dtype}")
    return array.astype(np.float64, copy=False)


def _truth_mask(truth: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """Pixels where the truth is finite and positive and the optional mask is set."""
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(truth) & (truth > 0)
    if mask is not None:
        region = np.asarray(mask)
        if region.shape != truth.shape:
            raise InputError(
                f"expected mask of the truth's shape {truth.shape}, got {region.shape}"
            )
        ok &= region.astype(bool)
    return ok


def valid_pixels(
    estimate: np.ndarray,
    truth: np.ndarray,
    *,
    mask: np.ndarray | None = None,
    positive_estimate: bool = False,
) -> np.ndarray:
    """Return the boolean map of pixels on which the metrics are evaluated.

    Parameters
    ----------
    estimate, truth : ndarray, shape (H, W)
        Estimated and true disparity (px) or depth (m); NaN or inf marks invalid.
    mask : ndarray of bool or int, shape (H, W), optional
        Region to evaluate (e.g. inside the target); non-zero = inside.
    positive_estimate : bool, optional
        Also require ``estimate > 0`` (needed for inverse and logarithmic depth errors).

    Returns
    -------
    ndarray of bool, shape (H, W)
        True where the truth is finite and > 0, the estimate is finite (and > 0 when
        ``positive_estimate``) and the mask is set.

    Raises
    ------
    InputError
        If the arrays are not 2-D, not numeric, or their shapes differ.
    """
    est = _as_float_map(estimate, "estimate")
    gt = _as_float_map(truth, "truth")
    if est.shape != gt.shape:
        raise InputError(f"expected estimate of the truth's shape {gt.shape}, got {est.shape}")
    ok = _truth_mask(gt, mask) & np.isfinite(est)
    if positive_estimate:
        with np.errstate(invalid="ignore"):
            ok &= est > 0
    return ok


def _density(n_valid: int, n_truth: int) -> float:
    return float(n_valid / n_truth) if n_truth else float("nan")


def bad_pixel_fraction(
    estimate_px: np.ndarray,
    truth_px: np.ndarray,
    threshold_px: float,
    *,
    mask: np.ndarray | None = None,
) -> float:
    """Return the fraction of valid pixels whose absolute disparity error exceeds a threshold.

    Parameters
    ----------
    estimate_px, truth_px : ndarray, shape (H, W)
        Estimated and true disparity, pixels; NaN/inf (and truth <= 0) is invalid.
    threshold_px : float
        The N of bad-N, pixels (e.g. 0.5, 1, 2, 4); must be >= 0.
    mask : ndarray, shape (H, W), optional
        Region to evaluate; non-zero = inside.

    Returns
    -------
    float
        Fraction in [0, 1]; NaN when no pixel is valid.

    Raises
    ------
    InputError
        If the threshold is negative or not finite, or the arrays are malformed.

    Notes
    -----
    ``bad-N = |{i : |d_i - d*_i| > N}| / n`` over the ``n`` valid pixels, with ``d`` the
    estimate and ``d*`` the truth (Scharstein & Szeliski, IJCV 2002; Middlebury v3).
    """
    if not np.isfinite(threshold_px) or threshold_px < 0:
        raise InputError(f"expected threshold_px >= 0, got {threshold_px}")
    ok = valid_pixels(estimate_px, truth_px, mask=mask)
    if not ok.any():
        return float("nan")
    err = np.abs(np.asarray(estimate_px, np.float64)[ok] - np.asarray(truth_px, np.float64)[ok])
    return float(np.mean(err > threshold_px))


def disparity_metrics(
    estimate_px: np.ndarray,
    truth_px: np.ndarray,
    *,
    mask: np.ndarray | None = None,
) -> DisparityMetrics:
    """Compare an estimated disparity map with the truth.

    Parameters
    ----------
    estimate_px : ndarray, shape (H, W)
        Estimated disparity, float pixels, NaN = invalid.
    truth_px : ndarray, shape (H, W)
        True disparity, pixels; NaN, inf or <= 0 = unknown.
    mask : ndarray of bool or int, shape (H, W), optional
        Region to evaluate (e.g. the target, or non-occluded pixels); non-zero = inside.

    Returns
    -------
    DisparityMetrics
        All metrics NaN (and ``n_valid`` 0) when no pixel is valid.

    Raises
    ------
    InputError
        If the arrays are not 2-D numeric arrays of one shape, or the mask's shape differs.

    Notes
    -----
    With ``e_i = d_i - d*_i`` over the ``n`` valid pixels (``d`` estimate, ``d*`` truth):

    - EPE ``= (1/n) sum |e_i|``; RMSE ``= sqrt((1/n) sum e_i^2)``.
    - D1-all ``= |{i : |e_i| > 3 px and |e_i| > 0.05 d*_i}| / n`` (Menze & Geiger, CVPR 2015,
      KITTI 2015 stereo benchmark).
    - bad-N ``= |{i : |e_i| > N px}| / n`` (Scharstein & Szeliski, IJCV 2002).

    KITTI scores D1 on *all* truth pixels after filling the estimate's holes; here holes are
    excluded and reported through ``density`` instead.
    """
    est = _as_float_map(estimate_px, "estimate_px")
    gt = _as_float_map(truth_px, "truth_px")
    ok = valid_pixels(est, gt, mask=mask)
    n_truth = int(np.count_nonzero(_truth_mask(gt, mask)))
    n_valid = int(np.count_nonzero(ok))
    if n_valid == 0:
        nan = float("nan")
        return DisparityMetrics(0, n_truth, _density(0, n_truth), nan, nan, nan, nan, nan, nan, nan)
    err = est[ok] - gt[ok]
    abs_err = np.abs(err)
    d1 = (abs_err > 3.0) & (abs_err > 0.05 * gt[ok])
    return DisparityMetrics(
        n_valid=n_valid,
        n_truth=n_truth,
        density=_density(n_valid, n_truth),
        epe_px=float(abs_err.mean()),
        median_abs_error_px=float(np.median(abs_err)),
        rmse_px=float(np.sqrt(np.mean(err**2))),
        d1_all=float(d1.mean()),
        bad_1px=float(np.mean(abs_err > 1.0)),
        bad_2px=float(np.mean(abs_err > 2.0)),
        bad_3px=float(np.mean(abs_err > 3.0)),
    )


def depth_metrics(
    estimate_m: np.ndarray,
    truth_m: np.ndarray,
    *,
    mask: np.ndarray | None = None,
) -> DepthMetrics:
    """Compare an estimated depth map with the truth.

    Parameters
    ----------
    estimate_m : ndarray, shape (H, W)
        Estimated depth Z, metres; NaN, inf or <= 0 = invalid.
    truth_m : ndarray, shape (H, W)
        True depth Z, metres; NaN, inf or <= 0 = unknown.
    mask : ndarray of bool or int, shape (H, W), optional
        Region to evaluate (e.g. inside the target); non-zero = inside.

    Returns
    -------
    DepthMetrics
        All metrics NaN (and ``n_valid`` 0) when no pixel is valid.

    Raises
    ------
    InputError
        If the arrays are not 2-D numeric arrays of one shape, or the mask's shape differs.

    Notes
    -----
    With ``Z`` the estimate and ``Z*`` the truth (metres) over the ``n`` valid pixels:

    - MAE ``= (1/n) sum |Z - Z*|``, RMSE ``= sqrt((1/n) sum (Z - Z*)^2)``, metres.
    - iMAE, iRMSE: the same on inverse depth ``1000 / Z`` in 1/km (Uhrig et al., 3DV 2017,
      KITTI depth completion/prediction benchmark).
    - SILog ``= 100 sqrt((1/n) sum g_i^2 - ((1/n) sum g_i)^2)`` with
      ``g_i = ln Z_i - ln Z*_i`` (Eigen, Puhrsch & Fergus, NeurIPS 2014, scale-invariant
      error with lambda = 1, as the square root x 100 used by the KITTI depth benchmark).
    - AbsRel ``= (1/n) sum |Z - Z*| / Z*``.
    """
    est = _as_float_map(estimate_m, "estimate_m")
    gt = _as_float_map(truth_m, "truth_m")
    ok = valid_pixels(est, gt, mask=mask, positive_estimate=True)
    n_truth = int(np.count_nonzero(_truth_mask(gt, mask)))
    n_valid = int(np.count_nonzero(ok))
    if n_valid == 0:
        nan = float("nan")
        return DepthMetrics(0, n_truth, _density(0, n_truth), nan, nan, nan, nan, nan, nan)
    z, z_true = est[ok], gt[ok]
    err = z - z_true
    inv_err_per_km = 1000.0 / z - 1000.0 / z_true
    log_diff = np.log(z) - np.log(z_true)
    # max(., 0) guards the square root against a -1e-17 from cancellation when g is constant.
    silog_var = max(float(np.mean(log_diff**2) - np.mean(log_diff) ** 2), 0.0)
    return DepthMetrics(
        n_valid=n_valid,
        n_truth=n_truth,
        density=_density(n_valid, n_truth),
        mae_m=float(np.mean(np.abs(err))),
        rmse_m=float(np.sqrt(np.mean(err**2))),
        imae_per_km=float(np.mean(np.abs(inv_err_per_km))),
        irmse_per_km=float(np.sqrt(np.mean(inv_err_per_km**2))),
        silog=float(100.0 * np.sqrt(silog_var)),
        abs_rel=float(np.mean(np.abs(err) / z_true)),
    )
