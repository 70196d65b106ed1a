"""A coloured LED in an image: :func:`detect_led`.

Colour segmentation of the LED colour's excess over grey (:func:`colour_signal`: zero on any grey texture),
connected components, and the signal-weighted sub-pixel centroid of the brightest blob in the allowed region (the
stereo part of the mirror); a result with a reason when there is none (too small, nothing of that colour, several
blobs of similar brightness).  A second, much dimmer blob of the same colour (a reflection in the other mirror's
body or a double bounce) is rejected and counted.  Units px.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["LedDetection", "colour_signal", "detect_led"]


@dataclass(frozen=True)
class LedDetection:
    """``px`` ``(2,)`` centroid (NaN when not found), ``reason`` why not (None when found), ``area_px``,
    ``peak`` (the blob's brightest value), ``others``: dimmer blobs of the same colour that were rejected."""

    px: np.ndarray
    reason: str | None
    area_px: int = 0
    peak: float = 0.0
    others: int = 0

    @property
    def found(self) -> bool:
        return self.reason is None

    def to_dict(self) -> dict[str, Any]:
        return {"px": None if not self.found else [float(v) for v in self.px], "reason": self.reason,
                "area_px": self.area_px, "peak": self.peak, "others": self.others}


def colour_signal(image: np.ndarray, colour) -> np.ndarray:
    """``(H, W)``: how much of each pixel is the LED's colour beyond grey: the pixel's component orthogonal to
    grey ``(1, 1, 1)`` projected on the LED colour's own (zero on any grey texture, negative for other colours)."""
    img = np.asarray(image, float)[..., :3]
    c = np.asarray(colour, float)
    u = c - c.mean()
    if not np.linalg.norm(u) > 0:
        raise ValueError(f"an LED colour must not be grey, got {tuple(colour)}")
    u = u / np.linalg.norm(u)
    return (img - img.mean(-1, keepdims=True)) @ u


def detect_led(image: np.ndarray, colour, allowed: np.ndarray | None = None, min_area_px: int = 2,
               min_signal: float = 0.05, detect_level: float = 0.5, centroid_level: float = 0.1,
               ambiguity: float = 0.5, smooth_px: float = 0.0) -> LedDetection:
    """The LED of ``colour`` (RGB, any scale) in ``image`` ``(H, W, 3)`` (linear values).

    The colour signal (:func:`colour_signal`) is segmented at ``detect_level`` of its maximum (at least
    ``min_signal``) within ``allowed`` ``(H, W)`` (e.g. the stereo part's region); the brightest blob wins, another
    blob at least ``ambiguity`` times as bright makes the detection ambiguous (refused), a dimmer one (above
    ``centroid_level``) is counted in ``others`` (a reflection).  The centroid is the signal-weighted mean, above ``centroid_level`` of the peak, of
    the connected region around the winner (its tails included: no bias for a symmetric spot)."""
    import cv2

    img = np.asarray(image, float)
    if img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"expected an (H, W, 3) image, got shape {img.shape}")
    sig = colour_signal(img, colour)
    if allowed is not None:
        sig = np.where(np.asarray(allowed, bool), sig, 0.0)
    peak = float(sig.max()) if sig.size else 0.0
    if not peak >= min_signal:
        return LedDetection(np.full(2, np.nan), "no pixel of the LED's colour", 0, max(peak, 0.0))
    seg = sig if not smooth_px > 0 else cv2.GaussianBlur(sig, (0, 0), float(smooth_px))
    if smooth_px > 0:
        peak = float(seg.max())
    n, lab, stats, _ = cv2.connectedComponentsWithStats((seg >= detect_level * peak).astype(np.uint8), connectivity=8)
    blobs = sorted(((float(seg[lab == k].max()), k, int(stats[k, cv2.CC_STAT_AREA])) for k in range(1, n)), reverse=True)
    top, k, area = blobs[0]
    rivals = [b for b in blobs[1:] if b[0] >= ambiguity * top]
    if rivals:
        return LedDetection(np.full(2, np.nan), f"{len(rivals) + 1} blobs of the LED's colour of similar brightness",
                            area, top, len(blobs) - 1)
    n2, lab2 = cv2.connectedComponents((seg >= centroid_level * top).astype(np.uint8), connectivity=8)
    y0, x0 = np.unravel_index(np.argmax(np.where(lab == k, seg, -np.inf)), sig.shape)
    region = lab2 == lab2[y0, x0]
    if region.sum() < min_area_px:
        return LedDetection(np.full(2, np.nan), f"the brightest blob has {int(region.sum())} px (< {min_area_px})",
                            int(region.sum()), top)
    ys, xs = np.nonzero(region)
    w = sig[ys, xs] - centroid_level * top
    w = np.clip(w, 0.0, None) + 1e-15
    px = np.array([np.sum(w * xs) / w.sum(), np.sum(w * ys) / w.sum()])
    # dimmer blobs of the same colour above the centroid level: reflections, rejected and counted
    sizes = np.bincount(lab2.ravel(), minlength=n2)
    others = int(sum(1 for j in range(1, n2) if j != lab2[y0, x0] and sizes[j] >= min_area_px))
    return LedDetection(px, None, int(region.sum()), top, others)
