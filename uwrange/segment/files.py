"""The segmenter alone on image files: find the images, segment, describe the blobs, write.

What ``uwrange segment IMAGE_OR_DIR...`` runs, for checking a model on one's own footage
before a dive. Every image is segmented at its own size (the model resizes its input and the
mask is brought back to the image's size); per image the result is the share of target
pixels and, per 8-connected blob, its bounding box, pixel count and mean confidence (the
softmax probability of the target class, averaged over the blob's pixels).

Bad input fails before anything is written: the image list is collected and every image is
decoded once (:func:`check_images`) before the first output appears, so a run with an
unreadable image, a folder without images or two inputs whose outputs would share a name
writes nothing. Outputs are ``<stem>_mask.png`` (0/255, the image's size) and
``<stem>_overlay.jpg``; each is written atomically, so an existing file of the same name is
replaced whole and no other file in the folder is touched.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import ImageError, InputError
from uwrange.io.atomic import atomic_write
from uwrange.io.formats import write_mask_png
from uwrange.io.images import read_image
from uwrange.segment.masks import split_targets
from uwrange.viz.overlay import draw_overlay

__all__ = ["IMAGE_SUFFIXES", "BlobReport", "ImageReport", "collect_images", "check_images",
           "describe_blobs", "write_segment_outputs", "segment_files"]

#: File suffixes taken as images when a folder is given (lower case; matched case-blind).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")

#: JPEG quality of the overlay (a picture for people; the mask PNG is the exact output).
_OVERLAY_JPEG_QUALITY = 90


@dataclass(frozen=True)
class BlobReport:
    """One 8-connected target blob of an image.

    Attributes
    ----------
    id : int
        1-based, blobs ordered by decreasing ``pixels`` (as :func:`split_targets`).
    bbox : tuple of int
        ``(x, y, w, h)`` in pixels of the image.
    pixels : int
        Pixels in the blob.
    mean_confidence : float
        Mean target probability over the blob's pixels, in [0, 1].
    """

    id: int
    bbox: tuple[int, int, int, int]
    pixels: int
    mean_confidence: float

    def to_dict(self) -> dict:
        return {"id": self.id, "bbox": list(self.bbox), "pixels": self.pixels,
                "mean_confidence": round(self.mean_confidence, 4)}


@dataclass(frozen=True)
class ImageReport:
    """The segmentation of one image file.

    Attributes
    ----------
    image : Path
        The input file.
    width, height : int
        Its size in pixels.
    target_fraction : float
        Share of the image's pixels marked target, in [0, 1].
    blobs : tuple of BlobReport
    segment_ms : float
        Segmenter time (pre-processing, inference, post-processing).
    mask_path, overlay_path : Path or None
        The written outputs (None when nothing was written).
    """

    image: Path
    width: int
    height: int
    target_fraction: float
    blobs: tuple[BlobReport, ...]
    segment_ms: float
    mask_path: Path | None = None
    overlay_path: Path | None = None

    def to_dict(self) -> dict:
        """The JSON line of ``uwrange segment --json``."""
        doc = {"image": str(self.image), "width": self.width, "height": self.height,
               "target_fraction": round(self.target_fraction, 6),
               "blobs": [b.to_dict() for b in self.blobs],
               "segment_ms": round(self.segment_ms, 1)}
        if self.mask_path is not None:
            doc["mask"] = str(self.mask_path)
            doc["overlay"] = str(self.overlay_path)
        return doc


def collect_images(paths: Sequence[str | Path]) -> list[Path]:
    """The image files named by ``paths``: files as given, folders expanded (sorted, not recursive).

    Parameters
    ----------
    paths : sequence of str or Path
        Image files and/or folders of images (suffixes :data:`IMAGE_SUFFIXES`).

    Returns
    -------
    list of Path
        In the order given, each folder's images sorted by name; no file twice.

    Raises
    ------
    InputError
        No path given, a path does not exist, or a folder holds no image.
    """
    if not paths:
        raise InputError("expected at least one image or folder of images, got none")
    out: list[Path] = []
    for raw in paths:
        p = Path(raw)
        if p.is_dir():
            found = sorted(f for f in p.iterdir()
                           if f.is_file() and f.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise InputError(f"expected images ({', '.join(IMAGE_SUFFIXES)}) in folder {p}, "
                                 "got none")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise InputError(f"expected an image file or a folder, got {p}, which does not exist")
    seen: set[Path] = set()
    unique = []
    for f in out:
        key = f.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(f)
    return unique


def _output_names(images: Sequence[Path]) -> list[str]:
    """``<stem>`` per image; two images with one stem would overwrite each other's outputs."""
    stems = [f.stem for f in images]
    by_stem: dict[str, Path] = {}
    for f, stem in zip(images, stems):
        if stem in by_stem:
            raise InputError(f"expected input images with distinct names, got {by_stem[stem]} and "
                             f"{f}: both would write {stem}_mask.png; segment them into different "
                             "--out folders")
        by_stem[stem] = f
    return stems


