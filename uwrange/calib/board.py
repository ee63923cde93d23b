"""Calibration board: spec parsing, chessboard corner detection and view quality checks.

The board is described by its **inner corners** (``cols x rows``, the points where four squares
meet; a board of 11 x 8 squares has 10 x 7 inner corners) and the square side in metres.
Corner arrays are ``(N, 2)`` float64 pixel coordinates ``(u, v)``, ``N = cols * rows``, in
OpenCV's row-major order (``cols`` corners per row).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.images import to_gray  # re-exported: the one grey conversion

__all__ = [
    "MAX_SQUARE_M",
    "BoardSpec",
    "Detection",
    "parse_corners",
    "parse_length",
    "to_gray",
    "detect_corners",
    "refine_corners_saddle",
    "CORNER_REFINEMENTS",
    "DEFAULT_CORNER_REFINE",
    "suggest_pattern_size",
    "align_corner_order",
    "sharpness",
    "board_area_fraction",
    "find_duplicate_views",
    "coverage",
    "Coverage",
]

#: Flags of ``cv2.findChessboardCornersSB``, the first detector tried.
SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
#: Flags of the classic ``cv2.findChessboardCorners`` fallback.
CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
#: ``cv2.cornerSubPix`` stopping criteria for the classic detector.
SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 50, 1e-3)

_LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}

#: What :func:`detect_corners` may do to the detector's corners: keep them, or refine each by
#: a saddle-point fit (:func:`refine_corners_saddle`).
CORNER_REFINEMENTS = ("none", "saddle")
#: The refinement used unless another is asked for: the saddle fit. It halves the corner error
#: on rendered and real boards and is unbiased on tilted ones, where the SB detector's corners
#: lean towards the larger squares; every route whose model fits its views reads closer to
#: the truth with it (docs/refractive-calibration.md, "The common lens error is the corner
#: detector's", and "Default again").
DEFAULT_CORNER_REFINE = "saddle"
#: Gaussian pre-blur of the saddle-point fit, px.
SADDLE_BLUR_PX = 1.5
#: Half-size of its window as a fraction of the corner spacing, px limits: the window stays
#: inside the four squares that meet at the corner.
SADDLE_WINDOW_FRACTION = 0.3
SADDLE_WINDOW_PX = (3, 8)
#: Smallest saddle curvature ``sqrt(-det H)`` accepted, grey levels per px^2: far below a
#: board corner's, far above a flat or noise-only patch's.
SADDLE_MIN_CURVATURE = 0.1


#: Largest accepted square side, m: a larger value is almost always millimetres given as metres
#: (``22`` for 22 mm). 1.0 itself is allowed for boards measured in squares (OpenCV's samples).
MAX_SQUARE_M = 1.0
#: Smallest square side, m: 0.1 mm (smaller boards cannot be printed or seen by a camera;
#: 1e-300 mm is a typo that would make every 3D point underflow to 0).
MIN_SQUARE_M = 1e-4


@dataclass(frozen=True)
class BoardSpec:
    """A planar chessboard (used by calibration and by the renderer of calibration sets).

    Parameters
    ----------
    cols, rows : int
        Inner corners per row and per column (not squares), each at least 2; default 10 x 7
        (the bundled board of 11 x 8 squares).
    square_m : float
        Side of one square in metres, in ``(0, MAX_SQUARE_M]``; default 0.022.

    Raises
    ------
    InputError
        If a corner count is not a whole number >= 2, or the square size is not a finite
        number in ``(0, MAX_SQUARE_M]`` m.
    """

    cols: int = 10
    rows: int = 7
    square_m: float = 0.022

    def __post_init__(self) -> None:
        for name in ("cols", "rows"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
                raise InputError(f"expected a whole number of inner corners for {name}, got "
                                 f"{value!r}")
            object.__setattr__(self, name, int(value))
        if self.cols < 2 or self.rows < 2:
            raise InputError(f"expected at least 2x2 inner corners, got {self.cols}x{self.rows}")
        size = self.square_m
        if (isinstance(size, bool) or not isinstance(size, (int, float, np.number))
                or not np.isfinite(size) or not MIN_SQUARE_M <= size <= MAX_SQUARE_M):
            raise InputError(f"expected a square size in [{MIN_SQUARE_M:g}, {MAX_SQUARE_M:g}] m "
                             f"(0.1 mm to {1000 * MAX_SQUARE_M:g} mm; e.g. 0.022 for 22 mm), got "
                             f"{size!r}")
        object.__setattr__(self, "square_m", float(size))

    @property
    def pattern_size(self) -> tuple[int, int]:
        """``(cols, rows)`` as OpenCV's ``patternSize``."""
        return (self.cols, self.rows)

    @property
    def n_corners(self) -> int:
        """Number of inner corners ``cols * rows``."""
        return self.cols * self.rows

    def object_points(self, dtype: type = np.float32) -> np.ndarray:
        """Board corners in the board frame (m), shape (N, 3), z = 0, row-major (x fastest).

        Corner ``(i, j)`` (column i, row j) is at ``(i * square_m, j * square_m, 0)``, computed
        in float64 and stored as ``dtype``: float32 for OpenCV's calibration functions,
        float64 for the renderer's exact truth.
        """
        grid = np.zeros((self.n_corners, 3), dtype)
        grid[:, :2] = np.mgrid[0:self.cols, 0:self.rows].T.reshape(-1, 2) * self.square_m
        return grid


