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

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..detect.chessboard import find_corners_sb
from ..serialize import write_json_atomic

__all__ = ["check_dataset", "RenderCheck", "ErrorStats", "refine_corners", "MEAN_BOUND_PX", "MAX_BOUND_PX"]

MEAN_BOUND_PX = 0.1
MAX_BOUND_PX = 0.5
CHECK_SCHEMA = "mirrorlab.render-check/1"
SUBPIX_METHOD = "subpix: cv2.cornerSubPix from the nearest integer pixel, window floor(square_px / 3) clipped to 2..15"
SB_METHOD = "cv2.findChessboardCornersSB (exhaustive, accuracy) on a 3x upscaled crop, no start from the ground truth"


def refine_corners(grey: np.ndarray, gt: np.ndarray, sq: np.ndarray, min_square_px: float) -> tuple[np.ndarray, np.ndarray]:
    """``cornerSubPix`` started at the nearest integer pixel of each finite corner ``gt`` ``(N, 2)``,
    window about a third of its local square size ``sq`` ``(N,)`` px; corners whose squares are
    smaller than ``min_square_px`` are skipped.  Returns the refined corners (NaN where skipped)
    and the mask of refined ones."""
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
    c = find_corners_sb(np.clip(big, 0, 255).astype(np.uint8), cols, rows, accuracy=True)
    if c is None:
        return None
    c = (c + 0.5) / up - 0.5 + [x0, y0]  # pixel centres of the upscaled crop
    d = np.linalg.norm(c[:, None, :] - gt[None], axis=2)
    j = d.argmin(axis=1)
    if len(set(j.tolist())) != len(gt):
        return None
    return d[np.arange(len(c)), j]


@dataclass(frozen=True)
class ErrorStats:
    """Corner errors (px): count, mean, median, 95th percentile, max, RMS (None without corners)."""

    n: int = 0
    mean_px: float | None = None
    median_px: float | None = None
    p95_px: float | None = None
    max_px: float | None = None
    rms_px: float | None = None

    @classmethod
    def of(cls, e: np.ndarray) -> "ErrorStats":
        if e.size == 0:
            return cls()
        return cls(int(e.size), float(e.mean()), float(np.median(e)), float(np.percentile(e, 95)), float(e.max()),
                   float(np.sqrt(np.mean(e * e))))

    def within(self, mean_px: float, max_px: float) -> bool:
        return self.n > 0 and self.mean_px <= mean_px and self.max_px <= max_px

    def to_dict(self) -> dict[str, Any]:
        return {"n": 0} if self.n == 0 else dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ErrorStats":
        return cls(**{k: d.get(k) for k in ("n", "mean_px", "median_px", "p95_px", "max_px", "rms_px")} | {"n": int(d.get("n", 0))})


