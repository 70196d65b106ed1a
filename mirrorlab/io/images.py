"""View images: PNG (sensor output) and multi-channel EXR (linear RGB, depth, region mask); any
image file OpenCV reads (:func:`read_image`, :data:`IMAGE_EXTENSIONS`)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError

__all__ = ["IMAGE_EXTENSIONS", "is_image_file", "read_image", "write_png", "read_png", "write_view_exr", "read_view_exr",
           "write_layer_exr", "read_layer_exr"]

#: File extensions (lower case, with the dot) of the formats ``cv2.imread`` reads: Windows bitmaps,
#: JPEG, JPEG 2000, PNG, WebP, AVIF, the portable image formats (PBM, PGM, PPM, PXM, PNM), PFM,
#: Sun rasters, TIFF, OpenEXR (read with the OpenEXR package where OpenCV's EXR codec is off, as it
#: is by default) and Radiance HDR.  Compare with ``Path.suffix.lower()`` (see :func:`is_image_file`).
IMAGE_EXTENSIONS: tuple[str, ...] = (
    ".bmp", ".dib", ".jpeg", ".jpg", ".jpe", ".jp2", ".png", ".webp", ".avif",
    ".pbm", ".pgm", ".ppm", ".pxm", ".pnm", ".pfm", ".sr", ".ras", ".tiff", ".tif", ".exr", ".hdr", ".pic",
)


def is_image_file(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a file with an image extension of :data:`IMAGE_EXTENSIONS` (any case)."""
    p = Path(path)
    return p.suffix.lower() in IMAGE_EXTENSIONS and p.is_file()


def write_png(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write an RGB (or grey) uint8/uint16 image atomically."""
    import cv2

    path = Path(path)
    data = img[..., ::-1] if img.ndim == 3 else img
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(data)):
            raise OSError(f"cannot write {path}")
    return path


def read_image(path: str | os.PathLike, grey: bool = False) -> np.ndarray:
    """An image file of any format ``cv2.imread`` reads, at its own bit depth: grey ``(H, W)``, RGB
    ``(H, W, 3)`` or RGBA ``(H, W, 4)`` (channels in that order, not OpenCV's BGR); ``grey``: RGB(A)
    converted to grey.  An EXR file OpenCV cannot read (its EXR codec is off by default) is read
    with OpenEXR (its ``R, G, B`` channels, float32).  Raises :class:`InputError` naming the file."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None and Path(path).suffix.lower() == ".exr" and Path(path).is_file():
        img = read_view_exr(path).get("rgb")
        if img is not None:
            img = img[..., ::-1]  # as OpenCV's BGR, turned back below
    if img is None:
        raise InputError("cannot read image", source=str(path))
    if img.ndim == 3:
        img = img[..., [2, 1, 0, 3]] if img.shape[2] == 4 else img[..., ::-1]
        if grey:
            img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    return img


def read_png(path: str | os.PathLike, grey: bool = False) -> np.ndarray:
    """:func:`read_image` (the name older callers use; it reads any format, not only PNG)."""
    return read_image(path, grey)


def write_view_exr(path: str | os.PathLike, rgb: np.ndarray, maps: Mapping[str, np.ndarray] | None = None,
                   meta: Mapping[str, str] | None = None) -> Path:
    """Channels ``R, G, B`` (half, linear radiance), ``depth`` (float32, mm), ``mask`` (half codes)."""
    import OpenEXR

    path = Path(path)
    ch: dict[str, Any] = {c: np.ascontiguousarray(rgb[..., i], dtype=np.float16) for i, c in enumerate("RGB")}
    for k, v in (maps or {}).items():
        ch[k] = np.ascontiguousarray(v, dtype=np.float16 if v.dtype == np.uint8 else np.float32)
    header: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                              "mirrorlab_schema": "mirrorlab.view-exr/1"}
    for k, v in (meta or {}).items():
        header[f"mirrorlab_{k}"] = str(v)
    with atomic_path(path) as tmp, OpenEXR.File(header, ch) as f:
        f.write(str(tmp))
    return path


def write_layer_exr(path: str | os.PathLike, rgb: np.ndarray, meta: Mapping[str, str] | None = None) -> Path:
    """Channels ``R, G, B`` in float32 (linear radiance exactly as rendered: a dataset's layers are read back
    bit for bit, so an image synthesised from them through the sensor model is the one the renderer made)."""
    import OpenEXR

    path = Path(path)
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"a layer is (H, W, 3) RGB, not {rgb.shape}")
    ch = {c: np.ascontiguousarray(rgb[..., i], dtype=np.float32) for i, c in enumerate("RGB")}
    header: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage,
                              "mirrorlab_schema": "mirrorlab.layer-exr/1"}
    for k, v in (meta or {}).items():
        header[f"mirrorlab_{k}"] = str(v)
    with atomic_path(path) as tmp, OpenEXR.File(header, ch) as f:
        f.write(str(tmp))
    return path


def read_layer_exr(path: str | os.PathLike) -> np.ndarray:
    """The ``(H, W, 3)`` float32 radiance :func:`write_layer_exr` wrote."""
    rgb = read_view_exr(path).get("rgb")
    if rgb is None:
        raise InputError("no R, G, B channels", source=str(path))
    return rgb


def read_view_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    import OpenEXR

    """``{"rgb": (H, W, 3) float32, "depth": (H, W) float32 mm, "mask": (H, W) uint8, ...}``."""
    try:
        with OpenEXR.File(str(path)) as f:
            ch = {k: np.array(v.pixels) for k, v in f.channels().items()}
    except Exception as e:  # noqa: BLE001
        raise InputError(f"cannot read EXR: {e}", source=str(path)) from e
    out: dict[str, np.ndarray] = {}
    if "RGB" in ch:
        out["rgb"] = ch.pop("RGB").astype(np.float32)
    elif all(c in ch for c in "RGB"):
        out["rgb"] = np.stack([ch.pop(c) for c in "RGB"], axis=-1).astype(np.float32)
    if "mask" in ch:
        out["mask"] = np.rint(ch.pop("mask")).astype(np.uint8)
    out.update({k: v.astype(np.float32) for k, v in ch.items()})
    return out
