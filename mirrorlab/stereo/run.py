"""File-level stereo jobs behind the CLI: panorama of one image, depth of one frame, dense quality.

Inputs: a rendered dataset's frame folder (``frames/NNNN`` with ``<camera>.png``, and with the
``.exr`` ground-truth maps when the dataset has them), or plain images plus a rig (scene name
or file) or a calibration (CALIB.json).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from ..serialize import DocumentResult, write_json_atomic
from .depth import MatcherSettings, StereoPipeline, depth_colour
from .geometry import GeometrySource, StereoGeometry, find_dataset_folder
from .panorama import PanoramaSpec, axis_distance

__all__ = ["DepthSummary", "DepthQuality", "PanoramaResult", "resolve_geometry", "default_disparities", "default_spec", "panorama_file", "depth_frame", "dense_quality"]


def resolve_geometry(rig: str | None, geometry: str, near: str | Path | None = None) -> StereoGeometry:
    """Geometry from ``rig`` (scene name/file, dataset folder or CALIB.json) and ``geometry`` (nominal /
    truth); without ``rig``, the dataset holding ``near`` (its truth exactly as rendered)."""
    return GeometrySource.resolve(rig, geometry, near).load()


def default_disparities(spec: PanoramaSpec, geom: StereoGeometry, min_distance_mm: float) -> int:
    """SGBM disparity range (a multiple of 16, at least 32) that reaches ``min_distance_mm`` from the axis,
    with 20 % margin: vertical disparity ``d = f_v B / Y`` px at horizontal distance ``Y``."""
    return max(32, 16 * math.ceil(1.2 * spec.f_v * geom.baseline_mm / min_distance_mm / 16))


def default_spec(geom: StereoGeometry, width: int = 2048, height: int | None = None,
                 elevation: tuple[float, float] | None = None) -> PanoramaSpec:
    """``elevation`` as given, or the rig's default band cut to the stereo overlap of ``geom`` (a
    calibration may place the band elsewhere than the design)."""
    from .geometry import stereo_band

    if elevation is None:
        lo, hi = geom.panorama_band_deg
        blo, bhi = stereo_band(geom)
        elevation = (max(lo, blo), min(hi, bhi))
        if elevation[1] - elevation[0] < 1.0:
            elevation = (blo, bhi)
    return PanoramaSpec(width, height, elevation)


@dataclass(frozen=True)
class PanoramaResult:
    """One image expanded (:func:`panorama_file`): the file, the expansion, its size and how long it took."""

    out: str
    method: str
    geometry: str
    size: tuple[int, int]
    f_v_px: float
    valid_fraction: float
    map_s: float
    remap_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"out": self.out, "method": self.method, "geometry": self.geometry, "size": list(self.size),
                "f_v_px": self.f_v_px, "valid_fraction": self.valid_fraction, "map_s": self.map_s, "remap_s": self.remap_s}

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab panorama`` prints."""
        return [f"{self.method} expansion ({self.geometry} geometry) {self.size[0]}x{self.size[1]}, f_v {self.f_v_px:.1f} px, "
                f"{self.valid_fraction * 100:.1f} % of the pixels see the mirror; map {self.map_s:.2f} s, remap "
                f"{self.remap_s * 1000:.0f} ms; wrote {self.out}"]


def panorama_file(image: str | Path, out: str | Path, geom: StereoGeometry, camera: str, spec: PanoramaSpec, *,
                  method: str = "auto", radius_mm: float = 3000.0) -> PanoramaResult:
    """Expand one image; writes ``out`` (PNG) and returns what was done."""
    from ..io.images import read_png, write_png
    from .geometry import expand

    img = read_png(image)
    s = geom.sensor(camera)
    h, w = img.shape[:2]
    if (w, h) != (s.intrinsics.width, s.intrinsics.height):
        raise InputError(f"image is {w}x{h} px but camera {camera!r} of rig {geom.rig!r} has "
                         f"{s.intrinsics.width}x{s.intrinsics.height} px: wrong rig or calibration for this image",
                         field="--rig", source=str(image))
    t0 = time.perf_counter()
    e = expand(geom, camera, spec, method, radius_mm)
    t1 = time.perf_counter()
    pano = e.apply(img)
    write_png(out, pano)
    return PanoramaResult(str(out), e.method, geom.source, (spec.width, spec.height), spec.f_v,
                          float(e.info["valid_fraction"]), t1 - t0, time.perf_counter() - t1)