@dataclass(frozen=True)
class Detection:
    """Result of corner detection in one image.

    Attributes
    ----------
    corners_px : ndarray, shape (N, 2), or None
        Sub-pixel corner positions, ``None`` when the board was not found.
    method : str
        ``"sb"`` (``findChessboardCornersSB``), ``"classic"`` (``findChessboardCorners`` +
        ``cornerSubPix``) or ``"none"``.
    """

    corners_px: np.ndarray | None
    method: str

    @property
    def found(self) -> bool:
        """True when the board was detected."""
        return self.corners_px is not None


def parse_corners(text: str) -> tuple[int, int]:
    """Parse ``"10x7"`` (inner corners, cols x rows) into ``(10, 7)``.

    Raises
    ------
    InputError
        If the text is not ``COLSxROWS`` with both at least 2.
    """
    match = re.fullmatch(r"\s*(\d+)\s*[xX*]\s*(\d+)\s*", str(text))
    if not match:
        raise InputError(f"expected inner corners as COLSxROWS (e.g. 10x7), got {text!r}")
    cols, rows = int(match.group(1)), int(match.group(2))
    if cols < 2 or rows < 2:
        raise InputError(f"expected at least 2x2 inner corners, got {text!r}")
    return cols, rows


def parse_length(text: str) -> float:
    """Parse a length with a unit (``"22mm"``, ``"2.2 cm"``, ``"0.022m"``) into metres.

    Raises
    ------
    InputError
        If the unit is missing or not one of mm, cm, m, or the value is not positive.
    """
    match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?\d+)?)\s*([a-zA-Z]*)\s*", str(text))
    if not match:
        raise InputError(f"expected a length such as 22mm, 2.2cm or 0.022m, got {text!r}")
    value, unit = float(match.group(1)), match.group(2).lower()
    if unit not in _LENGTH_UNITS_M:
        raise InputError(
            f"expected a length unit in mm, cm or m (e.g. 22mm), got {unit or 'no unit'!r} in {text!r}")
    if value <= 0:
        raise InputError(f"expected a positive length, got {text!r}")
    return value * _LENGTH_UNITS_M[unit]


def _classic(gray: np.ndarray, pattern_size: tuple[int, int], *, fast: bool = False
             ) -> np.ndarray | None:
    flags = CLASSIC_FLAGS | (cv2.CALIB_CB_FAST_CHECK if fast else 0)
    ok, corners = cv2.findChessboardCorners(gray, pattern_size, flags=flags)
    if not ok:
        return None
    # The window half-size follows the corner spacing so that it never spans two corners.
    pts = corners.reshape(-1, 2)
    spacing = float(np.min(np.linalg.norm(np.diff(pts[: pattern_size[0]], axis=0), axis=1)))
    half = int(np.clip(spacing / 3.0, 2, 11))
    refined = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), SUBPIX_CRITERIA)
    return refined.reshape(-1, 2).astype(np.float64)


