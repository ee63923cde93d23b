"""Output writers: JSON, colour maps with a colour bar, 16-bit depth PNG, .npy, PLY, overlays.

Every writer is atomic: it writes a hidden temporary file next to the target and renames it
over the target with :func:`os.replace` only when it is complete, so a failure never leaves
a half-written file (nor the temporary). Parent folders are created as needed.

What made a file is recorded where the format allows it: :func:`provenance` goes into JSON
(e.g. ``result.json``) and into PLY header comments. PNG text chunks are not available
through OpenCV, so PNG and ``.npy`` files are described by the ``result.json`` next to them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import secrets
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from datetime import datetime, timezone
from pathlib import Path
from typing import IO, Any

import cv2
import numpy as np

from uwrange import __version__
from uwrange.errors import InputError

__all__ = [
    "OUTPUT_FORMAT_VERSION",
    "provenance",
    "atomic_write",
    "to_jsonable",
    "write_json",
    "write_png",
    "write_mask_png",
    "colorize",
    "render_colormap",
    "write_disparity_colormap",
    "write_depth_colormap",
    "write_depth_png_mm",
    "write_depth_npy",
    "write_ply",
    "label_font",
    "draw_overlay",
    "write_overlay",
]

#: Version of the output files' layout (JSON keys, PNG encodings, PLY properties).
OUTPUT_FORMAT_VERSION = 1

_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Bright BGR colours for targets: black text on them stays legible.
_PALETTE_BGR = ((0, 255, 255), (255, 255, 0), (255, 0, 255), (0, 255, 0), (0, 165, 255),
                (255, 128, 128))


def provenance(*, extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Return the record of what made an output, for JSON files and PLY comments.

    Parameters
    ----------
    extra : mapping, optional
        More entries, e.g. ``{"calibration": "water.yaml", "model": "uwseg.onnx"}``.

    Returns
    -------
    dict
        ``software``, ``version``, ``format_version``, ``created_utc`` (ISO 8601) and
        the ``extra`` entries.
    """
    record: dict[str, Any] = {
        "software": "uwrange",
        "version": __version__,
        "format_version": OUTPUT_FORMAT_VERSION,
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
    }
    if extra:
        record.update(extra)
    return record


@contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[IO[bytes]]:
    """Open a binary file that appears at ``path`` only if the ``with`` block succeeds.

    Parameters
    ----------
    path : str or path-like
        Final file name; its folder is created if missing.

    Yields
    ------
    file object
        Opened for binary writing on a temporary file ``.<name>.<random>.tmp`` in the same
        folder (same file system, so the final :func:`os.replace` is atomic).

    Raises
    ------
    InputError
        If the folder cannot be created or the file cannot be written (permissions, a file
        where a folder is expected, disk full).

    Notes
    -----
    On any exception inside the block the temporary file is removed, the exception is
    re-raised and an existing file at ``path`` is left untouched.
    """
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        # 0o666 minus the umask, like open(); mkstemp would make the file private (0o600).
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise InputError(
            f"expected a writable output path, got {target} ({exc.strerror}); choose another "
            "output folder"
        ) from exc
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(
            f"expected to write {target}, got an OS error ({exc.strerror}); check free space "
            "and permissions"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def to_jsonable(obj: Any, *, _where: str = "$") -> Any:
    """Convert ``obj`` to plain JSON types: NumPy values to Python, NaN and inf to ``None``.

    Parameters
    ----------
    obj : any
        Nested dicts, lists, tuples, dataclasses, NumPy arrays and scalars, ``Path``,
        ``str``, ``int``, ``float``, ``bool``, ``None``.

    Returns
    -------
    object
        The same structure made of dict / list / str / int / float / bool / None.

    Raises
    ------
    InputError
        If a value of another type is found (the message gives its place, e.g.
        ``$.targets[0].mask``).
    """
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else None
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), _where=_where)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(
            {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj)}, _where=_where
        )
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v, _where=f"{_where}.{k}") for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v, _where=f"{_where}[{i}]") for i, v in enumerate(obj)]
    raise InputError(
        f"expected JSON-serialisable values, got {type(obj).__name__} at {_where}; convert it "
        "to numbers, strings, lists or dicts"
    )


def write_json(path: str | os.PathLike, obj: Any, *, indent: int = 2) -> Path:
    """Write ``obj`` as UTF-8 JSON, atomically; NaN and inf become ``null``.

    Parameters
    ----------
    path : str or path-like
        Output file.
    obj : any
        Anything :func:`to_jsonable` accepts.
    indent : int, optional
        Indentation of the JSON text.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If ``obj`` holds a value JSON cannot represent, or the file cannot be written.
    """
    text = json.dumps(to_jsonable(obj), indent=indent, allow_nan=False, ensure_ascii=False)
    with atomic_write(path) as handle:
        handle.write((text + "\n").encode("utf-8"))
    return Path(path)