def _frame_inputs(inputs: list[str], geom: StereoGeometry) -> tuple[dict[str, Path], dict[str, np.ndarray], Path | None]:
    """Per camera the image's path and the image, and the frame folder (for ground truth) when ``inputs`` is one.  A
    frame folder of a dataset is read through the dataset (:meth:`mirrorlab.dataset.Dataset.image`: an experiment's
    frame is synthesised from its layers); two image files are read as they are."""
    from ..io.images import read_png

    up, lo = geom.upper_lower()
    if len(inputs) == 1 and Path(inputs[0]).is_dir():
        d = Path(inputs[0])
        folder = find_dataset_folder(d)
        if folder is not None:
            return (*_dataset_frame(folder, d, (up, lo)), d)
        paths = {c: d / f"{c}.png" for c in (up, lo)}
        missing = [str(p) for p in paths.values() if not p.exists()]
        if missing:
            raise InputError(f"frame folder lacks the images of cameras {up!r} and {lo!r} ({', '.join(missing)})",
                             source=str(d))
        return paths, {c: read_png(p) for c, p in paths.items()}, d
    if len(inputs) != 2:
        raise InputError("give a dataset frame folder, or two images: the upper camera's, then the lower's",
                         field="INPUTS")
    paths = {up: Path(inputs[0]), lo: Path(inputs[1])}
    return paths, {c: read_png(p) for c, p in paths.items()}, None


def _dataset_frame(folder: Path, d: Path, cameras) -> tuple[dict[str, Path], dict[str, np.ndarray]]:
    """The views of ``cameras`` of the dataset frame in folder ``d`` of the dataset ``folder``."""
    from ..dataset import open as open_dataset

    ds = open_dataset(folder)
    frame = next((f for f in ds.frames if (ds.folder / "frames" / f"{f.index:04d}").resolve() == d.resolve()), None)
    views = {c: frame.view(c) if frame is not None else None for c in cameras}
    if frame is None or any(v is None for v in views.values()):
        raise InputError(f"not a frame of the dataset with views of cameras {', '.join(map(repr, cameras))}",
                         source=str(d))
    return ({c: ds.folder / (v.image or v.gt) for c, v in views.items()}, {c: ds.image(v) for c, v in views.items()})


@dataclass(frozen=True)
class DepthQuality:
    """Dense depth against the renderer's ground truth (pixels of the upper panorama with truth)."""

    pixels_with_truth: int
    matched_fraction: float
    median_rel_error_pct: float | None
    p90_rel_error_pct: float | None
    within_5pct: float | None
    within_10pct: float | None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DepthQuality":
        return cls(int(d["pixels_with_truth"]), float(d["matched_fraction"]), d.get("median_rel_error_pct"),
                   d.get("p90_rel_error_pct"), d.get("within_5pct"), d.get("within_10pct"))


