"""Stereo datasets with ground truth: layout detection, readers, and the PFM format.

:func:`open_dataset` looks at the files in a folder (or in its sub-folders) and returns a
:class:`Dataset` that loads :class:`StereoSample` objects lazily. Known layouts
(:data:`LAYOUTS`, file names in ``docs/metrics.md``):

``rendered``
    uwrange's synthetic scenes: ``left.png|jpg``, ``right.png|jpg``, ``depth.png`` (uint16 Z in
    0.1 mm, 0 = no hit, physical left camera frame), ``truth.json``; optional
    ``target_mask.png`` (0/255) and ``ids.png`` (uint8 object ids).
``middlebury``
    Middlebury 2014 / v3: ``im0.png``, ``im1.png``, ``calib.txt``; optional ``disp0GT.pfm``
    (inf = unknown) and ``mask0nocc.png`` (255 = not occluded).
``middlebury2006``
    Middlebury 2005/2006 at third size as in ``../shared/data``: ``left.png``, ``right.png``,
    ``true_disp.png`` (8-bit disparity in px at this size, 0 = unknown).
``middlebury2003``
    Middlebury 2003 (e.g. Cones, quarter size): ``<Name>_LEFT.tif``, ``<Name>_RIGHT.tif``;
    optional ``<Name>_LEFT_GT.tif`` (float32 disparity px, 0 = unknown) and
    ``Occlusion_LEFT.png`` (0 = occluded).
``kitti``
    KITTI 2012/2015 stereo: ``image_2/*.png``, ``image_3/*.png``; optional ``disp_occ_0/*.png``
    (uint16 disparity x 256, 0 = invalid), ``disp_noc_0/*.png`` and
    ``calib_cam_to_cam/<id>.txt`` (``P_rect_02``/``P_rect_03``) or ``calib/<id>.txt``
    (``P2``/``P3``).

Truth disparity is float32 px with NaN = unknown; truth depth float32 metres with NaN = unknown.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.truth import TRUTH_FILE, read_truth
from uwrange.calib.foreign import prerectified_calibration, read_middlebury_calib
from uwrange.calib.model import StereoCalibration
from uwrange.errors import CalibrationFileError, DatasetError, InputError
from uwrange.io.formats import read_pfm
from uwrange.io.images import read_image

__all__ = ['LAYOUTS', 'StereoSample', 'Dataset', 'open_dataset', 'detect_layout', 'read_depth_png', 'read_kitti_disparity']

#: Layouts that :func:`open_dataset` recognises, in detection order.
LAYOUTS = ("rendered", "middlebury", "middlebury2006", "middlebury2003", "kitti")
#: Depth unit of the rendered layout's ``depth.png``: 0.1 mm.
RENDERED_DEPTH_M_PER_UNIT = 1e-4
_IMAGE_SUFFIXES = (".png", ".jpg")


@dataclass(frozen=True)
class StereoSample:
    """One stereo pair with whatever ground truth its dataset has.

    Attributes
    ----------
    name : str
        Sample name, unique in its dataset (scene folder, KITTI frame id, ...).
    left, right : ndarray, shape (H, W) or (H, W, 3), uint8
        Grey or BGR images as stored (already rectified for the public datasets; raw for the
        rendered layout).
    disparity_gt : ndarray of float32, shape (H, W), or None
        Left-image disparity in px (``left[y, x]`` matches ``right[y, x - d]``), NaN = unknown.
    depth_gt : ndarray of float32, shape (H, W), or None
        Depth Z in metres, NaN = unknown (rendered layout: physical left camera frame).
    calibration : StereoCalibration or None
        Rectified calibration when the dataset has one (Middlebury ``calib.txt``, KITTI).
    meta : dict
        ``layout``, ``files`` (role -> path) and layout-specific extras (``truth`` and
        ``object_ids`` for the rendered layout, ``ndisp`` for Middlebury).
    target_mask : ndarray of bool, shape (H, W), or None
        The target region (rendered layout).
    nonoccluded_mask : ndarray of bool, shape (H, W), or None
        True where the truth pixel is visible in both images, when the dataset says.
    """

    name: str
    left: np.ndarray
    right: np.ndarray
    disparity_gt: np.ndarray | None
    depth_gt: np.ndarray | None
    calibration: StereoCalibration | None
    meta: dict[str, Any] = field(default_factory=dict)
    target_mask: np.ndarray | None = None
    nonoccluded_mask: np.ndarray | None = None


@dataclass(frozen=True)
class _Entry:
    name: str
    files: dict[str, Path]


class Dataset:
    """A folder of stereo samples in one layout; samples are read when accessed.

    Use :func:`open_dataset` to make one. ``len(ds)``, ``ds[i]``, ``ds["name"]`` and
    ``for sample in ds`` are supported.

    Attributes
    ----------
    root : Path
        The folder that was opened.
    layout : str
        One of :data:`LAYOUTS`.
    names : tuple of str
        Sample names, sorted.
    """

    def __init__(self, root: Path, layout: str, entries: list[_Entry]) -> None:
        self.root = root
        self.layout = layout
        self._entries = sorted(entries, key=lambda e: e.name)
        self.names = tuple(e.name for e in self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __iter__(self) -> Iterator[StereoSample]:
        for entry in self._entries:
            yield _LOADERS[self.layout](entry)

    def __getitem__(self, key: int | str) -> StereoSample:
        if isinstance(key, str):
            if key not in self.names:
                raise DatasetError(f"expected a sample name in {list(self.names)}, got {key!r}")
            return _LOADERS[self.layout](self._entries[self.names.index(key)])
        try:
            entry = self._entries[key]
        except (IndexError, TypeError) as exc:
            raise DatasetError(
                f"expected a sample index in 0..{len(self) - 1} or a name, got {key!r}"
            ) from exc
        return _LOADERS[self.layout](entry)

    def __repr__(self) -> str:
        return f"Dataset(root={str(self.root)!r}, layout={self.layout!r}, samples={len(self)})"


def _read_raw(path: Path, *, what: str) -> np.ndarray:
    """The stored image as is (uint8/uint16/float32); DatasetError naming the file if it fails."""
    return read_image(path, mode="unchanged", what=what, error=DatasetError)


def _read_image(path: Path) -> np.ndarray:
    """Read a stereo image as uint8 grey (H, W) or BGR (H, W, 3)."""
    image = _read_raw(path, what="an 8-bit image")
    if image.dtype != np.uint8:
        raise DatasetError(f"expected an 8-bit image at {path}, got {image.dtype}")
    if image.ndim == 3 and image.shape[2] == 4:
        image = np.ascontiguousarray(image[:, :, :3])
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    return image


def _single_channel(image: np.ndarray, path: Path) -> np.ndarray:
    """Return channel 0 of an image whose channels are all equal (grey saved as colour)."""
    if image.ndim == 2:
        return image
    if not all(np.array_equal(image[:, :, 0], image[:, :, c]) for c in range(1, image.shape[2])):
        raise DatasetError(f"expected a single-channel map at {path}, got {image.shape[2]} "
                           "different channels")
    return image[:, :, 0]


def read_depth_png(path: str | os.PathLike, *, metres_per_unit: float) -> np.ndarray:
    """Read a 16-bit depth PNG as float32 metres, 0 = invalid -> NaN.

    Parameters
    ----------
    path : str or path-like
        uint16 single-channel PNG.
    metres_per_unit : float
        Size of one stored unit: 1e-3 for uwrange's ``depth_mm.png``, 1e-4 for the rendered
        layout's ``depth.png``.

    Returns
    -------
    ndarray of float32, shape (H, W)
        Depth in metres, NaN where the stored value is 0.

    Raises
    ------
    DatasetError
        If the file is missing, unreadable or not a uint16 single-channel image.
    InputError
        If ``metres_per_unit`` is not positive.
    """
    if not metres_per_unit > 0:
        raise InputError(f"expected metres_per_unit > 0, got {metres_per_unit}")
    p = Path(path)
    raw = _read_raw(p, what="a 16-bit depth PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"expected a single-channel uint16 depth PNG at {p}, got "
                           f"{raw.dtype} of shape {raw.shape}")
    depth = raw.astype(np.float64) * metres_per_unit
    depth[raw == 0] = np.nan
    return depth.astype(np.float32)


def read_kitti_disparity(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI disparity PNG (uint16, disparity x 256, 0 = invalid) as float32 px.

    Parameters
    ----------
    path : str or path-like
        A ``disp_occ_0`` / ``disp_noc_0`` PNG.

    Returns
    -------
    ndarray of float32, shape (H, W)
        Disparity in px, NaN where the stored value is 0.

    Raises
    ------
    DatasetError
        If the file is missing, unreadable or not uint16 single-channel.
    """
    p = Path(path)
    raw = _read_raw(p, what="a KITTI disparity PNG")
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DatasetError(f"expected a single-channel uint16 KITTI disparity PNG at {p}, got "
                           f"{raw.dtype} of shape {raw.shape}")
    disparity = raw.astype(np.float32) / np.float32(256.0)
    disparity[raw == 0] = np.nan
    return disparity


