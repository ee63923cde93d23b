"""ChArUco boards: spec, detection of partial views, stereo views, and the print to scale.

A ChArUco board is a chessboard of ``squares_x x squares_y`` squares with an ArUco marker in
every white square (OpenCV contrib's ``aruco``; Garrido-Jurado et al., Pattern Recognition
47(6), 2014). Each inner corner has an id (row-major, x fastest), so a view that shows only a
part of the board still says which corners it shows: views with the board cut by the image
border, or partly hidden, are used. The board's inner corners are those of a
:class:`~uwrange.calib.board.BoardSpec` of ``(squares_x - 1) x (squares_y - 1)`` corners:
corner id ``k`` is its corner ``k``, at ``(k mod cols, k div cols) * square_m``, so the
calibration, pruning, report and coverage take ChArUco views as they take chessboard ones
(:class:`~uwrange.calib.zhang.StereoViews` with ``ids``).
"""

from __future__ import annotations

import os
import re
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.calib.board import BoardSpec, parse_corners, parse_length, sharpness, to_gray
from uwrange.errors import BoardNotFoundError, InputError
from uwrange.io.atomic import atomic_path

__all__ = ["CharucoSpec", "parse_board", "detect_charuco", "MIN_CORNERS", "common_corners",
           "detect_charuco_views", "board_image", "write_board_png"]

#: Fewest common corners (both images, not collinear) for a view to be used.
MIN_CORNERS = 6
_DICTIONARIES = {name: getattr(cv2.aruco, name) for name in dir(cv2.aruco)
                 if re.fullmatch(r"DICT_(\dX\d_\d+|ARUCO_ORIGINAL|APRILTAG_\w+)", name)}


@dataclass(frozen=True)
class CharucoSpec(BoardSpec):
    """A ChArUco board; ``cols x rows`` are its inner corners (squares minus one).

    Parameters
    ----------
    cols, rows, square_m
        As :class:`~uwrange.calib.board.BoardSpec`.
    marker_m : float
        Side of the markers, m (smaller than ``square_m``).
    dictionary : str
        OpenCV's name of the ArUco dictionary, e.g. ``DICT_5X5_100``.

    Raises
    ------
    InputError
        A marker not smaller than the square, an unknown dictionary, or more markers than
        the dictionary holds.
    """

    marker_m: float = 0.016
    dictionary: str = "DICT_5X5_100"

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (0 < self.marker_m < self.square_m):
            raise InputError(f"expected a marker smaller than the square ({self.square_m * 1e3:g}"
                             f" mm), got {self.marker_m * 1e3:g} mm")
        if self.dictionary not in _DICTIONARIES:
            raise InputError(f"expected an ArUco dictionary such as DICT_5X5_100 or DICT_4X4_50, "
                             f"got {self.dictionary!r}")
        size = cv2.aruco.getPredefinedDictionary(_DICTIONARIES[self.dictionary]).bytesList.shape[0]
        if self.n_markers > size:
            raise InputError(f"expected at most {size} markers for {self.dictionary}, got a board"
                             f" of {self.squares[0]}x{self.squares[1]} squares with "
                             f"{self.n_markers}; use a larger dictionary (e.g. DICT_5X5_250)")

    @property
    def squares(self) -> tuple[int, int]:
        """``(squares_x, squares_y)``."""
        return (self.cols + 1, self.rows + 1)

    @property
    def n_markers(self) -> int:
        """Markers on the board (one per white square)."""
        sx, sy = self.squares
        return sx * sy // 2

    def cv2_board(self) -> "cv2.aruco.CharucoBoard":
        """OpenCV's board object."""
        dictionary = cv2.aruco.getPredefinedDictionary(_DICTIONARIES[self.dictionary])
        return cv2.aruco.CharucoBoard(self.squares, self.square_m, self.marker_m, dictionary)

    def describe(self) -> str:
        """``charuco:9x7,square=30mm,marker=22mm,dict=DICT_5X5_100``."""
        return (f"charuco:{self.squares[0]}x{self.squares[1]},square={self.square_m * 1e3:g}mm,"
                f"marker={self.marker_m * 1e3:g}mm,dict={self.dictionary}")


