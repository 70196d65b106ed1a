"""View images: PNG (sensor output) and multi-channel EXR (linear RGB, depth, region mask)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError

__all__ = ["write_png", "read_png", "write_view_exr", "read_view_exr"]


def write_png(path: str | os.PathLike, img: np.ndarray) -> Path:
    """Write an RGB (or grey) uint8/uint16 image atomically."""
    import cv2

    path = Path(path)
    data = img[..., ::-1] if img.ndim == 3 else img
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), np.ascontiguousarray(data)):
            raise OSError(f"cannot write {path}")
    return path


def read_png(path: str | os.PathLike, grey: bool = False) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError("cannot read image", source=str(path))
    if img.ndim == 3:
        img = img[..., ::-1]
        if grey:
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
    return img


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