def _zero_is_unknown(values: np.ndarray) -> np.ndarray:
    out = values.astype(np.float32)
    out[~(out > 0)] = np.nan  # 0 = unknown; also catches NaN
    return out


def _check_shapes(entry: _Entry, arrays: dict[str, np.ndarray | None]) -> None:
    """All arrays must share (H, W) with the left image; name both files otherwise."""
    left = arrays["left"]
    for role, array in arrays.items():
        if array is not None and array.shape[:2] != left.shape[:2]:
            raise DatasetError(
                f"expected {entry.files[role]} to have the left image's size "
                f"{left.shape[1]}x{left.shape[0]} (width x height), got "
                f"{array.shape[1]}x{array.shape[0]}"
            )


# --------------------------------------------------------------------------- layouts


def _find_image(folder: Path, stem: str) -> Path | None:
    for suffix in _IMAGE_SUFFIXES:
        if (folder / f"{stem}{suffix}").is_file():
            return folder / f"{stem}{suffix}"
    return None


def _require(folder: Path, names: tuple[str, ...], layout: str) -> None:
    for name in names:
        if not (folder / name).exists():
            raise DatasetError(f"expected {folder / name} in the {layout} layout, got no such "
                               "file")


def _scan_rendered(folder: Path, prefix: str) -> list[_Entry]:
    files: dict[str, Path] = {}
    for stem in ("left", "right"):
        found = _find_image(folder, stem)
        if found is None:
            raise DatasetError(f"expected {folder / (stem + '.png')} (or .jpg) in the rendered "
                               "layout, got no such file")
        files[stem] = found
    _require(folder, ("depth.png", TRUTH_FILE), "rendered")
    files["depth"], files["truth"] = folder / "depth.png", folder / TRUTH_FILE
    for role, name in (("target_mask", "target_mask.png"), ("ids", "ids.png")):
        if (folder / name).is_file():
            files[role] = folder / name
    return [_Entry(prefix or folder.name, files)]


