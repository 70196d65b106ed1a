"""Fidelity self-check of a rendered dataset: do the rendered corners sit where the ground truth says?

For every visible ground-truth corner, OpenCV's ``cornerSubPix`` is started at the nearest
integer pixel (up to 0.7 px away from the answer) with a window of about a third of the local
square size, on the grey image, and the refined position is compared with ``corners_px``.
Corners whose squares are smaller than ``min_square_px`` in the image are counted but not
measured (the detector needs a few pixels of each square).  This measures the render
(geometry, mesh, anti-aliasing, sensor) together with the detector's own floor (about 0.06 px
on clean renders), not the calibration's corner finder.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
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


def check_dataset(dataset: str | Path, min_square_px: float = 6.0, write: bool = True) -> dict[str, Any]:
    """Run the check over every view of ``dataset``; writes ``check.json`` there and returns it."""
    from ..io.images import read_png
    from .truth import square_px

    ds = Path(dataset)
    mpath = ds / "manifest.json"
    if not mpath.is_file():
        raise InputError("no manifest.json (not a rendered dataset?)", source=str(ds))
    man = read_json(mpath)
    if man.get("schema") != "mirrorlab.dataset/1":
        raise InputError(f"unsupported schema {man.get('schema')!r}", field="schema", source=str(mpath))
    scale = float(man["settings"]["scale"])
    per_cam: dict[str, list[np.ndarray]] = {}
    views = []
    n_small = 0
    for f in man["frames"]:
        for v in f["views"]:
            gt = read_json(ds / v["gt"])
            img = read_png(ds / v["image"], grey=True).astype(np.float32)
            px = np.array([[np.nan, np.nan] if c is None else c for c in gt["corners_px"]], float)
            cols, rows = gt["board_pattern"]
            sq = square_px(px, cols, rows)
            ref, used = _refine(img, px, sq, min_square_px * min(1.0, scale) if scale < 1 else min_square_px)
            err = np.linalg.norm(ref - px, axis=1)[used]
            n_small += int(np.sum(np.isfinite(px[:, 0]) & ~used))
            per_cam.setdefault(v["camera"], []).append(err)
            views.append({"frame": f["index"], "camera": v["camera"], "n_measured": int(used.sum()),
                          "mean_px": float(err.mean()) if err.size else None,
                          "max_px": float(err.max()) if err.size else None})

    def stats(e: np.ndarray) -> dict[str, Any]:
        if e.size == 0:
            return {"n": 0}
        return {"n": int(e.size), "mean_px": float(e.mean()), "median_px": float(np.median(e)),
                "p95_px": float(np.percentile(e, 95)), "max_px": float(e.max()), "rms_px": float(np.sqrt(np.mean(e * e)))}

    allerr = np.concatenate([np.concatenate(v) for v in per_cam.values()]) if per_cam else np.zeros(0)
    res = {"schema": "mirrorlab.render-check/1", "dataset": str(ds), "scene": man.get("scene_name"),
           "scale": scale, "spp": man["settings"]["spp"], "deform": man["settings"]["deform"],
           "method": "cv2.cornerSubPix from the nearest integer pixel, window floor(square_px / 3) clipped to 2..15",
           "bounds": {"mean_px": MEAN_BOUND_PX, "max_px": MAX_BOUND_PX},
           "overall": stats(allerr), "per_camera": {c: stats(np.concatenate(v)) for c, v in per_cam.items()},
           "not_measured_small_squares": n_small, "views": views}
    o = res["overall"]
    res["passed"] = bool(o.get("n", 0) > 0 and o["mean_px"] <= MEAN_BOUND_PX and o["max_px"] <= MAX_BOUND_PX)
    if write:
        write_json_atomic(ds / "check.json", res)
    return res
