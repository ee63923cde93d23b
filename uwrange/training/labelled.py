"""A user's labelled images for ``uwrange train``: mask PNGs, COCO JSON or LabelMe polygons.

Three annotation formats, each turned into one binary target mask per image (the image's size):

- ``png``: MASKS is a folder of masks matched to the images by file stem (``a.jpg`` takes
  ``a.png`` or ``a_mask.png``, any image suffix); non-zero = target.
- ``coco``: MASKS is a COCO instances JSON (``images``, ``annotations``, ``categories``);
  images are matched by ``file_name`` (its base name); polygon segmentations are filled with
  ``cv2.fillPoly`` and uncompressed RLE is decoded; annotations of the chosen categories
  (default: all) are the target.
- ``labelme``: MASKS is a folder of LabelMe JSON files matched by stem; ``polygon`` and
  ``rectangle`` shapes of the chosen labels (default: all) are filled.

``auto`` picks ``coco`` for a JSON file, ``labelme`` for a folder with JSON files and ``png``
for a folder with images.

Everything is checked before training starts, and every problem is one clear line: no
images, an image without a mask, a mask of another size than its image, masks that are all
empty (nothing to learn), an unknown format or unreadable annotations. A single empty mask is
allowed: it is a negative example (an image without the target), counted in the card.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import DatasetError
from uwrange.io.images import read_image
from uwrange.segment.files import IMAGE_SUFFIXES

__all__ = ["ANNOTATION_FORMATS", "LabelledSet", "load_labelled", "detect_format",
           "rasterise_polygons"]

#: ``--format`` choices.
ANNOTATION_FORMATS = ("auto", "png", "coco", "labelme")


@dataclass(frozen=True)
class LabelledSet:
    """Images and their binary target masks.

    Attributes
    ----------
    names : tuple of str
        Image file names (the split and the card refer to them).
    images : tuple of numpy.ndarray
        ``(H, W, 3)`` uint8 BGR, each at its own size.
    masks : tuple of numpy.ndarray
        ``(H, W)`` bool, the image's size.
    format : str
        The annotation format read.
    source : str
        The masks' path.
    """

    names: tuple[str, ...]
    images: tuple[np.ndarray, ...]
    masks: tuple[np.ndarray, ...]
    format: str
    source: str

    @property
    def positives(self) -> int:
        """Images whose mask has target pixels."""
        return sum(bool(m.any()) for m in self.masks)


def _images_in(folder: Path) -> list[Path]:
    if not folder.is_dir():
        raise DatasetError(f"expected IMAGES to be a folder of images, got {folder}, which "
                           f"{'is a file' if folder.exists() else 'does not exist'}")
    found = sorted(f for f in folder.iterdir() if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
    if not found:
        raise DatasetError(f"expected images ({', '.join(IMAGE_SUFFIXES)}) in {folder}, got none")
    return found


def detect_format(masks: Path) -> str:
    """``coco`` (a JSON file), ``labelme`` (a folder of JSON files) or ``png`` (a folder of images).

    Raises
    ------
    DatasetError
        The path does not exist, or holds neither JSON files nor images.
    """
    if masks.is_file():
        if masks.suffix.lower() == ".json":
            return "coco"
        raise DatasetError(f"expected MASKS to be a folder of mask PNGs or LabelMe JSON files, or "
                           f"a COCO .json file, got the file {masks}")
    if not masks.is_dir():
        raise DatasetError(f"expected MASKS (a folder or a COCO .json file), got {masks}, which "
                           "does not exist")
    files = [f for f in masks.iterdir() if f.is_file()]
    if any(f.suffix.lower() == ".json" for f in files):
        return "labelme"
    if any(f.suffix.lower() in IMAGE_SUFFIXES for f in files):
        return "png"
    raise DatasetError(f"expected mask images or LabelMe .json files in {masks}, got neither; "
                       "name the format with --format png|coco|labelme")


def rasterise_polygons(polygons: Sequence[Sequence[float]], size_wh: tuple[int, int]) -> np.ndarray:
    """Fill polygons ``[x0, y0, x1, y1, ...]`` (pixel coordinates) into a ``(H, W)`` bool mask.

    Uses ``cv2.fillPoly`` with 8 fractional bits (sub-pixel vertices, nearest pixel centres).
    """
    w, h = size_wh
    canvas = np.zeros((h, w), np.uint8)
    shift = 8
    pts = []
    for poly in polygons:
        xy = np.asarray(poly, np.float64).reshape(-1, 2)
        if len(xy) >= 3:
            pts.append(np.round(xy * (1 << shift)).astype(np.int32))
    if pts:
        cv2.fillPoly(canvas, pts, 1, lineType=cv2.LINE_8, shift=shift)
    return canvas.astype(bool)


def _read_json(path: Path, what: str) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"expected {what} at {path} as readable JSON, got "
                           f"{str(exc).splitlines()[0]}") from exc


def _png_masks(images: list[Path], masks: Path) -> list[np.ndarray]:
    by_stem: dict[str, Path] = {}
    for f in sorted(masks.iterdir()):
        if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES:
            by_stem.setdefault(f.stem, f)
    out = []
    for img in images:
        m = by_stem.get(img.stem) or by_stem.get(img.stem + "_mask")
        if m is None:
            raise DatasetError(f"expected a mask for every image, got none for {img.name} in "
                               f"{masks} (masks are matched by file stem: {img.stem}.png or "
                               f"{img.stem}_mask.png)")
        out.append(read_image(m, mode="gray", what="a mask image (non-zero = target)",
                              error=DatasetError) > 0)
    return out


def _coco_masks(images: list[Path], masks: Path, sizes: list[tuple[int, int]],
                categories: Sequence[str] | None) -> list[np.ndarray]:
    doc = _read_json(masks, "a COCO annotation file")
    if not isinstance(doc, dict) or not isinstance(doc.get("images"), list) \
            or not isinstance(doc.get("annotations"), list):
        raise DatasetError(f"expected a COCO JSON with 'images' and 'annotations' lists at {masks}, "
                           "got another structure")
    cats = {c.get("id"): c.get("name") for c in doc.get("categories", []) if isinstance(c, dict)}
    wanted = None
    if categories:
        unknown = sorted(set(categories) - set(cats.values()))
        if unknown:
            raise DatasetError(f"expected categories of {masks} in {sorted(map(str, cats.values()))}, "
                               f"got unknown {unknown}")
        wanted = {i for i, n in cats.items() if n in categories}
    by_name = {}
    for entry in doc["images"]:
        if isinstance(entry, dict) and "file_name" in entry and "id" in entry:
            by_name[Path(str(entry["file_name"])).name] = entry
    anns: dict[object, list[dict]] = {}
    for a in doc["annotations"]:
        if isinstance(a, dict) and (wanted is None or a.get("category_id") in wanted):
            anns.setdefault(a.get("image_id"), []).append(a)
    out = []
    for img, (w, h) in zip(images, sizes):
        entry = by_name.get(img.name)
        if entry is None:
            raise DatasetError(f"expected an entry for every image in {masks}, got none for "
                               f"{img.name} (matched by file_name)")
        if (entry.get("width"), entry.get("height")) not in ((w, h), (None, None)):
            raise DatasetError(f"expected {img.name} of {entry.get('width')}x{entry.get('height')} "
                               f"px as {masks} says, got {w}x{h}")
        mask = np.zeros((h, w), bool)
        for a in anns.get(entry["id"], []):
            seg = a.get("segmentation")
            if isinstance(seg, list):
                mask |= rasterise_polygons(seg, (w, h))
            elif isinstance(seg, dict) and isinstance(seg.get("counts"), list):
                mask |= _decode_rle(seg, (w, h), img.name)
            else:
                raise DatasetError(f"expected polygon or uncompressed-RLE segmentations in {masks}, "
                                   f"got {type(seg).__name__} for {img.name} (compressed RLE: "
                                   "convert to polygons or mask PNGs)")
        out.append(mask)
    return out


def _decode_rle(seg: dict, size_wh: tuple[int, int], name: str) -> np.ndarray:
    """COCO uncompressed RLE: alternating runs of 0 and 1 in column-major order."""
    w, h = size_wh
    if list(seg.get("size", [h, w])) != [h, w]:
        raise DatasetError(f"expected RLE size [{h}, {w}] for {name}, got {seg.get('size')}")
    counts = np.asarray(seg["counts"], np.int64)
    if counts.sum() != w * h or (counts < 0).any():
        raise DatasetError(f"expected RLE counts summing to {w * h} for {name}, got {counts.sum()}")
    values = np.zeros(len(counts), bool)
    values[1::2] = True
    return np.repeat(values, counts).reshape(w, h).T


def _labelme_masks(images: list[Path], masks: Path, sizes: list[tuple[int, int]],
                   labels: Sequence[str] | None) -> list[np.ndarray]:
    by_stem = {f.stem: f for f in masks.iterdir() if f.is_file() and f.suffix.lower() == ".json"}
    out = []
    for img, (w, h) in zip(images, sizes):
        f = by_stem.get(img.stem)
        if f is None:
            raise DatasetError(f"expected a LabelMe JSON for every image, got none for {img.name} "
                               f"in {masks} (matched by file stem: {img.stem}.json)")
        doc = _read_json(f, "a LabelMe annotation")
        if not isinstance(doc, dict) or not isinstance(doc.get("shapes"), list):
            raise DatasetError(f"expected a LabelMe JSON with a 'shapes' list at {f}, got another "
                               "structure")
        if (doc.get("imageWidth"), doc.get("imageHeight")) not in ((w, h), (None, None)):
            raise DatasetError(f"expected {img.name} of {doc.get('imageWidth')}x"
                               f"{doc.get('imageHeight')} px as {f.name} says, got {w}x{h}")
        polys = []
        for s in doc["shapes"]:
            if labels and s.get("label") not in labels:
                continue
            kind = s.get("shape_type") or "polygon"
            pts = np.asarray(s.get("points", []), np.float64).reshape(-1, 2)
            if kind == "rectangle" and len(pts) == 2:
                (x0, y0), (x1, y1) = pts
                pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
            elif kind != "polygon":
                raise DatasetError(f"expected polygon or rectangle shapes in {f}, got "
                                   f"{kind!r}; convert it to a polygon")
            polys.append(pts.ravel())
        out.append(rasterise_polygons(polys, (w, h)))
    return out


def load_labelled(images_dir: str | Path, masks: str | Path, *, fmt: str = "auto",
                  classes: Sequence[str] | None = None) -> LabelledSet:
    """Read a labelled set and check it (see the module docstring).

    Parameters
    ----------
    images_dir : str or Path
        Folder of images.
    masks : str or Path
        Folder of mask PNGs or LabelMe JSON files, or a COCO JSON file.
    fmt : {"auto", "png", "coco", "labelme"}, optional
    classes : sequence of str, optional
        COCO categories / LabelMe labels that are the target (default: all).

    Returns
    -------
    LabelledSet

    Raises
    ------
    DatasetError
        Any of the problems listed in the module docstring (one line naming the file).
    """
    images_dir, masks = Path(images_dir), Path(masks)
    if fmt not in ANNOTATION_FORMATS:
        raise DatasetError(f"expected an annotation format in {', '.join(ANNOTATION_FORMATS)}, got "
                           f"{fmt!r}")
    files = _images_in(images_dir)
    if len(files) < 2:
        raise DatasetError(f"expected at least 2 labelled images (one to train on, one held out), "
                           f"got {len(files)} in {images_dir}")
    if fmt == "auto":
        fmt = detect_format(masks)
    elif fmt == "coco" and not masks.is_file():
        raise DatasetError(f"expected a COCO .json file for --format coco, got {masks}")
    elif fmt in ("png", "labelme") and not masks.is_dir():
        raise DatasetError(f"expected a folder of {'mask images' if fmt == 'png' else 'LabelMe JSON files'} "
                           f"for --format {fmt}, got {masks}")
    images = [read_image(f, what="a training image", error=DatasetError) for f in files]
    sizes = [(im.shape[1], im.shape[0]) for im in images]
    if fmt == "png":
        mask_list = _png_masks(files, masks)
    elif fmt == "coco":
        mask_list = _coco_masks(files, masks, sizes, classes)
    else:
        mask_list = _labelme_masks(files, masks, sizes, classes)
    for f, (w, h), m in zip(files, sizes, mask_list):
        if m.shape != (h, w):
            raise DatasetError(f"expected the mask of {f.name} at the image's size {w}x{h}, got "
                               f"{m.shape[1]}x{m.shape[0]}")
    if not any(m.any() for m in mask_list):
        raise DatasetError(f"expected target pixels in at least one mask, got {len(mask_list)} empty "
                           f"masks in {masks} (non-zero = target; for COCO/LabelMe check the "
                           "category names)")
    return LabelledSet(tuple(f.name for f in files), tuple(images), tuple(mask_list), fmt, str(masks))