def _load_rendered(entry: _Entry) -> StereoSample:
    f = entry.files
    left, right = _read_image(f["left"]), _read_image(f["right"])
    depth = read_depth_png(f["depth"], metres_per_unit=RENDERED_DEPTH_M_PER_UNIT)
    truth = read_truth(f["truth"])
    target = None
    if "target_mask" in f:
        target = _single_channel(_read_raw(f["target_mask"], what="a target mask"),
                                 f["target_mask"]) > 0
    ids = None
    if "ids" in f:
        ids = _single_channel(_read_raw(f["ids"], what="an object id image"), f["ids"])
    _check_shapes(entry, {"left": left, "right": right, "depth": depth, "target_mask": target,
                          "ids": ids})
    meta = {"layout": "rendered", "files": dict(f), "truth": truth, "object_ids": ids,
            "depth_frame": "physical (unrectified) left camera"}
    return StereoSample(entry.name, left, right, None, depth, None, meta, target_mask=target)


def _scan_middlebury(folder: Path, prefix: str) -> list[_Entry]:
    _require(folder, ("im0.png", "im1.png", "calib.txt"), "middlebury")
    files = {"left": folder / "im0.png", "right": folder / "im1.png", "calib": folder / "calib.txt"}
    for role, name in (("disparity", "disp0GT.pfm"), ("nonocc", "mask0nocc.png")):
        if (folder / name).is_file():
            files[role] = folder / name
    return [_Entry(prefix or folder.name, files)]


