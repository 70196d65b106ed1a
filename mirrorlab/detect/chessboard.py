"""Checkerboard corners in catadioptric images (OpenCV), as values with reasons, never exceptions.

Boards seen in a convex mirror are small and curved.  The detector locates the board with
``findChessboardCornersSB`` (exhaustive) on the image, falling back to the classic
``findChessboardCorners``; it then refines on a crop around the board, upscaled (3x), with
``findChessboardCornersSB`` in accuracy mode, keeping the refined corners only when they match
the located ones one to one, else refining with ``cornerSubPix``.  Corners are in OpenCV's pixel
convention (centre of the top-left pixel is (0, 0)), ``rows`` lines of ``cols`` corners, in the
order OpenCV numbers them (it may start from either end of the board).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BoardDetection", "detect_board"]


@dataclass(frozen=True, eq=False)
class BoardDetection:
    """Result of :func:`detect_board`: ``corners_px`` ``(rows * cols, 2)`` or ``None`` with a ``reason``."""

    found: bool
    pattern: tuple[int, int]
    corners_px: np.ndarray | None
    method: str
    reason: str | None
    seconds: float

    def to_dict(self) -> dict[str, Any]:
        return {"found": self.found, "pattern": list(self.pattern), "method": self.method, "reason": self.reason,
                "seconds": self.seconds,
                "corners_px": None if self.corners_px is None else self.corners_px.tolist()}


def _u8(img: np.ndarray) -> np.ndarray:
    import cv2

    a = np.asarray(img)
    if a.ndim == 3:
        a = cv2.cvtColor(np.ascontiguousarray(a[..., :3]), cv2.COLOR_RGB2GRAY)
    if a.dtype != np.uint8:
        a = np.clip(a.astype(float) * (255.0 / max(float(a.max()), 1e-9)) if a.max() > 255 or a.max() <= 1.0 else a, 0, 255)
        a = a.astype(np.uint8)
    return np.ascontiguousarray(a)


def find_corners_sb(img: np.ndarray, cols: int, rows: int, accuracy: bool = True) -> np.ndarray | None:
    """OpenCV's ``findChessboardCornersSB`` (exhaustive; ``accuracy``: its accuracy flag) on a uint8
    image: ``(rows * cols, 2)`` corners, rows of ``cols`` corners, or None (see :func:`_sb`)."""
    return _sb(img, cols, rows, accuracy)


def _sb(img: np.ndarray, cols: int, rows: int, accuracy: bool) -> np.ndarray | None:
    """SB corners as ``(rows * cols, 2)`` (either orientation of the pattern), or None."""
    import cv2

    flags = cv2.CALIB_CB_EXHAUSTIVE | (cv2.CALIB_CB_ACCURACY if accuracy else 0)
    ok, c = cv2.findChessboardCornersSB(img, (cols, rows), flags=flags)
    if ok:
        return c.reshape(-1, 2).astype(float)
    if cols != rows:
        ok, c = cv2.findChessboardCornersSB(img, (rows, cols), flags=flags)
        if ok:  # found as cols lines of rows corners: transpose to rows lines of cols corners
            return c.reshape(cols, rows, 2).transpose(1, 0, 2).reshape(-1, 2).astype(float)
    return None


def _classic(img: np.ndarray, cols: int, rows: int) -> np.ndarray | None:
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    for pat, transpose in (((cols, rows), False), ((rows, cols), True)):
        ok, c = cv2.findChessboardCorners(img, pat, flags=flags)
        if ok:
            c = c.reshape(-1, 2).astype(float)
            return c.reshape(cols, rows, 2).transpose(1, 0, 2).reshape(-1, 2) if transpose else c
        if cols == rows:
            break
    return None


def _spacing(c: np.ndarray, cols: int, rows: int) -> float:
    g = c.reshape(rows, cols, 2)
    d = np.concatenate([np.linalg.norm(np.diff(g, axis=0), axis=-1).ravel(), np.linalg.norm(np.diff(g, axis=1), axis=-1).ravel()])
    return float(np.median(d))


def _unwrap_locate(img: np.ndarray, cols: int, rows: int, centre: tuple[float, float] | None,
                   radii: tuple[float, float] | None, n_angle: int = 2048) -> np.ndarray | None:
    """Locate the board on a polar unwrapping of the image about ``centre`` (px).

    A board near the rim of a convex mirror is curved and sheared in the image; along the
    mirror's azimuth and radius it is close to a plain perspective view, which the detectors
    handle.  Returns corner pixels in the original image (row-major), or None.
    """
    import cv2

    H, W = img.shape[:2]
    cx, cy = centre if centre is not None else ((W - 1) / 2.0, (H - 1) / 2.0)
    r0, r1 = radii if radii is not None else (0.05 * min(W, H), 0.5 * np.hypot(W, H))
    n_r = int(np.ceil(r1 - r0))
    th = 2 * np.pi * np.arange(n_angle) / n_angle
    rr = r0 + np.arange(n_r)
    # panorama rows = radius (outwards), columns = azimuth; wrap 10 % so a board across 0 stays whole
    ext = int(0.1 * n_angle)
    thx = np.concatenate([th, th[:ext] + 2 * np.pi])
    mx = (cx + rr[:, None] * np.cos(thx)[None]).astype(np.float32)
    my = (cy + rr[:, None] * np.sin(thx)[None]).astype(np.float32)
    pano = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderValue=0)
    for flip in (False, True):
        p = pano[::-1] if flip else pano
        c = _sb(p, cols, rows, accuracy=False)
        if c is None:
            c = _classic(p, cols, rows)
        if c is None:
            continue
        u, v = c[:, 0], c[:, 1]
        v = (p.shape[0] - 1 - v) if flip else v
        ang = 2 * np.pi * u / n_angle
        rad = r0 + v
        return np.stack([cx + rad * np.cos(ang), cy + rad * np.sin(ang)], axis=-1)
    return None


def detect_board(image: np.ndarray, pattern: tuple[int, int], upscale: int = 3,
                 locate_max_px: int | None = 1600, unwrap: bool | str = True,
                 centre: tuple[float, float] | None = None,
                 radii: tuple[float, float] | None = None) -> BoardDetection:
    """Find a ``pattern = (cols, rows)`` inner-corner checkerboard in ``image`` (grey or RGB).

    ``locate_max_px``: images larger than this are searched at a reduced size first (the search
    is what costs: 2.5 s for a 2592x1944 frame at full size); the refinement always runs at full
    resolution.  If the reduced search finds nothing, the full-size image is searched.
    ``unwrap``: when the image detectors find nothing, locate the board on a polar unwrapping
    about ``centre`` (default: the image centre) between ``radii`` (px) and refine the mapped
    corners with cornerSubPix in the image; ``"only"`` goes straight to the unwrapping (tests).
    """
    import cv2

    t0 = time.perf_counter()
    cols, rows = (int(v) for v in pattern)
    img = _u8(image)
    coarse, method = None, "sb"
    big = max(img.shape[:2])
    if locate_max_px and big > locate_max_px:
        f = locate_max_px / big
        small = cv2.resize(img, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        c = _sb(small, cols, rows, accuracy=False)
        if c is not None:
            coarse, method = (c + 0.5) / f - 0.5, f"sb@{f:.2f}"
    if unwrap == "only":
        coarse, method = None, "unwrap"
    else:
        if coarse is None:
            coarse, method = _sb(img, cols, rows, accuracy=False), "sb"
        if coarse is None:
            coarse, method = _classic(img, cols, rows), "classic"
    if coarse is None and unwrap:
        c = _unwrap_locate(img, cols, rows, centre, radii)
        if c is not None:
            sp = _spacing(c, cols, rows)
            w = int(np.clip(sp / 3.0, 2, 15))
            ref = cv2.cornerSubPix(img.astype(np.float32), c.astype(np.float32).reshape(-1, 1, 2), (w, w), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)).reshape(-1, 2)
            return BoardDetection(True, (cols, rows), ref.astype(float), "unwrap+subpix", None, time.perf_counter() - t0)
    if coarse is None:
        return BoardDetection(False, (cols, rows), None, "none", f"no {cols}x{rows} board found by "
                              "findChessboardCornersSB or findChessboardCorners" + (", nor on a polar unwrapping of "
                              "the image" if unwrap else ""), time.perf_counter() - t0)
    sp = _spacing(coarse, cols, rows)
    pad = int(np.ceil(2.0 * sp + 10))
    x0, y0 = np.maximum(np.floor(coarse.min(0)).astype(int) - pad, 0)
    x1 = min(img.shape[1], int(np.ceil(coarse[:, 0].max())) + pad + 1)
    y1 = min(img.shape[0], int(np.ceil(coarse[:, 1].max())) + pad + 1)
    crop = cv2.resize(img[y0:y1, x0:x1], None, fx=upscale, fy=upscale, interpolation=cv2.INTER_CUBIC)
    fine = _sb(crop, cols, rows, accuracy=True)
    if fine is not None:
        fine = (fine + 0.5) / upscale - 0.5 + [x0, y0]  # pixel centres of the upscaled crop
        d = np.linalg.norm(fine[:, None, :] - coarse[None], axis=2)
        j = d.argmin(axis=1)
        if len(set(j.tolist())) == len(coarse) and d[np.arange(len(j)), j].max() < 0.35 * sp:
            out = np.empty_like(coarse)
            out[j] = fine  # keep the located corners' numbering
            return BoardDetection(True, (cols, rows), out, f"{method}+crop{upscale}x", None, time.perf_counter() - t0)
    w = int(np.clip(sp / 3.0, 2, 15))
    ref = cv2.cornerSubPix(img.astype(np.float32), coarse.astype(np.float32).reshape(-1, 1, 2), (w, w), (-1, -1),
                           (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)).reshape(-1, 2)
    return BoardDetection(True, (cols, rows), ref.astype(float), f"{method}+subpix", None, time.perf_counter() - t0)