def _corner_spacing_px(corners_px: np.ndarray, pattern_size: tuple[int, int]) -> np.ndarray:
    """Each corner's distance to its nearest grid neighbour, px, shape (N,)."""
    cols, rows = pattern_size
    grid = np.asarray(corners_px, np.float64).reshape(rows, cols, 2)
    along = np.linalg.norm(np.diff(grid, axis=1), axis=2)
    down = np.linalg.norm(np.diff(grid, axis=0), axis=2)
    near = np.full((rows, cols), np.inf)
    near[:, :-1] = np.minimum(near[:, :-1], along)
    near[:, 1:] = np.minimum(near[:, 1:], along)
    near[:-1, :] = np.minimum(near[:-1, :], down)
    near[1:, :] = np.minimum(near[1:, :], down)
    return near.ravel()


def refine_corners_saddle(image: np.ndarray, corners_px: np.ndarray,
                          pattern_size: tuple[int, int], *, blur_px: float = SADDLE_BLUR_PX,
                          iterations: int = 6) -> np.ndarray:
    """Refine chessboard corners to the saddle point of the blurred image around each.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        The image the corners were found in.
    corners_px : ndarray, shape (N, 2)
        Corners from a detector, ``N = cols * rows`` in row-major order, within about a
        pixel of the truth.
    pattern_size : tuple of int
        Inner corners ``(cols, rows)``.
    blur_px : float, optional
        Standard deviation of the Gaussian pre-blur, px.
    iterations : int, optional
        Most Newton steps per corner.

    Returns
    -------
    ndarray, shape (N, 2)
        Refined corners; a corner whose fit is not a clear saddle (``det H >= -0.01``, see
        :data:`SADDLE_MIN_CURVATURE`), or moves more than half its window, keeps its input
        position.

    Raises
    ------
    InputError
        If ``corners_px`` does not hold ``cols * rows`` points.

    Notes
    -----
    Near an X-junction the blurred image ``I`` is a saddle: with ``(x, y)`` pixel offsets
    from the current estimate, a weighted least-squares fit
    ``I ~ a x^2 + b x y + c y^2 + d x + e y + f`` (Gaussian weights of standard deviation
    ``h / 2`` over a ``(2h + 1)^2`` window, ``h`` = 0.3 of the corner spacing within 3-8 px)
    has its stationary point at ``-H^-1 (d, e)`` with ``H = [[2a, b], [b, 2c]]``, a saddle
    when ``det H < 0``; the estimate moves there and the fit is repeated. Two straight edges
    crossing at any angle are symmetric under a half turn about their crossing, and so is the
    blurred image, so the fit is unbiased under perspective, unlike ``findChessboardCornersSB``,
    whose corners move towards the larger squares of a tilted board (measured on rendered
    rigs: 0.01 px per px of the grid's second difference; docs/refractive-calibration.md).
    Reference: Lucchese & Mitra, "Using saddle points for subpixel feature detection in
    camera calibration targets", APCCAS 2002.
    """
    pts = np.asarray(corners_px, np.float64).reshape(-1, 2)
    cols, rows = pattern_size
    if pts.shape[0] != cols * rows:
        raise InputError(f"expected {cols * rows} corners for a {cols}x{rows} board, got "
                         f"{pts.shape[0]}")
    blurred = cv2.GaussianBlur(to_gray(image).astype(np.float32), (0, 0), float(blur_px))
    lo, hi = SADDLE_WINDOW_PX
    halves = np.clip(np.round(SADDLE_WINDOW_FRACTION * _corner_spacing_px(pts, pattern_size)),
                     lo, hi).astype(int)
    solvers: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    out = pts.copy()
    for k, (start, half) in enumerate(zip(pts, halves)):
        if half not in solvers:
            yy, xx = np.mgrid[-half:half + 1, -half:half + 1].astype(np.float64)
            x, y = xx.ravel(), yy.ravel()
            weight = np.exp(-(x * x + y * y) / (2.0 * (half / 2.0) ** 2))
            design = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], axis=1)
            solvers[half] = (np.linalg.pinv(design * weight[:, None]), weight)
        solve, weight = solvers[half]
        side = 2 * half + 1
        estimate = start.copy()
        for _ in range(iterations):
            patch = cv2.getRectSubPix(blurred, (side, side), (float(estimate[0]),
                                                              float(estimate[1])))
            a, b, c, d, e, _ = solve @ (patch.astype(np.float64).ravel() * weight)
            hessian = np.array([[2.0 * a, b], [b, 2.0 * c]])
            if -np.linalg.det(hessian) < SADDLE_MIN_CURVATURE ** 2:
                estimate = start
                break
            step = np.linalg.solve(hessian, -np.array([d, e]))
            estimate = estimate + step
            if np.linalg.norm(estimate - start) > half / 2.0:
                estimate = start
                break
            if np.linalg.norm(step) < 1e-3:
                break
        out[k] = estimate
    return out