def parse_board(text: str) -> CharucoSpec:
    """Parse ``charuco:SQUARESxSQUARES,square=30mm,marker=22mm[,dict=DICT_5X5_100]``.

    The counts are **squares** (as printed and as OpenCV counts them), not inner corners.

    Raises
    ------
    InputError
        Another kind of board, a missing or unknown key, a bad count or length.
    """
    s = str(text).strip()
    if not s.lower().startswith("charuco:"):
        raise InputError(f"expected a board such as charuco:9x7,square=30mm,marker=22mm,"
                         f"dict=DICT_5X5_100, got {text!r}")
    parts = [p.strip() for p in s[len("charuco:"):].split(",") if p.strip()]
    if not parts:
        raise InputError(f"expected the squares as COLSxROWS after charuco:, got {text!r}")
    sx, sy = parse_corners(parts[0])
    keys = {}
    for part in parts[1:]:
        key, _, value = part.partition("=")
        if key.strip().lower() not in ("square", "marker", "dict") or not value:
            raise InputError(f"expected square=, marker= and dict= in the board spec, got "
                             f"{part!r} in {text!r}")
        keys[key.strip().lower()] = value.strip()
    for key in ("square", "marker"):
        if key not in keys:
            raise InputError(f"expected {key}=LENGTH (e.g. {key}=22mm) in the board spec, got "
                             f"{text!r}")
    return CharucoSpec(sx - 1, sy - 1, parse_length(keys["square"]),
                       marker_m=parse_length(keys["marker"]),
                       dictionary=keys.get("dict", "DICT_5X5_100").upper())


