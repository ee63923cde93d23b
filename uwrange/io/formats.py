"""File formats written and read by uwrange: JSON with provenance, PNG, 16-bit depth PNG, .npy, PLY, PFM.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange import __version__
from uwrange.errors import DatasetError, InputError
from uwrange.io.atomic import atomic_write

__all__ = ['OUTPUT_FORMAT_VERSION', 'provenance', 'to_jsonable', 'write_json', 'write_png', 'write_mask_png', 'write_depth_png_mm', 'write_depth_npy', 'write_ply', 'read_pfm', 'write_pfm']

#: Version of the output files' layout (JSON keys, PNG encodings, PLY properties).
OUTPUT_FORMAT_VERSION = 1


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


def to_jsonable(obj: Any, *, _where: str = "$") -> Any:
    """Convert ``obj`` to plain JSON types: NumPy values to Python, NaN and inf to ``None``.

    The one dataclass/array -> plain-data conversion of uwrange: ``to_dict``/``as_dict``
    methods meant for JSON or YAML call it instead of ``dataclasses.asdict`` plus fix-ups.
    Dataclasses become dicts of their fields (recursively, unlike ``asdict`` no deep copy),
    tuples and arrays become lists, ``Path`` becomes ``str``.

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
        # A file name with bytes that are not UTF-8 holds lone surrogates (PEP 383):
        # backslashreplace writes them as the JSON escape \udcXX, so the file stays valid
        # UTF-8 JSON and json.load + os.fsencode give the original bytes back.
        handle.write((text + "\n").encode("utf-8", "backslashreplace"))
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
    :func:`uwrange.bench.datasets.read_depth_png` and ``metres_per_unit=0.001``.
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


# --------------------------------------------------------------------------- file readers


def read_pfm(path: str | os.PathLike) -> np.ndarray:
    """Read a PFM (portable float map) image, e.g. Middlebury ``disp0GT.pfm``.

    Parameters
    ----------
    path : str or path-like
        A ``Pf`` (grey) or ``PF`` (colour) file.

    Returns
    -------
    ndarray of float32, shape (H, W) or (H, W, 3)
        Top row first; ``inf`` (the Middlebury "unknown") and NaN become NaN.

    Raises
    ------
    DatasetError
        If the file is missing, its header is malformed, or its data is truncated.

    Notes
    -----
    Header: ``Pf|PF``, width, height, scale, each followed by white space (one white space
    character after the scale). A negative scale means little-endian floats, positive
    big-endian; its magnitude is ignored. Rows are stored bottom to top.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise DatasetError(f"expected a readable PFM file at {p}, got {exc.strerror}") from exc
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw[:256])
    if match is None:
        raise DatasetError(f"expected a PFM header 'Pf|PF width height scale' in {p}, "
                           f"got {raw[:20]!r}")
    channels = 3 if match.group(1) == b"PF" else 1
    width, height = int(match.group(2)), int(match.group(3))
    try:
        scale = float(match.group(4))
    except ValueError as exc:
        raise DatasetError(f"expected a number as the PFM scale in {p}, "
                           f"got {match.group(4)!r}") from exc
    if scale == 0 or width == 0 or height == 0:
        raise DatasetError(f"expected a non-zero PFM scale and size in {p}, "
                           f"got scale {scale}, size {width}x{height}")
    count = width * height * channels
    data = raw[match.end():]
    if len(data) < 4 * count:
        raise DatasetError(f"expected {4 * count} bytes of PFM data in {p}, got {len(data)}; "
                           "the file is truncated")
    dtype = np.dtype("<f4" if scale < 0 else ">f4")
    values = np.frombuffer(data, dtype=dtype, count=count).astype(np.float32)
    shape = (height, width, 3) if channels == 3 else (height, width)
    image = np.flipud(values.reshape(shape)).copy()
    image[~np.isfinite(image)] = np.nan
    return image


def write_pfm(path: str | os.PathLike, image: np.ndarray, *, little_endian: bool = True) -> Path:
    """Write a float image as PFM (atomically); NaN is written as ``inf`` (Middlebury).

    Parameters
    ----------
    path : str or path-like
        Output file.
    image : ndarray, shape (H, W) or (H, W, 3)
        Values, stored as float32.
    little_endian : bool, optional
        Byte order (scale -1.0) or big-endian (scale 1.0).

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the shape is not (H, W) or (H, W, 3), or the file cannot be written.
    """
    array = np.asarray(image, dtype=np.float32)
    if array.ndim not in (2, 3) or (array.ndim == 3 and array.shape[2] != 3) or array.size == 0:
        raise InputError(f"expected a PFM image of shape (H, W) or (H, W, 3), got {array.shape}")
    array = np.where(np.isnan(array), np.float32(np.inf), array)
    kind = "PF" if array.ndim == 3 else "Pf"
    header = f"{kind}\n{array.shape[1]} {array.shape[0]}\n{-1.0 if little_endian else 1.0}\n"
    body = np.flipud(array).astype("<f4" if little_endian else ">f4").tobytes()
    with atomic_write(path) as handle:
        handle.write(header.encode("ascii"))
        handle.write(body)
    return Path(path)