def detect_corners(image: np.ndarray, pattern_size: tuple[int, int], *,
                   fallback: bool = True, refine: str = DEFAULT_CORNER_REFINE) -> Detection:
    """Find the inner chessboard corners in one image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        Gray or BGR image.
    pattern_size : tuple of int
        Inner corners ``(cols, rows)``.
    fallback : bool, optional
        Try the classic detector (+ ``cornerSubPix``) when the SB detector fails.
    refine : str, optional
        ``"none"`` keeps the detector's corners; ``"saddle"`` refines them by
        :func:`refine_corners_saddle` [:data:`DEFAULT_CORNER_REFINE`].

    Returns
    -------
    Detection
        Corners (N, 2) or None, and which detector found them.

    Raises
    ------
    InputError
        If ``refine`` is not one of :data:`CORNER_REFINEMENTS`.

    Notes
    -----
    ``cv2.findChessboardCornersSB`` (Duda & Frese, BMVC 2018) with NORMALIZE_IMAGE, EXHAUSTIVE
    and ACCURACY is tried first: it is more accurate and robust to blur and noise. The classic
    detector (Vezhnevets) with adaptive threshold is the fallback.
    """
    if refine not in CORNER_REFINEMENTS:
        raise InputError(f"expected a corner refinement in {', '.join(CORNER_REFINEMENTS)}, got "
                         f"{refine!r}")
    gray = to_gray(image)
    ok, corners = cv2.findChessboardCornersSB(gray, tuple(pattern_size), flags=SB_FLAGS)
    found, method = None, "none"
    if ok:
        found, method = corners.reshape(-1, 2).astype(np.float64), "sb"
    elif fallback:
        found = _classic(gray, tuple(pattern_size))
        method = "none" if found is None else "classic"
    if found is not None and refine == "saddle":
        found = refine_corners_saddle(gray, found, pattern_size)
    return Detection(found, method)