def _load_middlebury(entry: _Entry) -> StereoSample:
    f = entry.files
    left, right = _read_image(f["left"]), _read_image(f["right"])
    try:
        calib = read_middlebury_calib(f["calib"])
    except CalibrationFileError as exc:
        raise DatasetError(f"expected a valid Middlebury calib.txt at {f['calib']}, got: {exc}"
                           ) from exc
    if calib.image_size != (left.shape[1], left.shape[0]):
        raise DatasetError(f"expected {f['calib']} to give the image size "
                           f"{left.shape[1]}x{left.shape[0]} of {f['left']}, got "
                           f"{calib.image_size[0]}x{calib.image_size[1]}")
    disparity = read_pfm(f["disparity"]) if "disparity" in f else None
    if disparity is not None and disparity.ndim != 2:
        raise DatasetError(f"expected a single-channel PFM at {f['disparity']}, got "
                           f"shape {disparity.shape}")
    nonocc = None
    if "nonocc" in f:
        nonocc = _single_channel(_read_raw(f["nonocc"], what="a mask PNG"), f["nonocc"]) == 255
    _check_shapes(entry, {"left": left, "right": right, "disparity": disparity, "nonocc": nonocc})
    meta = {"layout": "middlebury", "files": dict(f), "ndisp": _calib_int(f["calib"], "ndisp")}
    return StereoSample(entry.name, left, right, disparity, None, calib, meta,
                        nonoccluded_mask=nonocc)


def _calib_int(path: Path, key: str) -> int | None:
    """An optional integer ``key=value`` from a Middlebury calib.txt (e.g. ``ndisp``)."""
    match = re.search(rf"^\s*{key}\s*=\s*([0-9.]+)", path.read_text(errors="replace"), re.M)
    return int(float(match.group(1))) if match else None


def _scan_middlebury2006(folder: Path, prefix: str) -> list[_Entry]:
    _require(folder, ("left.png", "right.png", "true_disp.png"), "middlebury2006")
    files = {"left": folder / "left.png", "right": folder / "right.png",
             "disparity": folder / "true_disp.png"}
    return [_Entry(prefix or folder.name, files)]


def _load_middlebury2006(entry: _Entry) -> StereoSample:
    f = entry.files
    left, right = _read_image(f["left"]), _read_image(f["right"])
    raw = _read_raw(f["disparity"], what="an 8-bit disparity PNG")
    if raw.dtype != np.uint8:
        raise DatasetError(f"expected an 8-bit disparity PNG at {f['disparity']}, got {raw.dtype}")
    # Third size: the stored value is the disparity in px at this size (the full-size maps
    # store d / 3); 0 = unknown.
    disparity = _zero_is_unknown(_single_channel(raw, f["disparity"]))
    _check_shapes(entry, {"left": left, "right": right, "disparity": disparity})
    meta = {"layout": "middlebury2006", "files": dict(f)}
    return StereoSample(entry.name, left, right, disparity, None, None, meta)


def _scan_middlebury2003(folder: Path, prefix: str) -> list[_Entry]:
    stems = sorted({p.name[: -len(suffix)] for p in folder.iterdir()
                    for suffix in ("_LEFT.tif", "_RIGHT.tif", "_LEFT_GT.tif")
                    if p.name.endswith(suffix)})
    entries = []
    for stem in stems:
        _require(folder, (f"{stem}_LEFT.tif", f"{stem}_RIGHT.tif"), "middlebury2003")
        files = {"left": folder / f"{stem}_LEFT.tif", "right": folder / f"{stem}_RIGHT.tif"}
        if (folder / f"{stem}_LEFT_GT.tif").is_file():
            files["disparity"] = folder / f"{stem}_LEFT_GT.tif"
        if (folder / "Occlusion_LEFT.png").is_file() and len(stems) == 1:
            files["nonocc"] = folder / "Occlusion_LEFT.png"
        entries.append(_Entry(f"{prefix}/{stem}" if prefix else stem, files))
    return entries