def _check_image(image: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(image)
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] not in (1, 3, 4)):
        raise InputError(f"expected {name} of shape (H, W) or (H, W, 1|3|4), got {array.shape}")
    if array.dtype not in (np.uint8, np.uint16):
        raise InputError(f"expected {name} of dtype uint8 or uint16 for PNG, got {array.dtype}")
    if array.shape[0] == 0 or array.shape[1] == 0:
        raise InputError(f"expected a non-empty {name}, got shape {array.shape}")
    return array


def write_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    """Write an image as PNG (lossless), atomically.

    Parameters
    ----------
    path : str or path-like
        Output file (the content is PNG whatever the suffix).
    image : ndarray, shape (H, W) or (H, W, C), uint8 or uint16
        Grey, BGR or BGRA (OpenCV channel order).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the image has an unsupported shape or dtype, or the file cannot be written.
    """
    array = _check_image(image, "image")
    ok, encoded = cv2.imencode(".png", np.ascontiguousarray(array))
    if not ok:  # pragma: no cover - OpenCV fails only on inputs _check_image rejects
        raise InputError(f"expected OpenCV to encode a PNG for {path}, got a failure")
    with atomic_write(path) as handle:
        handle.write(encoded.tobytes())
    return Path(path)


def write_mask_png(path: str | os.PathLike, mask: np.ndarray) -> Path:
    """Write a region mask as an 8-bit PNG: 255 inside, 0 outside.

    Parameters
    ----------
    path : str or path-like
        Output file.
    mask : ndarray of bool or numbers, shape (H, W)
        Non-zero = inside.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the mask is not 2-D, or the file cannot be written.
    """
    region = np.asarray(mask)
    if region.ndim != 2:
        raise InputError(f"expected a (H, W) mask, got shape {region.shape}")
    return write_png(path, np.where(region.astype(bool), 255, 0).astype(np.uint8))


def _as_value_map(values: np.ndarray, name: str) -> np.ndarray:
    array = np.asarray(values)
    if array.ndim != 2 or not np.issubdtype(array.dtype, np.number):
        raise InputError(f"expected {name} as a numeric (H, W) array, got {array.dtype} {array.shape}")
    return array.astype(np.float64, copy=False)


def _value_range(values: np.ndarray, vmin: float | None, vmax: float | None) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if vmin is None and finite.size else (0.0 if vmin is None else vmin)
    hi = float(finite.max()) if vmax is None and finite.size else (1.0 if vmax is None else vmax)
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise InputError(f"expected finite vmin <= vmax, got vmin={lo}, vmax={hi}")
    if hi == lo:  # a constant map: widen so that the colour bar has a span
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def colorize(
    values: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
    reverse: bool = False,
) -> tuple[np.ndarray, float, float]:
    """Map a scalar image to colours with an OpenCV colour map; invalid pixels are black.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        Any numeric map (disparity px, depth m); NaN or inf = invalid.
    vmin, vmax : float, optional
        Values mapped to the ends of the colour map; default: the finite minimum / maximum.
        Values outside are clipped to the ends.
    colormap : int, optional
        An OpenCV ``cv2.COLORMAP_*`` constant (TURBO by default).
    reverse : bool, optional
        Map ``vmax`` to the low end (used for depth, so that near is warm as in disparity).

    Returns
    -------
    bgr : ndarray, shape (H, W, 3), uint8
        Colours; exactly ``(0, 0, 0)`` where ``values`` is not finite.
    vmin, vmax : float
        The range actually used (widened by +-0.5 for a constant map).

    Raises
    ------
    InputError
        If ``values`` is not a numeric (H, W) array or ``vmin > vmax``.

    Notes
    -----
    Index ``i = round(255 (v - vmin) / (vmax - vmin))`` clipped to [0, 255] (``255 - i``
    when ``reverse``) into the colour map's 256-entry table.
    """
    array = _as_value_map(values, "values")
    lo, hi = _value_range(array, vmin, vmax)
    valid = np.isfinite(array)
    scaled = np.zeros(array.shape, np.float64)
    scaled[valid] = (array[valid] - lo) / (hi - lo) * 255.0
    index = np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
    if reverse:
        index = 255 - index
    bgr = cv2.applyColorMap(index, colormap)
    bgr[~valid] = 0
    return bgr, lo, hi