def suggest_pattern_size(images: list[np.ndarray], pattern_size: tuple[int, int]
                         ) -> tuple[int, int] | None:
    """Look for a board of a nearby size when the given size is never found.

    Tries, in order, the transposed size, one fewer corner in each direction (the common
    "counted squares, not inner corners" mistake), and one more or one fewer in either
    direction.

    Parameters
    ----------
    images : list of ndarray
        A few images (gray or BGR) that should show the board.
    pattern_size : tuple of int
        The size that was not found, ``(cols, rows)``.

    Returns
    -------
    tuple of int or None
        The first size ``(cols, rows)`` found in one of the images, or None.
    """
    cols, rows = pattern_size
    candidates = [(rows, cols), (cols - 1, rows - 1), (cols - 1, rows), (cols, rows - 1),
                  (cols + 1, rows), (cols, rows + 1), (cols + 1, rows + 1)]
    candidates = [c for c in dict.fromkeys(candidates) if min(c) >= 2 and c != (cols, rows)]
    grays = [to_gray(img) for img in images]
    for size in candidates:
        for gray in grays:
            if _classic(gray, size, fast=True) is not None:
                return size
            ok, _ = cv2.findChessboardCornersSB(gray, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
            if ok:
                return size
    return None


def align_corner_order(reference_px: np.ndarray, corners_px: np.ndarray) -> np.ndarray:
    """Reverse ``corners_px`` if its corner order runs opposite to ``reference_px``.

    For a board with an odd and an even corner count the detectors may start from either
    end of the board (a 180 degree ambiguity). Both images of a stereo pair must number the
    corners alike, or ``cv2.stereoCalibrate`` fails (tens of px RMS). The views of one pair
    are nearly parallel, so the first-to-last corner vectors of the two images point the same
    way unless the order is reversed.

    Parameters
    ----------
    reference_px, corners_px : ndarray, shape (N, 2)
        Corners of the same board in the two images of a pair.

    Returns
    -------
    ndarray, shape (N, 2)
        ``corners_px`` in the reference's order.
    """
    ref = np.asarray(reference_px, np.float64)
    pts = np.asarray(corners_px, np.float64)
    if float((ref[-1] - ref[0]) @ (pts[-1] - pts[0])) < 0:
        return pts[::-1].copy()
    return pts


def sharpness(image: np.ndarray, corners_px: np.ndarray | None = None) -> float:
    """Variance of the Laplacian (px^-2 grey levels^2), inside the board's bounding box if given.

    Notes
    -----
    Pech-Pacheco et al., "Diatom autofocusing in brightfield microscopy", ICPR 2000. Low values
    mean blur; compare views of one session rather than an absolute threshold.
    """
    gray = to_gray(image)
    if corners_px is not None:
        x0, y0 = np.floor(np.min(corners_px, axis=0)).astype(int)
        x1, y1 = np.ceil(np.max(corners_px, axis=0)).astype(int)
        h, w = gray.shape
        gray = gray[max(y0, 0):min(y1 + 1, h), max(x0, 0):min(x1 + 1, w)]
    return float(cv2.Laplacian(gray, cv2.CV_64F).var())


def board_area_fraction(corners_px: np.ndarray, image_size: tuple[int, int]) -> float:
    """Area of the convex hull of the corners divided by the image area ``w * h``."""
    hull = cv2.convexHull(np.asarray(corners_px, np.float32).reshape(-1, 1, 2))
    return float(cv2.contourArea(hull)) / float(image_size[0] * image_size[1])


def find_duplicate_views(corner_sets: list[np.ndarray], *, tol_px: float = 2.0
                         ) -> dict[int, int]:
    """Views whose corners all lie within ``tol_px`` (RMS) of an earlier view.

    Parameters
    ----------
    corner_sets : list of ndarray, shape (N, 2)
        Corners of each view (one camera).
    tol_px : float, optional
        RMS distance under which two views count as the same pose.

    Returns
    -------
    dict
        ``{duplicate_index: earlier_index}``.
    """
    dups: dict[int, int] = {}
    for i, ci in enumerate(corner_sets):
        for j in range(i):
            if j in dups:
                continue
            cj = corner_sets[j]
            d_fwd = np.sqrt(np.mean(np.sum((ci - cj) ** 2, axis=1)))
            d_rev = np.sqrt(np.mean(np.sum((ci - cj[::-1]) ** 2, axis=1)))
            if min(d_fwd, d_rev) < tol_px:
                dups[i] = j
                break
    return dups


@dataclass(frozen=True)
class Coverage:
    """How well the corners of all views cover one camera's image.

    Attributes
    ----------
    grid_fraction : float
        Fraction of the cells of a ``grid`` over the image that hold at least one corner.
    edge_fraction : float
        Same, over the outer ring of cells only (where lens distortion is largest).
    occupied : ndarray, shape (rows, cols), bool
        Occupied cells.
    """

    grid_fraction: float
    edge_fraction: float
    occupied: np.ndarray


def coverage(corner_sets: list[np.ndarray], image_size: tuple[int, int], *,
             grid: tuple[int, int] = (8, 6)) -> Coverage:
    """Coverage of the image ``(width, height)`` by corners, on a ``grid = (cols, rows)``."""
    w, h = image_size
    gc, gr = grid
    occ = np.zeros((gr, gc), bool)
    if corner_sets:
        pts = np.concatenate([np.asarray(c).reshape(-1, 2) for c in corner_sets])
        col = np.clip((pts[:, 0] / w * gc).astype(int), 0, gc - 1)
        row = np.clip((pts[:, 1] / h * gr).astype(int), 0, gr - 1)
        occ[row, col] = True
    edge = np.ones_like(occ)
    edge[1:-1, 1:-1] = False
    return Coverage(float(occ.mean()), float(occ[edge].mean()), occ)