@dataclass(frozen=True)
class RenderCheck:
    """The fidelity check of one dataset (``check.json`` is its :meth:`to_dict`)."""

    dataset: str
    scene: str | None
    scale: float
    spp: int
    deform: bool
    overall: ErrorStats
    per_camera: Mapping[str, ErrorStats]
    sb: ErrorStats
    sb_views_found: int
    sb_views_not_found: int
    not_measured_small_squares: int
    views: tuple[Mapping[str, Any], ...] = ()
    bounds: tuple[float, float] = (MEAN_BOUND_PX, MAX_BOUND_PX)

    @property
    def passed(self) -> bool:
        """cornerSubPix within the bounds; the independent detection too wherever it finds a board
        (small squares may defeat it)."""
        return bool(self.overall.within(*self.bounds) and (self.sb.n == 0 or self.sb.within(*self.bounds)))

    def summary_lines(self) -> list[str]:
        out = [f"{cam}: n={st.n} mean={st.mean_px:.4f} px median={st.median_px:.4f} p95={st.p95_px:.4f} max={st.max_px:.4f}"
               for cam, st in self.per_camera.items() if st.n]
        if self.sb.n:
            out.append(f"findChessboardCornersSB (independent): {self.sb_views_found} views found, {self.sb_views_not_found} "
                       f"not; n={self.sb.n} mean={self.sb.mean_px:.4f} px max={self.sb.max_px:.4f} px")
        else:
            out.append(f"findChessboardCornersSB (independent): no board found in {self.sb_views_not_found} views")
        o = self.overall
        out.append(f"overall (cornerSubPix): n={o.n} mean={o.mean_px:.4f} px max={o.max_px:.4f} px "
                   f"(bounds {self.bounds[0]} / {self.bounds[1]}): {'PASS' if self.passed else 'FAIL'}")
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"schema": CHECK_SCHEMA, "dataset": self.dataset, "scene": self.scene, "scale": self.scale, "spp": self.spp,
                "deform": self.deform, "method": SUBPIX_METHOD,
                "bounds": {"mean_px": self.bounds[0], "max_px": self.bounds[1]},
                "overall": self.overall.to_dict(), "per_camera": {c: s.to_dict() for c, s in self.per_camera.items()},
                "not_measured_small_squares": self.not_measured_small_squares, "views": [dict(v) for v in self.views],
                "sb": {"method": SB_METHOD, "views_found": self.sb_views_found, "views_not_found": self.sb_views_not_found,
                       **self.sb.to_dict()},
                "passed": self.passed}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RenderCheck":
        return cls(d["dataset"], d.get("scene"), float(d["scale"]), int(d["spp"]), bool(d["deform"]),
                   ErrorStats.from_dict(d["overall"]), {c: ErrorStats.from_dict(s) for c, s in d["per_camera"].items()},
                   ErrorStats.from_dict(d["sb"]), int(d["sb"]["views_found"]), int(d["sb"]["views_not_found"]),
                   int(d["not_measured_small_squares"]), tuple(d.get("views", ())),
                   (float(d["bounds"]["mean_px"]), float(d["bounds"]["max_px"])))


def check_dataset(dataset: str | Path, min_square_px: float = 6.0, write: bool = True) -> RenderCheck:
    """Run the check over every view of ``dataset``; writes ``check.json`` there and returns it."""
    from ..dataset import open as open_dataset
    from ..io.images import read_png
    from .truth import square_px

    dset = open_dataset(dataset).require_board_frames()
    ds = dset.folder
    scale = dset.scale
    per_cam: dict[str, list[np.ndarray]] = {}
    sb_err: list[np.ndarray] = []
    sb_missing = 0
    views = []
    n_small = 0
    for f, v in dset.views():
        gt = dset.truth(v)
        if not len(gt.corners_px):
            continue  # a view without a board
        img = read_png(ds / v.image, grey=True).astype(np.float32)
        px = gt.corners_px
        cols, rows = gt.board_pattern
        sq = square_px(px, cols, rows)
        ref, used = refine_corners(img, px, sq, min_square_px * min(1.0, scale) if scale < 1 else min_square_px)
        err = np.linalg.norm(ref - px, axis=1)[used]
        n_small += int(np.sum(np.isfinite(px[:, 0]) & ~used))
        per_cam.setdefault(v.camera, []).append(err)
        sb = _detect_sb(img, px, cols, rows)
        if sb is None:
            sb_missing += 1
        else:
            sb_err.append(sb)
        views.append({"frame": f.index, "camera": v.camera, "n_measured": int(used.sum()),
                      "mean_px": float(err.mean()) if err.size else None,
                      "max_px": float(err.max()) if err.size else None,
                      "sb_mean_px": float(sb.mean()) if sb is not None else None,
                      "sb_max_px": float(sb.max()) if sb is not None else None})

    allerr = np.concatenate([np.concatenate(v) for v in per_cam.values()]) if per_cam else np.zeros(0)
    res = RenderCheck(
        dataset=str(ds), scene=dset.scene_name, scale=scale, spp=dset.settings.spp, deform=dset.settings.deform,
        overall=ErrorStats.of(allerr), per_camera={c: ErrorStats.of(np.concatenate(v)) for c, v in per_cam.items()},
        sb=ErrorStats.of(np.concatenate(sb_err) if sb_err else np.zeros(0)), sb_views_found=len(sb_err),
        sb_views_not_found=sb_missing, not_measured_small_squares=n_small, views=tuple(views))
    if write:
        write_json_atomic(ds / "check.json", res.to_dict())
    return res
