"""Fidelity self-check of a rendered dataset: do the rendered corners sit where the ground truth says?

Two OpenCV measurements, both compared with ``corners_px``:

* ``subpix``: for every visible ground-truth corner, ``cornerSubPix`` is started at the nearest
  integer pixel (up to 0.7 px away from the answer) with a window of about a third of the local
  square size, on the grey image.  Corners whose squares are smaller than ``min_square_px`` are
  counted but not measured.
* ``sb``: an independent detection, ``findChessboardCornersSB`` (exhaustive, accuracy flags) on
  a crop around the board upscaled 3x (the board images are small and curved), with no start
  from the ground truth; detected corners are matched one to one to the nearest ground-truth
  corner.  Views where the detector finds no board are counted.

Both include the detectors' own error (about 0.06 px for cornerSubPix on clean renders); they
measure the render (geometry, mesh, anti-aliasing, sensor), not the calibration's corner finder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..detect.chessboard import _sb
from ..serialize import read_json, write_json_atomic

__all__ = ["check_dataset", "MEAN_BOUND_PX", "MAX_BOUND_PX"]

MEAN_BOUND_PX = 0.1
MAX_BOUND_PX = 0.5


def _refine(grey: np.ndarray, gt: np.ndarray, sq: np.ndarray, min_square_px: float) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    out = np.full_like(gt, np.nan)
    used = np.zeros(len(gt), bool)
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-4)
    for i, (p, s) in enumerate(zip(gt, sq)):
        if not np.all(np.isfinite(p)) or not np.isfinite(s) or s < min_square_px:
            continue
        w = int(np.clip(np.floor(s / 3.0), 2, 15))
        start = np.rint(p).astype(np.float32).reshape(1, 1, 2)
        r = cv2.cornerSubPix(grey, start, (w, w), (-1, -1), crit)
        out[i] = r.reshape(2)
        used[i] = True
    return out, used


def _detect_sb(grey: np.ndarray, gt: np.ndarray, cols: int, rows: int, up: int = 3, pad: int = 60) -> np.ndarray | None:
    """Errors (px) of ``findChessboardCornersSB`` corners against their nearest ground-truth corner,
    or ``None`` when no board is found or the match is not one to one."""
    import cv2

    ok = np.isfinite(gt[:, 0])
    if ok.sum() < len(gt):
        return None  # the detector needs the whole board
    x0, y0 = np.maximum(np.floor(gt.min(0)).astype(int) - pad, 0)
    x1, y1 = np.ceil(gt.max(0)).astype(int) + pad
    crop = np.ascontiguousarray(grey[y0:y1, x0:x1])
    big = cv2.resize(crop, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
    c = _sb(np.clip(big, 0, 255).astype(np.uint8), cols, rows, accuracy=True)
    if c is None:
        return None
    c = (c + 0.5) / up - 0.5 + [x0, y0]  # pixel centres of the upscaled crop
    d = np.linalg.norm(c[:, None, :] - gt[None], axis=2)
    j = d.argmin(axis=1)
    if len(set(j.tolist())) != len(gt):
        return None
    return d[np.arange(len(c)), j]


def check_dataset(dataset: str | Path, min_square_px: float = 6.0, write: bool = True) -> dict[str, Any]:
    """Run the check over every view of ``dataset``; writes ``check.json`` there and returns it."""
    from ..io.images import read_png
    from .truth import square_px

    from .dataset import read_manifest

    mpath, man = read_manifest(dataset)
    ds = mpath.parent
    scale = float(man["settings"]["scale"])
    per_cam: dict[str, list[np.ndarray]] = {}
    sb_err: list[np.ndarray] = []
    sb_missing = 0
    views = []
    n_small = 0
    for f in man["frames"]:
        for v in f["views"]:
            gt = read_json(ds / v["gt"])
            if not gt.get("corners_px"):
                continue  # a view without a board
            img = read_png(ds / v["image"], grey=True).astype(np.float32)
            px = np.array([[np.nan, np.nan] if c is None else c for c in gt["corners_px"]], float)
            cols, rows = gt["board_pattern"]
            sq = square_px(px, cols, rows)
            ref, used = _refine(img, px, sq, min_square_px * min(1.0, scale) if scale < 1 else min_square_px)
            err = np.linalg.norm(ref - px, axis=1)[used]
            n_small += int(np.sum(np.isfinite(px[:, 0]) & ~used))
            per_cam.setdefault(v["camera"], []).append(err)
            sb = _detect_sb(img, px, cols, rows)
            if sb is None:
                sb_missing += 1
            else:
                sb_err.append(sb)
            views.append({"frame": f["index"], "camera": v["camera"], "n_measured": int(used.sum()),
                          "mean_px": float(err.mean()) if err.size else None,
                          "max_px": float(err.max()) if err.size else None,
                          "sb_mean_px": float(sb.mean()) if sb is not None else None,
                          "sb_max_px": float(sb.max()) if sb is not None else None})

    def stats(e: np.ndarray) -> dict[str, Any]:
        if e.size == 0:
            return {"n": 0}
        return {"n": int(e.size), "mean_px": float(e.mean()), "median_px": float(np.median(e)),
                "p95_px": float(np.percentile(e, 95)), "max_px": float(e.max()), "rms_px": float(np.sqrt(np.mean(e * e)))}

    allerr = np.concatenate([np.concatenate(v) for v in per_cam.values()]) if per_cam else np.zeros(0)
    res = {"schema": "mirrorlab.render-check/1", "dataset": str(ds), "scene": man.get("scene_name"),
           "scale": scale, "spp": man["settings"]["spp"], "deform": man["settings"]["deform"],
           "method": "subpix: cv2.cornerSubPix from the nearest integer pixel, window floor(square_px / 3) clipped to 2..15",
           "bounds": {"mean_px": MEAN_BOUND_PX, "max_px": MAX_BOUND_PX},
           "overall": stats(allerr), "per_camera": {c: stats(np.concatenate(v)) for c, v in per_cam.items()},
           "not_measured_small_squares": n_small, "views": views}
    res["sb"] = {"method": "cv2.findChessboardCornersSB (exhaustive, accuracy) on a 3x upscaled crop, no start from the ground truth",
                 "views_found": len(sb_err), "views_not_found": sb_missing,
                 **stats(np.concatenate(sb_err) if sb_err else np.zeros(0))}
    o, b = res["overall"], res["sb"]

    def within(st: dict[str, Any]) -> bool:
        return st.get("n", 0) > 0 and st["mean_px"] <= MEAN_BOUND_PX and st["max_px"] <= MAX_BOUND_PX

    # the independent detection must agree too wherever it finds a board (small squares may defeat it)
    res["passed"] = bool(within(o) and (b.get("n", 0) == 0 or within(b)))
    if write:
        write_json_atomic(ds / "check.json", res)
    return res