def detect_charuco(image: np.ndarray, spec: CharucoSpec, detector=None
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """Inner corners found in one image: ``(corners (N, 2) px, ids (N,))``, or None.

    Markers are detected, the board's pose interpolated from them and each chessboard corner
    between two found markers refined to sub-pixel (``cv2.aruco.CharucoDetector``).
    """
    detector = detector or cv2.aruco.CharucoDetector(spec.cv2_board())
    corners, ids, _, _ = detector.detectBoard(to_gray(image))
    if ids is None or len(ids) < 4:
        return None
    return corners.reshape(-1, 2).astype(np.float64), ids.reshape(-1).astype(np.int64)


def common_corners(spec: CharucoSpec, left: tuple[np.ndarray, np.ndarray] | None,
                   right: tuple[np.ndarray, np.ndarray] | None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | str:
    """The corners seen in both images ``(ids, left px, right px)``, or why the view is unusable.

    Raises nothing; returns a reason (str) for: the board in neither or one image, fewer than
    ``MIN_CORNERS`` common corners, or common corners on one line (no pose from them).
    """
    if left is None or right is None:
        return "board not found in " + ("either image" if left is None and right is None else
                                        "the left image" if left is None else "the right image")
    ids, il, ir = np.intersect1d(left[1], right[1], return_indices=True)
    if ids.size < MIN_CORNERS:
        return f"only {ids.size} ChArUco corners seen by both cameras (< {MIN_CORNERS})"
    if spec.cv2_board().checkCharucoCornersCollinear(ids.reshape(-1, 1).astype(np.int32)):
        return "the ChArUco corners seen by both cameras lie on one line"
    return ids, left[0][il], right[0][ir]


def _detect_pair(pair, spec: CharucoSpec, read_pair):
    left, right = read_pair(pair)
    detector = cv2.aruco.CharucoDetector(spec.cv2_board())
    return left, right, detect_charuco(left, spec, detector), detect_charuco(right, spec, detector)


def detect_charuco_views(pairs, spec: CharucoSpec, *, read_pair, progress=None, workers: int = 1):
    """ChArUco corners seen by both cameras in each pair, as :class:`StereoViews` with ids.

    Parameters
    ----------
    pairs : list of ImagePair
    spec : CharucoSpec
    read_pair : callable
        ``read_pair(pair) -> (left grey, right grey)`` (checks sizes).
    progress : callable, optional
    workers : int, optional

    Returns
    -------
    tuple
        ``(names, left_px, right_px, ids, sharpness, rejected, partial, image_size)`` for
        :func:`uwrange.calib.zhang.detect_views` to assemble; ``rejected`` holds ``(name,
        reason)``; ``partial`` counts the views that show only part of the board (a
        chessboard detector needs all of it).

    Raises
    ------
    BoardNotFoundError
        No ChArUco corner in any image.
    """
    with ThreadPoolExecutor(max_workers=workers) as pool:
        detected = []
        for k, res in enumerate(pool.map(lambda p: _detect_pair(p, spec, read_pair), pairs)):
            detected.append(res)
            if progress is not None:
                progress(k + 1, len(pairs))
    names, lefts, rights, ids_all, sharp, rejected = [], [], [], [], [], []
    size, found_any, partial = None, False, 0
    for pair, (left, right, dl, dr) in zip(pairs, detected):
        this = (left.shape[1], left.shape[0])
        size = size or this
        if this != size:
            from uwrange.errors import ImageError

            raise ImageError(f"expected all images of {size[0]}x{size[1]} px, got "
                             f"{this[0]}x{this[1]} in {pair.name}")
        found_any = found_any or dl is not None or dr is not None
        common = common_corners(spec, dl, dr)
        if isinstance(common, str):
            rejected.append((pair.name, common))
            continue
        ids, pl, pr = common
        names.append(pair.name)
        lefts.append(pl)
        rights.append(pr)
        ids_all.append(ids)
        partial += int(ids.size < spec.n_corners)
        sharp.append(min(sharpness(left, pl), sharpness(right, pr)))
    if not found_any:
        raise BoardNotFoundError(
            f"expected a {spec.describe()} board, got no ChArUco corner in {len(pairs)} pairs; "
            "check the dictionary (dict=), the square count and the lighting")
    return names, lefts, rights, ids_all, sharp, rejected, partial, size


def board_image(spec: CharucoSpec, dpi: float, *, margin_mm: float = 10.0) -> np.ndarray:
    """The board as printed at ``dpi``: uint8 (H, W), white margin of ``margin_mm``.

    Raises
    ------
    InputError
        A resolution outside 50..2400 dpi, or one that leaves a marker cell under 3 px.
    """
    if not (50 <= dpi <= 2400):
        raise InputError(f"expected a print resolution of 50 to 2400 dpi, got {dpi:g}")
    px_per_m = dpi / 0.0254
    sx, sy = spec.squares
    square_px = spec.square_m * px_per_m
    bits = int(re.match(r"DICT_(\d)X", spec.dictionary).group(1)) if re.match(
        r"DICT_\dX", spec.dictionary) else 6
    if spec.marker_m * px_per_m / (bits + 2) < 3:
        raise InputError(f"expected at least 3 px per marker cell at {dpi:g} dpi, got "
                         f"{spec.marker_m * px_per_m / (bits + 2):.1f}; print at a higher dpi")
    margin = int(round(margin_mm * 1e-3 * px_per_m))
    w, h = int(round(sx * square_px)), int(round(sy * square_px))
    img = spec.cv2_board().generateImage((w, h), marginSize=0, borderBits=1)
    return cv2.copyMakeBorder(img, margin, margin, margin, margin, cv2.BORDER_CONSTANT, value=255)


def write_board_png(spec: CharucoSpec, path: str | os.PathLike, *, dpi: float = 300.0) -> tuple[int, int]:
    """Write the board to scale as a PNG that records its resolution (pHYs); returns (w, h) px.

    Printed at ``dpi`` with no scaling ("actual size"), a square measures ``square_m``;
    measure one after printing and give that size to ``calibrate``.
    """
    img = board_image(spec, dpi)
    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise InputError(f"expected OpenCV to encode the board as PNG, got a failure for {path}")
    png = _with_phys(data.tobytes(), dpi)
    with atomic_path(path) as tmp:
        tmp.write_bytes(png)
    return img.shape[1], img.shape[0]


def _with_phys(png: bytes, dpi: float) -> bytes:
    """``png`` with a pHYs chunk (pixels per metre) after IHDR, so viewers print to scale."""
    import struct
    import zlib

    ppm = int(round(dpi / 0.0254))
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    end_ihdr = 8 + 4 + 4 + 13 + 4
    return png[:end_ihdr] + chunk + png[end_ihdr:]
