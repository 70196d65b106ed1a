"""Checkerboard corners in catadioptric images (OpenCV), as values with reasons, never exceptions.

Boards seen in a convex mirror are small and curved.  The detector locates the board with
``findChessboardCornersSB`` (exhaustive) on the image, falling back to the classic
``findChessboardCorners``; it then refines on a crop around the board, upscaled (3x), with
``findChessboardCornersSB`` in accuracy mode, keeping the refined corners only when they match
the located ones one to one, else refining with ``cornerSubPix``.  Corners are in OpenCV's pixel
convention (centre of the top-left pixel is (0, 0)), ``rows`` lines of ``cols`` corners, in the
order OpenCV numbers them.

That order is one of several numberings of the board (:data:`ORDERINGS`), with corner ``k`` of
the detection at row ``i``, column ``j`` of the grid (``k = i * cols + j``) mapped to the board
corner at

* ``identity``: ``(i, j)``;
* ``reversed``: ``(rows - 1 - i, cols - 1 - j)``, the numbering started from the other end (the
  board turned by 180 degrees in its plane);
* ``rows_flipped``: ``(rows - 1 - i, j)``, the order of the rows reversed, each row's own order kept;
* ``cols_flipped``: ``(i, cols - 1 - j)``, each row's order reversed.

A plain camera sees the board's front, so OpenCV's choice is ``identity`` or ``reversed``; in a
mirror the image is reflected (left-handed), so a detection can also come out ``rows_flipped`` or
``cols_flipped`` against a numbering made in the board's own frame.  A square board
(``rows == cols``) can also be numbered along its columns: ``transposed`` (``(j, i)``) and its
three flips.  :func:`order_like` picks the numbering that matches a reference ordering (ground
truth, a previous view); :func:`board_orderings` gives the index maps, in the order of
:func:`mirrorlab.calibrate.setup.numberings`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BoardDetection", "detect_board", "ORDERINGS", "board_orderings", "order_like"]

#: names of the numberings of a ``cols x rows`` grid (module doc); square grids add the ``transposed`` four
ORDERINGS = ("identity", "cols_flipped", "rows_flipped", "reversed")
_SQUARE_ORDERINGS = ("transposed", "transposed_rows_flipped", "transposed_cols_flipped", "transposed_reversed")


def board_orderings(pattern: tuple[int, int]) -> dict[str, np.ndarray]:
    """Index maps ``detected corner k -> board corner`` of every numbering of a ``pattern = (cols, rows)``
    grid, by name (:data:`ORDERINGS`, plus the transposed ones for a square grid), in the order of
    :func:`mirrorlab.calibrate.setup.numberings`.  Each map is its own inverse except the transposed
    ones of a square grid; ``out[perm] = detected`` renumbers a detection."""
    cols, rows = (int(v) for v in pattern)
    i, j = np.divmod(np.arange(cols * rows), cols)
    out = {"identity": i * cols + j, "cols_flipped": i * cols + (cols - 1 - j),
           "rows_flipped": (rows - 1 - i) * cols + j, "reversed": (rows - 1 - i) * cols + (cols - 1 - j)}
    if cols == rows:
        for name, (ii, jj) in zip(_SQUARE_ORDERINGS, ((i, j), (rows - 1 - i, j), (i, cols - 1 - j),
                                                        (rows - 1 - i, cols - 1 - j))):
            out[name] = jj * cols + ii
    return out


def order_like(detected_px: np.ndarray, reference_px: np.ndarray, pattern: tuple[int, int]
               ) -> tuple[np.ndarray, str]:
    """Renumber ``detected_px`` ``(rows * cols, 2)`` to the numbering of ``reference_px`` (same shape;
    NaN rows for corners the reference does not know, e.g. invisible ground-truth corners).

    Tries every numbering of :func:`board_orderings` and keeps the one with the smallest mean
    distance between the renumbered corners and the reference over the corners both have.
    Returns the renumbered corners (``out[m]`` is the detected corner that matches reference
    corner ``m``) and the name of the numbering, which says how the detection was numbered
    against the reference (``"identity"``: already alike).  A tie (a reference too sparse to tell
    the numberings apart, e.g. only the centre corner of an odd grid) goes to the earlier name.
    Raises ``ValueError`` on a shape mismatch or when no corner is finite in both.
    """
    cols, rows = (int(v) for v in pattern)
    det = np.asarray(detected_px, float).reshape(-1, 2)
    ref = np.asarray(reference_px, float).reshape(-1, 2)
    if len(det) != cols * rows or len(ref) != cols * rows:
        raise ValueError(f"a {cols}x{rows} pattern has {cols * rows} corners; got {len(det)} detected and "
                         f"{len(ref)} reference corners")
    best = None
    for name, perm in board_orderings((cols, rows)).items():
        out = np.empty_like(det)
        out[perm] = det
        d = np.linalg.norm(out - ref, axis=1)
        d = d[np.isfinite(d)]
        if d.size == 0:
            raise ValueError("no corner is finite in both the detection and the reference")
        if best is None or d.mean() < best[0]:
            best = (float(d.mean()), out, name)
    return best[1], best[2]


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