def _load_middlebury2003(entry: _Entry) -> StereoSample:
    f = entry.files
    left, right = _read_image(f["left"]), _read_image(f["right"])
    disparity = None
    if "disparity" in f:
        raw = _read_raw(f["disparity"], what="a float32 disparity TIFF")
        if raw.dtype != np.float32 or raw.ndim != 2:
            raise DatasetError(f"expected a single-channel float32 disparity TIFF at "
                               f"{f['disparity']}, got {raw.dtype} of shape {raw.shape}")
        disparity = _zero_is_unknown(raw)
    nonocc = None
    if "nonocc" in f:
        nonocc = _single_channel(_read_raw(f["nonocc"], what="an occlusion PNG"), f["nonocc"]) > 0
    _check_shapes(entry, {"left": left, "right": right, "disparity": disparity, "nonocc": nonocc})
    meta = {"layout": "middlebury2003", "files": dict(f)}
    return StereoSample(entry.name, left, right, disparity, None, None, meta,
                        nonoccluded_mask=nonocc)


def _scan_kitti(folder: Path, prefix: str) -> list[_Entry]:
    _require(folder, ("image_2", "image_3"), "kitti")
    gt_dir = folder / "disp_occ_0"
    source = gt_dir if gt_dir.is_dir() else folder / "image_2"
    entries = []
    for path in sorted(source.glob("*.png")):
        frame = path.stem
        files: dict[str, Path] = {}
        for role, sub in (("left", "image_2"), ("right", "image_3")):
            files[role] = folder / sub / path.name
            if not files[role].is_file():
                raise DatasetError(f"expected {files[role]} in the kitti layout, got no such file")
        if gt_dir.is_dir():
            files["disparity"] = path
        if (folder / "disp_noc_0" / path.name).is_file():
            files["nonocc"] = folder / "disp_noc_0" / path.name
        calib_id = frame.split("_")[0]
        for sub in ("calib_cam_to_cam", "calib"):
            if (folder / sub / f"{calib_id}.txt").is_file():
                files["calib"] = folder / sub / f"{calib_id}.txt"
                break
        entries.append(_Entry(f"{prefix}/{frame}" if prefix else frame, files))
    if not entries:
        raise DatasetError(f"expected KITTI frames (*.png) in {source}, got none")
    return entries


def _read_kitti_calib(path: Path, image_size: tuple[int, int]) -> StereoCalibration:
    """KITTI ``P_rect_02``/``P_rect_03`` (2015) or ``P2``/``P3`` (2012) -> calibration."""
    rows: dict[str, np.ndarray] = {}
    for line in path.read_text(errors="replace").splitlines():
        key, sep, rest = line.partition(":")
        if sep:
            try:
                rows[key.strip()] = np.array(rest.split(), np.float64)
            except ValueError:
                continue  # e.g. calib_time: 09-Jan-2012 13:57:47
    for left_key, right_key in (("P_rect_02", "P_rect_03"), ("P2", "P3")):
        if left_key in rows and right_key in rows:
            break
    else:
        raise DatasetError(f"expected P_rect_02/P_rect_03 or P2/P3 in {path}, got keys "
                           f"{sorted(rows)}")
    if rows[left_key].size != 12 or rows[right_key].size != 12:
        raise DatasetError(f"expected 12 numbers in {left_key} and {right_key} of {path}, got "
                           f"{rows[left_key].size} and {rows[right_key].size}")
    P_left, P_right = rows[left_key].reshape(3, 4), rows[right_key].reshape(3, 4)
    f = P_left[0, 0]
    # P = K [I | t] with P[0, 3] = f t_x: the baseline is the difference of t_x.
    baseline_m = (P_left[0, 3] - P_right[0, 3]) / f
    if not (f > 0 and baseline_m > 0):
        raise DatasetError(f"expected a positive focal length and baseline from {path}, got "
                           f"f = {f} px, B = {baseline_m} m")
    return prerectified_calibration(P_left[:, :3].copy(), P_right[:, :3].copy(), baseline_m,
                                    image_size, source=f"KITTI calib {path.name}")


def _load_kitti(entry: _Entry) -> StereoSample:
    f = entry.files
    left, right = _read_image(f["left"]), _read_image(f["right"])
    disparity = read_kitti_disparity(f["disparity"]) if "disparity" in f else None
    nonocc = np.isfinite(read_kitti_disparity(f["nonocc"])) if "nonocc" in f else None
    _check_shapes(entry, {"left": left, "right": right, "disparity": disparity, "nonocc": nonocc})
    calib = _read_kitti_calib(f["calib"], (left.shape[1], left.shape[0])) if "calib" in f else None
    meta = {"layout": "kitti", "files": dict(f)}
    return StereoSample(entry.name, left, right, disparity, None, calib, meta,
                        nonoccluded_mask=nonocc)