@dataclass(frozen=True)
class DepthSummary(DocumentResult):
    """The depth of one frame (depth.json is :meth:`to_dict`)."""

    upper: str
    lower: str
    geometry: str
    expansion: str
    baseline_mm: float
    valid_fraction: float
    timing_s: Mapping[str, float]
    quality: DepthQuality | None
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DepthSummary":
        q = d.get("quality")
        return cls(d["upper"], d["lower"], d["geometry"]["source"], d["expansion"], float(d["baseline_mm"]),
                   float(d["valid_fraction"]), dict(d["timing_s"]), None if q is None else DepthQuality.from_dict(q), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab depth`` prints."""
        d, t = self.document, self.timing_s
        p = d["panorama"]
        out = [f"{self.expansion} expansion ({self.geometry}), baseline {self.baseline_mm:.1f} mm, "
               f"{p['width']}x{p['height']} px, {d['matcher']['num_disparities']} disparities: matched "
               f"{self.valid_fraction * 100:.1f} % of the panorama; {t['total'] * 1000:.0f} ms per frame (expansion "
               f"{t['expansion'] * 1000:.0f}, SGM {t['matching'] * 1000:.0f}, distance {t['distance'] * 1000:.0f})"]
        q = self.quality
        if q:
            out.append(f"against the ground truth: {q.matched_fraction * 100:.1f} % matched, median relative error "
                       f"{q.median_rel_error_pct:.2f} %, p90 {q.p90_rel_error_pct:.2f} %")
        return out


def depth_frame(inputs: list[str], out: str | Path, geom: StereoGeometry, spec: PanoramaSpec, *,
                matcher: MatcherSettings | None = None, method: str = "auto", distance: str = "auto",
                range_mm: tuple[float, float] = (300.0, 10000.0), echo: Callable[[str], None] | None = None,
                pipeline: StereoPipeline | None = None) -> DepthSummary:
    """Depth of one frame into ``out``: panoramas, disparity, colour depth image (``depth.png``),
    float EXR (``depth.exr``: ``distance`` mm, ``disparity`` px), ``depth.json``; against the
    ground truth when the frame folder has the renderer's maps (``quality`` in ``depth.json``)."""
    from ..io.images import write_png, write_view_exr

    say = echo or (lambda m: None)
    paths, imgs, fdir = _frame_inputs(inputs, geom)
    up, lo = geom.upper_lower()
    if imgs[up].shape[:2] != imgs[lo].shape[:2]:
        raise InputError(f"the two images differ in size: {paths[up]} is {imgs[up].shape[1]}x{imgs[up].shape[0]}, "
                         f"{paths[lo]} is {imgs[lo].shape[1]}x{imgs[lo].shape[0]}", field="INPUTS")
    for c in (up, lo):
        K = geom.sensor(c).intrinsics
        h, w = imgs[c].shape[:2]
        if (w, h) != (K.width, K.height):
            raise InputError(f"image is {w}x{h} px but camera {c!r} of rig {geom.rig!r} has {K.width}x{K.height} px: "
                             "wrong rig or calibration for these images", field="--rig", source=str(paths[c]))
    p = pipeline or StereoPipeline(geom, spec, matcher, method, distance, progress=say)
    res = p.run(imgs[up], imgs[lo])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / "pano_upper.png", res.pano_upper)
    write_png(out / "pano_lower.png", res.pano_lower)
    write_png(out / "depth.png", depth_colour(res.distance_mm, range_mm))
    write_view_exr(out / "depth.exr", np.repeat(np.nan_to_num(res.distance_mm)[..., None] / 1000.0, 3, -1),
                   {"distance": res.distance_mm, "disparity": res.disparity},
                   meta={"units": "distance: mm (horizontal, from the stereo axis); disparity: px; RGB: m"})
    doc: dict[str, Any] = {
        "schema": "mirrorlab.depth/1", "inputs": {c: str(v) for c, v in paths.items()}, "upper": up, "lower": lo,
        "geometry": {"source": geom.source, "origin": geom.origin, "rig": geom.rig}, "expansion": p.method,
        "distance_method": p.distance, "baseline_mm": p.baseline_mm, "panorama": spec.to_dict(), "f_v_px": spec.f_v,
        "matcher": p.matcher.to_dict(), "valid_fraction": res.valid_fraction, "timing_s": res.timing_s,
        "prepare_s": p.prepare_s,
    }
    if fdir is not None and all((fdir / f"{c}.exr").exists() for c in (up, lo)):
        q = dense_quality(res, p, fdir, out, say)
        if q is not None:
            doc["quality"] = q
    write_json_atomic(out / "depth.json", doc)
    return DepthSummary.from_dict(doc)


def _truth_distance(p: StereoPipeline, fdir: Path) -> tuple[np.ndarray, np.ndarray] | None:
    """Ground-truth horizontal distance (mm) of every upper-panorama pixel, from the renderer's depth
    map of the upper camera and the as-built geometry of the dataset; and the region mask (stereo)."""
    from ..frames import apply_T, invert_T
    from ..geometry.projection import backproject
    from ..io.images import read_view_exr
    from ..dataset.format import REGION_CODES
    from ..dataset import open as open_dataset
    from .geometry import from_dataset

    folder = find_dataset_folder(fdir)
    if folder is None:
        return None
    maps = read_view_exr(fdir / f"{p.upper}.exr")
    if "depth" not in maps:
        return None
    gt = from_dataset(open_dataset(folder, kind="rig"), "truth")   # the truth exactly as rendered
    s = gt.sensor(p.upper)
    e = p.exp_upper
    H, W = e.map_x.shape
    ok = e.valid.copy()
    px = np.stack([e.map_x, e.map_y], -1).astype(float)
    ix = np.clip(np.rint(px[..., 0]).astype(int), 0, maps["depth"].shape[1] - 1)
    iy = np.clip(np.rint(px[..., 1]).astype(int), 0, maps["depth"].shape[0] - 1)
    dep = maps["depth"][iy, ix].astype(float)
    region = maps["mask"][iy, ix] if "mask" in maps else np.full((H, W), REGION_CODES["stereo"], np.uint8)
    ok &= np.isfinite(dep) & (region == REGION_CODES["stereo"])
    bp = backproject(s.surface, s.intrinsics, s.T_mirror_cam, px[ok])
    X_m = bp.origin + dep[ok][:, None] * bp.direction
    # the dataset's rig frame; the pipeline's panorama frame (its axis) is in the same or a calibrated frame
    X_rig = apply_T(s.T_rig_mirror, X_m)
    if p.geometry.source == "calibration":
        # bring the truth into the calibration's frame through the mirror the upper camera views
        sc = p.geometry.sensor(p.upper)
        X_rig = apply_T(sc.T_rig_mirror @ invert_T(s.T_rig_mirror), X_rig)
    Y = np.full((H, W), np.nan)
    Y[ok] = axis_distance(X_rig, e.T_rig_pano)
    return Y, ok