def _tick_format(lo: float, hi: float) -> str:
    span = hi - lo
    decimals = max(0, 2 - int(math.floor(math.log10(span)))) if span > 0 else 2
    return f"{{:.{min(decimals, 4)}f}}"


def render_colormap(
    values: np.ndarray,
    *,
    quantity: str,
    units: str,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
    reverse: bool = False,
) -> np.ndarray:
    """Render a colour-mapped image with a title strip, a colour bar and tick labels.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        The map; NaN or inf = invalid (black).
    quantity : str
        What is shown, e.g. ``"disparity d"``.
    units : str
        Units of the values and ticks, e.g. ``"px"`` or ``"m"``.
    vmin, vmax, colormap, reverse
        As in :func:`colorize`.

    Returns
    -------
    ndarray, shape (H + h_title, W + w_bar, 3), uint8
        The colour-mapped values occupy the bottom-left ``(H, W)`` block, unchanged; the
        title strip ``"<quantity> [<units>], black = invalid"`` is on top, the colour bar
        with five tick labels on the right (``vmax`` at the top).

    Raises
    ------
    InputError
        As :func:`colorize`.
    """
    mapped, lo, hi = colorize(values, vmin=vmin, vmax=vmax, colormap=colormap, reverse=reverse)
    height, width = mapped.shape[:2]
    scale, thickness = label_font(max(height, 240))
    scale *= 0.7
    fmt = _tick_format(lo, hi)
    ticks = np.linspace(hi, lo, 5)
    (tick_w, tick_h), _ = cv2.getTextSize(max((fmt.format(t) for t in ticks), key=len), _FONT,
                                          scale, thickness)
    pad = max(4, tick_h // 2)
    bar_w = max(12, height // 24)
    title = f"{quantity} [{units}], black = invalid"
    (title_w, title_h), _ = cv2.getTextSize(title, _FONT, scale, thickness)
    title_strip = title_h + 2 * pad
    panel_w = pad + bar_w + pad + tick_w + pad
    out = np.full((height + title_strip, max(width + panel_w, title_w + 2 * pad), 3), 255, np.uint8)
    out[title_strip:, :width] = mapped
    cv2.putText(out, title, (pad, pad + title_h), _FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)
    # Colour bar: row 0 of the bar is vmax, the last row vmin, through the same colorize().
    bar_values = np.repeat(np.linspace(hi, lo, height)[:, None], bar_w, axis=1)
    bar, _, _ = colorize(bar_values, vmin=lo, vmax=hi, colormap=colormap, reverse=reverse)
    x_bar = width + pad
    out[title_strip:, x_bar:x_bar + bar_w] = bar
    for tick in ticks:
        y = title_strip + int(round((hi - tick) / (hi - lo) * (height - 1)))
        y_text = int(np.clip(y + tick_h // 2, title_strip + tick_h, title_strip + height - 1))
        cv2.line(out, (x_bar + bar_w, y), (x_bar + bar_w + pad // 2, y), (0, 0, 0), 1)
        cv2.putText(out, fmt.format(tick), (x_bar + bar_w + pad, y_text), _FONT, scale,
                    (0, 0, 0), thickness, cv2.LINE_AA)
    return out


def write_disparity_colormap(
    path: str | os.PathLike,
    disparity_px: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
) -> Path:
    """Write a disparity map as a colour PNG with a colour bar (near = large d = red).

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    disparity_px : ndarray, shape (H, W)
        Disparity, float px, NaN = invalid (black).
    vmin, vmax : float, optional
        Colour range in px; default the finite minimum / maximum.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, or the file cannot be written.
    """
    image = render_colormap(disparity_px, quantity="disparity d", units="px", vmin=vmin, vmax=vmax)
    return write_png(path, image)


def write_depth_colormap(
    path: str | os.PathLike,
    depth_m: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
) -> Path:
    """Write a depth map as a colour PNG with a colour bar in metres (near = red).

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    depth_m : ndarray, shape (H, W)
        Depth Z, metres, NaN = invalid (black).
    vmin, vmax : float, optional
        Colour range in metres; default the finite minimum / maximum.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, or the file cannot be written.
    """
    image = render_colormap(depth_m, quantity="depth Z", units="m", vmin=vmin, vmax=vmax,
                            reverse=True)
    return write_png(path, image)


def write_depth_png_mm(path: str | os.PathLike, depth_m: np.ndarray) -> int:
    """Write depth as a 16-bit PNG in millimetres; 0 = invalid.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    depth_m : ndarray, shape (H, W)
        Depth Z in metres; NaN, inf and values <= 0 are invalid.

    Returns
    -------
    int
        Number of finite positive depths that 16-bit millimetres cannot hold (below 0.5 mm or
        above 65.535 m); they are written as 0 (invalid), never clipped to a wrong value.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, or the file cannot be written.

    Notes
    -----
    Stored value ``round(1000 Z)``: the round trip is exact to 0.5 mm. Read it back with
    :func:`uwrange.datasets.read_depth_png` and ``metres_per_unit=0.001``.
    """
    depth = _as_value_map(depth_m, "depth_m")
    with np.errstate(invalid="ignore"):
        positive = np.isfinite(depth) & (depth > 0)
    mm = np.zeros(depth.shape, np.float64)
    mm[positive] = np.rint(depth[positive] * 1000.0)
    representable = (mm >= 1) & (mm <= 65535)
    n_out_of_range = int(np.count_nonzero(positive & ~representable))
    write_png(path, np.where(representable, mm, 0).astype(np.uint16))
    return n_out_of_range


def write_depth_npy(path: str | os.PathLike, depth_m: np.ndarray) -> Path:
    """Write depth as a NumPy ``.npy`` file of float32 metres (NaN = invalid).

    Parameters
    ----------
    path : str or path-like
        Output file (``.npy``).
    depth_m : ndarray, shape (H, W)
        Depth Z in metres; inf and values <= 0 are stored as NaN.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, or the file cannot be written.
    """
    depth = _as_value_map(depth_m, "depth_m")
    with np.errstate(invalid="ignore"):
        out = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float32)
    with atomic_write(path) as handle:
        np.save(handle, out, allow_pickle=False)
    return Path(path)


def write_ply(
    path: str | os.PathLike,
    points_m: np.ndarray,
    *,
    colors_bgr: np.ndarray | None = None,
    binary: bool = True,
    comments: Sequence[str] = (),
) -> int:
    """Write a point cloud as PLY (binary little-endian or ASCII), with optional colours.

    Parameters
    ----------
    points_m : ndarray, shape (N, 3) or (H, W, 3)
        X, Y, Z in metres, rectified left camera frame; rows with a non-finite coordinate
        are skipped.
    colors_bgr : ndarray of uint8, same leading shape as ``points_m`` and 3 channels, optional
        Per-point colour in OpenCV BGR order (written as PLY ``red green blue``).
    binary : bool, optional
        ``binary_little_endian 1.0`` (default, compact) or ``ascii 1.0``.
    comments : sequence of str, optional
        Extra header comments (one line each), e.g. the calibration used.

    Returns
    -------
    int
        Number of vertices written.

    Raises
    ------
    InputError
        If the shapes do not match, the colours are not uint8, a comment holds a line break,
        or the file cannot be written.

    Notes
    -----
    The header records :func:`provenance`, the units (metres) and the frame as comments.
    Vertex properties: ``float x, y, z`` and, with colours, ``uchar red, green, blue``.
    """
    points = np.asarray(points_m)
    if points.ndim < 2 or points.shape[-1] != 3 or not np.issubdtype(points.dtype, np.number):
        raise InputError(f"expected points_m of shape (N, 3) or (H, W, 3), got {points.shape}")
    xyz = points.reshape(-1, 3).astype(np.float64, copy=False)
    colours = None
    if colors_bgr is not None:
        colours = np.asarray(colors_bgr)
        if colours.shape != points.shape or colours.dtype != np.uint8:
            raise InputError(
                f"expected colors_bgr as uint8 of shape {points.shape}, got "
                f"{colours.dtype} {colours.shape}"
            )
        colours = colours.reshape(-1, 3)
    for comment in comments:
        if "\n" in comment or "\r" in comment:
            raise InputError(f"expected one-line PLY comments, got {comment!r}")
    keep = np.all(np.isfinite(xyz), axis=1)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colours is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(int(np.count_nonzero(keep)), dtype=fields)
    vertices["x"], vertices["y"], vertices["z"] = xyz[keep].T
    if colours is not None:
        vertices["blue"], vertices["green"], vertices["red"] = colours[keep].T

    record = provenance()
    header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
              f"comment made by {record['software']} {record['version']} "
              f"(output format {record['format_version']}) at {record['created_utc']}",
              "comment units: metres; frame: rectified left camera, x right, y down, z forward"]
    header += [f"comment {c}" for c in comments]
    header.append(f"element vertex {vertices.size}")
    header += [f"property {'float' if kind == '<f4' else 'uchar'} {name}" for name, kind in fields]
    header.append("end_header")
    with atomic_write(path) as handle:
        handle.write(("\n".join(header) + "\n").encode("ascii", errors="replace"))
        if binary:
            handle.write(vertices.tobytes())
        else:
            fmt = "%.6g %.6g %.6g" + (" %d %d %d" if colours is not None else "")
            np.savetxt(handle, np.column_stack([vertices[name] for name, _ in fields]), fmt=fmt)
    return int(vertices.size)


def label_font(image_height: int) -> tuple[float, int]:
    """Return the OpenCV ``(font_scale, thickness)`` for labels on an image this tall.

    Parameters
    ----------
    image_height : int
        Image height in px.

    Returns
    -------
    font_scale : float
        ``max(0.4, image_height / 960)``: Hershey Simplex capitals are then about 22 px tall
        at 960 px (2.3 % of the height), legible when the image is viewed whole.
    thickness : int
        Stroke width in px, ``max(1, round(2 * font_scale))``.
    """
    scale = max(0.4, float(image_height) / 960.0)
    return scale, max(1, int(round(2 * scale)))


def draw_overlay(
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
) -> np.ndarray:
    """Draw target contours and one label per target (e.g. its distance) on an image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        Grey or BGR picture (e.g. the rectified left image); not modified.
    masks : sequence of ndarray, shape (H, W)
        One region per target; non-zero = inside.
    labels : sequence of str
        One text per target, drawn at the top-left of its bounding box.
    title : str, optional
        A line drawn at the top-left of the image (e.g. calibration and model used).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        The BGR overlay. Target ``k`` uses palette colour ``k mod 6``: contour and a filled
        label box in that colour, black text.

    Raises
    ------
    InputError
        If the image is not uint8 (H, W[, 3]), a mask's shape differs, or the numbers of
        masks and labels differ.
    """
    picture = np.asarray(image)
    if picture.dtype != np.uint8 or picture.ndim not in (2, 3) or (
        picture.ndim == 3 and picture.shape[2] != 3
    ):
        raise InputError(f"expected a uint8 (H, W) or (H, W, 3) image, got {picture.dtype} "
                         f"{picture.shape}")
    if len(masks) != len(labels):
        raise InputError(f"expected one label per mask, got {len(masks)} masks and "
                         f"{len(labels)} labels")
    out = cv2.cvtColor(picture, cv2.COLOR_GRAY2BGR) if picture.ndim == 2 else picture.copy()
    height, width = out.shape[:2]
    scale, thickness = label_font(height)
    line_px = max(2, int(round(height / 480)))
    for k, (mask, text) in enumerate(zip(masks, labels)):
        region = np.asarray(mask)
        if region.shape != (height, width):
            raise InputError(f"expected mask {k} of shape {(height, width)}, got {region.shape}")
        binary = region.astype(bool).astype(np.uint8)
        if not binary.any():
            continue
        colour = _PALETTE_BGR[k % len(_PALETTE_BGR)]
        contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colour, line_px, cv2.LINE_AA)
        x, y, _, _ = cv2.boundingRect(binary)
        _draw_label(out, str(text), (x, y), colour, scale, thickness)
    if title:
        _draw_label(out, title, (0, 0), (255, 255, 255), scale * 0.8, thickness, above=False)
    return out


def _draw_label(out: np.ndarray, text: str, anchor_xy: tuple[int, int], colour: tuple[int, ...],
                scale: float, thickness: int, *, above: bool = True) -> None:
    """Draw ``text`` in black on a filled box of ``colour``, above ``anchor_xy`` if it fits."""
    height, width = out.shape[:2]
    (text_w, text_h), baseline = cv2.getTextSize(text, _FONT, scale, thickness)
    pad = max(2, text_h // 4)
    box_w, box_h = text_w + 2 * pad, text_h + baseline + 2 * pad
    x0 = int(np.clip(anchor_xy[0], 0, max(0, width - box_w)))
    y0 = anchor_xy[1] - box_h if above and anchor_xy[1] - box_h >= 0 else anchor_xy[1]
    y0 = int(np.clip(y0, 0, max(0, height - box_h)))
    cv2.rectangle(out, (x0, y0), (x0 + box_w - 1, y0 + box_h - 1), colour, cv2.FILLED)
    cv2.putText(out, text, (x0 + pad, y0 + pad + text_h), _FONT, scale, (0, 0, 0), thickness,
                cv2.LINE_AA)


def write_overlay(
    path: str | os.PathLike,
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
) -> Path:
    """Draw an overlay with :func:`draw_overlay` and write it as PNG, atomically.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    image, masks, labels, title
        As in :func:`draw_overlay`.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        As :func:`draw_overlay`, or if the file cannot be written.
    """
    return write_png(path, draw_overlay(image, masks, labels, title=title))