_SCANNERS = {"rendered": _scan_rendered, "middlebury": _scan_middlebury,
             "middlebury2006": _scan_middlebury2006, "middlebury2003": _scan_middlebury2003,
             "kitti": _scan_kitti}
_LOADERS = {"rendered": _load_rendered, "middlebury": _load_middlebury,
            "middlebury2006": _load_middlebury2006, "middlebury2003": _load_middlebury2003,
            "kitti": _load_kitti}


def detect_layout(folder: str | os.PathLike) -> str | None:
    """Return the layout of one scene folder from the files it holds, or None.

    Parameters
    ----------
    folder : str or path-like
        A folder (not searched recursively).

    Returns
    -------
    str or None
        One of :data:`LAYOUTS`, decided by signature files: ``truth.json`` / ``depth.png`` /
        ``target_mask.png`` / ``ids.png`` (rendered), ``im0.png`` / ``calib.txt`` /
        ``disp0GT.pfm`` (middlebury), ``true_disp.png`` (middlebury2006), ``*_LEFT.tif``
        (middlebury2003), ``image_2/`` / ``image_3/`` / ``disp_occ_0/`` (kitti).
    """
    p = Path(folder)
    names = {child.name for child in p.iterdir()} if p.is_dir() else set()
    if names & {TRUTH_FILE, "depth.png", "target_mask.png", "ids.png"}:
        return "rendered"
    if names & {"im0.png", "calib.txt", "disp0GT.pfm"}:
        return "middlebury"
    if "true_disp.png" in names:
        return "middlebury2006"
    if any(n.endswith(("_LEFT.tif", "_RIGHT.tif", "_LEFT_GT.tif")) for n in names):
        return "middlebury2003"
    if any((p / n).is_dir() for n in names & {"image_2", "image_3", "disp_occ_0"}):
        return "kitti"
    return None


def open_dataset(path: str | os.PathLike) -> Dataset:
    """Open a dataset folder: one scene, or a folder whose sub-folders are scenes.

    Parameters
    ----------
    path : str or path-like
        A scene folder in one of :data:`LAYOUTS` (see the module docstring), or a folder
        of such scene folders (e.g. ``calib_data/scenes`` or ``middlebury2006/``); sub-folders
        without a recognised layout are ignored.

    Returns
    -------
    Dataset
        Samples named after their scene folder (and frame/stem where one folder holds
        several); nothing is read until a sample is accessed.

    Raises
    ------
    DatasetError
        If the folder is missing, no layout is recognised, sub-folders mix layouts, or a
        file required by the recognised layout is missing (the message names it).
    """
    root = Path(path)
    if not root.is_dir():
        raise DatasetError(f"expected a dataset folder at {root}, got "
                           f"{'a file' if root.exists() else 'no such folder'}")
    layout = detect_layout(root)
    if layout is not None:
        return Dataset(root, layout, _SCANNERS[layout](root, ""))
    found: dict[str, list[Path]] = {}
    for child in sorted(p for p in root.iterdir() if p.is_dir()):
        child_layout = detect_layout(child)
        if child_layout is not None:
            found.setdefault(child_layout, []).append(child)
    if not found:
        raise DatasetError(
            f"expected a dataset in one of the layouts {', '.join(LAYOUTS)} in {root} or its "
            "sub-folders (e.g. im0.png + im1.png + calib.txt, or left.png + right.png + "
            "true_disp.png), got none; see docs/metrics.md"
        )
    if len(found) > 1:
        detail = "; ".join(f"{k}: {', '.join(p.name for p in v)}" for k, v in sorted(found.items()))
        raise DatasetError(f"expected one layout in the sub-folders of {root}, got several "
                           f"({detail}); open each group separately")
    (layout, folders), = found.items()
    entries = [e for folder in folders for e in _SCANNERS[layout](folder, folder.name)]
    return Dataset(root, layout, entries)