def dense_quality(res, p: StereoPipeline, fdir: Path, out: Path, say=None) -> dict[str, Any] | None:
    """Valid fraction, median and 90th percentile relative error against the ground truth; a figure."""
    t = _truth_distance(p, fdir)
    if t is None:
        return None
    Y, has_gt = t
    est = res.distance_mm.astype(float)
    m = has_gt & np.isfinite(est)
    rel = np.abs(est[m] - Y[m]) / Y[m]
    q = {"pixels_with_truth": int(has_gt.sum()), "matched_fraction": float(m.sum() / max(1, has_gt.sum())),
         "median_rel_error_pct": float(np.median(rel) * 100) if rel.size else None,
         "p90_rel_error_pct": float(np.percentile(rel, 90) * 100) if rel.size else None,
         "within_5pct": float(np.mean(rel < 0.05)) if rel.size else None,
         "within_10pct": float(np.mean(rel < 0.10)) if rel.size else None}
    # texture: where the reference panorama is featureless, block matching has nothing to match
    import cv2

    g = res.pano_upper.astype(np.float32)
    mu = cv2.blur(g, (7, 7))
    sd = np.sqrt(np.maximum(cv2.blur(g * g, (7, 7)) - mu * mu, 0.0))
    flat = sd < 2.0
    if has_gt.any():
        q["featureless_fraction"] = float(flat[has_gt].mean())
        fm = has_gt & flat
        q["matched_fraction_featureless"] = float(np.isfinite(est[fm]).mean()) if fm.any() else None
        tm = has_gt & ~flat
        q["matched_fraction_textured"] = float(np.isfinite(est[tm]).mean()) if tm.any() else None
    _quality_plot(res, Y, has_gt, flat, out / "quality.png", q, p)
    np.save(out / "truth_distance_mm.npy", Y.astype(np.float32))
    return q


def _quality_plot(res, Y, has_gt, flat, path: Path, q: dict[str, Any], p: StereoPipeline) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    est = res.distance_mm.astype(float)
    rel = np.where(has_gt & np.isfinite(est), np.abs(est - Y) / Y * 100, np.nan)
    H, W = est.shape
    panel = max(0.8, 11.0 * H / W)        # true aspect, at least 0.8 in per panel
    fig, ax = plt.subplots(5, 1, figsize=(12, 5 * (panel + 0.45)))
    ax[0].imshow(res.pano_upper, cmap="gray", aspect="auto")
    ax[0].set_title(f"upper panorama ({p.geometry.source} geometry, {p.method} expansion)", fontsize=9)
    ax[1].imshow(depth_colour(est, (300.0, 10000.0)), aspect="auto")
    ax[1].set_title(f"measured distance (hue, log 0.3-10 m; black: no match) -- matched {q['matched_fraction'] * 100:.1f} % "
                    "of the pixels with truth", fontsize=9)
    ax[2].imshow(depth_colour(np.where(has_gt, Y, np.nan), (300.0, 10000.0)), aspect="auto")
    ax[2].set_title("ground-truth distance (renderer's depth map)", fontsize=9)
    cmap = plt.get_cmap("magma").with_extremes(bad="0.55")
    im = ax[3].imshow(rel, cmap=cmap, vmin=0, vmax=20, aspect="auto")
    fig.colorbar(im, ax=ax[3], fraction=0.02, pad=0.01, label="%")
    ax[3].set_title(f"relative error (median {q['median_rel_error_pct'] or float('nan'):.2f} %, "
                    f"p90 {q['p90_rel_error_pct'] or float('nan'):.2f} %; grey: no match or no truth)", fontsize=9)
    show = np.zeros((H, W, 3))
    show[has_gt & flat] = (0.9, 0.6, 0.1)
    show[has_gt & ~np.isfinite(est)] += (0.0, 0.0, 0.8)
    ax[4].imshow(np.clip(show, 0, 1), aspect="auto")
    ax[4].set_title("orange: featureless (local sd < 2 grey levels); blue: not matched; both: white-ish", fontsize=9)
    for a in ax:
        a.set_xticks([])
        a.set_yticks([])
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