def check_images(images: Sequence[Path]) -> None:
    """Decode every image once, so that a bad one fails the run before anything is written.

    Raises
    ------
    ImageError
        An image cannot be read or decoded (the message names it).
    InputError
        Two images would write outputs of the same name.
    """
    _output_names(images)
    for f in images:
        read_image(f, what="an image to segment")


def describe_blobs(mask: np.ndarray, probability: np.ndarray) -> tuple[BlobReport, ...]:
    """Bounding box, pixel count and mean probability of every 8-connected blob of ``mask``.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool.
    probability : numpy.ndarray
        ``(H, W)`` target probability.

    Returns
    -------
    tuple of BlobReport
        Largest blob first.

    Raises
    ------
    InputError
        The mask is not 2-D, or the two arrays differ in shape.
    """
    probability = np.asarray(probability, np.float64)
    if probability.shape != np.shape(mask):
        raise InputError(f"expected a probability map of the mask's shape {np.shape(mask)}, got "
                         f"{probability.shape}")
    return tuple(BlobReport(t.id, t.bbox, t.area_px, float(probability[t.mask].mean()))
                 for t in split_targets(mask))


def write_segment_outputs(out_dir: str | Path, stem: str, image: np.ndarray, mask: np.ndarray,
                          blobs: Sequence[BlobReport], *, title: str | None = None
                          ) -> tuple[Path, Path]:
    """Write ``<stem>_mask.png`` (0/255) and ``<stem>_overlay.jpg`` into ``out_dir``, atomically.

    Returns
    -------
    mask_path, overlay_path : Path

    Raises
    ------
    InputError
        The folder cannot be created or a file cannot be written.
    """
    out_dir = Path(out_dir)
    mask_path = write_mask_png(out_dir / f"{stem}_mask.png", mask)
    targets = split_targets(mask)
    overlay = draw_overlay(image, [t.mask for t in targets],
                           [f"{b.id}: p {b.mean_confidence:.2f}" for b in blobs], title=title)
    ok, encoded = cv2.imencode(".jpg", overlay, [cv2.IMWRITE_JPEG_QUALITY, _OVERLAY_JPEG_QUALITY])
    if not ok:  # pragma: no cover - OpenCV encodes every uint8 BGR image
        raise InputError(f"expected OpenCV to encode a JPEG for {stem}, got a failure")
    overlay_path = out_dir / f"{stem}_overlay.jpg"
    with atomic_write(overlay_path) as handle:
        handle.write(encoded.tobytes())
    return mask_path, overlay_path


def segment_files(paths: Sequence[str | Path], segmenter, classes: str | Sequence[str], *,
                  out_dir: str | Path | None = None, min_area_px: int = 0
                  ) -> Iterator[ImageReport]:
    """Segment image files one by one (see the module docstring).

    Parameters
    ----------
    paths : sequence of str or Path
        Images and folders of images.
    segmenter : Segmenter
        The model (:class:`uwrange.segment.onnx.Segmenter`).
    classes : str or sequence of str
        Target classes of the model.
    out_dir : str or Path, optional
        Write each image's mask and overlay here (created if missing); None writes nothing.
    min_area_px : int, optional
        Blobs smaller than this (pixels at the image's size) are dropped.

    Yields
    ------
    ImageReport
        One per image, in the order of :func:`collect_images`.

    Raises
    ------
    InputError
        Bad paths, an unknown class, a negative ``min_area_px`` or names that collide: raised
        before the first image is segmented.
    ImageError
        An image that cannot be decoded: raised before anything is written.
    ModelError
        The model fails at run time.
    """
    images = collect_images(paths)
    segmenter.card.class_ids(classes)  # an unknown class fails before any work
    if min_area_px < 0:
        raise InputError(f"expected min_area_px >= 0, got {min_area_px}")
    stems = _output_names(images)
    if out_dir is not None and Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise InputError(f"expected --out to be a folder, got the file {out_dir}")
    # Every image is decoded once before the first result: a bad one fails the whole run
    # before any line is printed or any file written.
    check_images(images)
    title = segmenter.model_path.name
    for f, stem in zip(images, stems):
        image = read_image(f, what="an image to segment")
        if image.ndim != 3:  # pragma: no cover - read_image(mode="color") returns BGR
            raise ImageError(f"expected a colour image at {f}, got shape {image.shape}")
        res = segmenter.target_scores(image, classes, min_area_px=min_area_px)
        blobs = describe_blobs(res.mask, res.probability)
        height, width = image.shape[:2]
        mask_path = overlay_path = None
        if out_dir is not None:
            mask_path, overlay_path = write_segment_outputs(out_dir, stem, image, res.mask, blobs,
                                                            title=title)
        yield ImageReport(image=f, width=width, height=height,
                          target_fraction=float(res.mask.mean()), blobs=blobs,
                          segment_ms=res.timing.total_ms, mask_path=mask_path,
                          overlay_path=overlay_path)
