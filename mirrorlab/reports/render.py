"""``mirrorlab report render``: render fidelity of both seed rigs (results/render)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..dataset.format import View
from ..serialize import DocumentResult, write_json_atomic

__all__ = ["render_report", "RenderReport", "SceneFidelity", "plot_view_maps", "geometric_scene", "RENDER_SCENES"]


RENDER_SCENES = ("jud2014-compact", "ozawa2023-vertical")


def _overlay(ds: Path, view: View, out_png: Path, pad: int = 40) -> None:
    """Crop of a view around its board with ground-truth (red) and refined (green) corners, 4x."""
    import cv2

    from ..io.images import read_png
    from ..render.check import refine_corners
    from ..render.truth import square_px
    from ..dataset.format import read_view_truth

    gt = read_view_truth(ds / view.gt)
    img = read_png(ds / view.image)
    grey = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY).astype(np.float32)
    px = gt.corners_px
    cols, rows = gt.board_pattern
    ref, _ = refine_corners(grey, px, square_px(px, cols, rows), 3.0)
    ok = np.isfinite(px[:, 0])
    x0, y0 = np.maximum(np.floor(px[ok].min(0)).astype(int) - pad, 0)
    x1, y1 = np.ceil(px[ok].max(0)).astype(int) + pad
    crop = np.ascontiguousarray(img[y0:y1, x0:x1, ::-1])
    k = 4
    big = cv2.resize(crop, None, fx=k, fy=k, interpolation=cv2.INTER_NEAREST)
    for p, q in zip(px[ok], ref[ok]):
        c = ((p - [x0, y0]) + 0.5) * k - 0.5
        cv2.drawMarker(big, tuple(int(round(v)) for v in c), (0, 0, 255), cv2.MARKER_CROSS, 10, 1)
        if np.all(np.isfinite(q)):
            d = ((q - [x0, y0]) + 0.5) * k - 0.5
            cv2.circle(big, tuple(int(round(v)) for v in d), 4, (0, 200, 0), 1)
    cv2.imwrite(str(out_png), big)


def plot_view_maps(ds: Path, view: View, out_png: Path) -> None:
    """Three panels of one view: the image, the region mask and the depth along the reflected ray."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm

    from ..io.images import read_png, read_view_exr
    from ..render.truth import REGION_CODES

    img = read_png(ds / view.image)
    ch = read_view_exr(ds / view.exr)
    step = max(1, img.shape[1] // 1200)
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6), constrained_layout=True)
    ax[0].imshow(img[::step, ::step])
    ax[0].set_title(f"{view.camera}: rendered image")
    names = sorted(REGION_CODES, key=REGION_CODES.get)
    cmap = ListedColormap(["#202020", "#2b83ba", "#fdae61", "#d7191c", "#a0a0a0"])
    im = ax[1].imshow(ch["mask"][::step, ::step], cmap=cmap, norm=BoundaryNorm(np.arange(-0.5, 5), 5), interpolation="nearest")
    cb = fig.colorbar(im, ax=ax[1], ticks=range(5), shrink=0.8)
    cb.ax.set_yticklabels(names)
    ax[1].set_title("mirror region each pixel sees")
    dep = ch["depth"][::step, ::step]
    fin = dep[np.isfinite(dep) & (dep > 0)]
    im = ax[2].imshow(np.where(np.isfinite(dep) & (dep > 0), dep, np.nan) / 1000.0, cmap="viridis",
                      norm=LogNorm(vmin=max(fin.min() / 1000, 0.05), vmax=fin.max() / 1000) if fin.size else None)
    fig.colorbar(im, ax=ax[2], shrink=0.8, label="m")
    ax[2].set_title("depth along the reflected ray (m)")
    for a in ax:
        a.set_xticks([])
        a.set_yticks([])
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def geometric_scene(name: str, work: Path):
    """``name``'s scene for the geometric fidelity check: pinhole cameras and each mirror's manufacturing
    class with a smooth coat (the same surfaces; written to ``work``), so that the renderer's geometry is
    checked without the defocus and rough-chrome blur of the defaults, which move detected corners on
    purpose (``results/realism/lens.md``, ``effects.md``)."""
    import dataclasses

    from ..deform.manufacturing import write_smooth_coat_copy
    from ..scene.scene import load_scene

    sc = load_scene(name).with_reference_placement().with_pinhole_cameras()
    mirrors = []
    for m in sc.rig.mirrors:
        src = sc.deformation_spec_path(m.name)
        path = write_smooth_coat_copy(src, work / f"{src.stem}-coat0.toml", "mirrorlab report render (geometric check)")
        mirrors.append(dataclasses.replace(m, manufacturing=str(path.resolve())))
    return dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, mirrors=tuple(mirrors)))


@dataclass(frozen=True)
class SceneFidelity:
    """One rendered dataset of the report: ``kind`` (``geometric``: pinhole, smooth coat; ``defaults``: the scene
    as it is), the render check's figures (``check``: overall, per camera, passed, spp, the SB detection), the
    resolution (px), the render variant, the mean render and maps time per view (s), the feature spp and the
    deformation seed."""

    kind: str
    check: Mapping[str, Any]
    resolution: tuple[int, int]
    variant: str
    render_s_per_view: float
    maps_s_per_view: float
    feature_spp: int
    deformation_seed: int

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SceneFidelity":
        return cls(d["kind"], dict(d["check"]), tuple(d["resolution"]), d["variant"], d["render_s_per_view"],
                   d["maps_s_per_view"], d["feature_spp"], d["deformation_seed"])

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "check": dict(self.check), "resolution": list(self.resolution), "variant": self.variant,
                "render_s_per_view": self.render_s_per_view, "maps_s_per_view": self.maps_s_per_view,
                "feature_spp": self.feature_spp, "deformation_seed": self.deformation_seed}

    def summary_line(self, name: str) -> str:
        o = self.check["overall"]
        verdict = ("pass" if self.check["passed"] else "FAIL") if self.kind == "geometric" else "no bound"
        return f"{name}: mean {o['mean_px']:.3f} px, max {o['max_px']:.3f} px ({verdict})"


@dataclass(frozen=True)
class RenderReport(DocumentResult):
    """The render fidelity report (``fidelity.json`` is :meth:`to_dict`): per dataset (``SCENE`` for the defaults,
    ``SCENE-geometric``) its figures; ``out_dir`` as the caller named it."""

    scenes: Mapping[str, SceneFidelity]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "RenderReport":
        return cls({k: SceneFidelity.from_dict(v) for k, v in d["scenes"].items()}, str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report render`` prints."""
        return ([r.summary_line(name) for name, r in self.scenes.items()]
                + [f"wrote {self.out_dir}/fidelity.md, fidelity.json and overlays"])


def render_report(out_dir: str | Path = "results/render", work_dir: str | Path = "runs/render-report", *,
                  pairs: int = 2, scale: float = 1.0, echo: Callable[[str], None] | None = None) -> RenderReport:
    """Render both seed rigs at ``scale`` with deformation and assembly errors on, run the
    fidelity check, and write ``fidelity.md``, ``fidelity.json`` and overlay crops to ``out_dir``."""
    say = echo or (lambda m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(work_dir)
    rows: list[str] = []
    summary: dict[str, Any] = {"schema": "mirrorlab.render-report/1", "pairs": pairs, "scale": scale, "scenes": {}}
    for name, kind in [(n, k) for n in RENDER_SCENES for k in ("geometric", "defaults")]:
        key = f"{name}-geometric" if kind == "geometric" else name   # the dataset folder and the summary's key
        entry, lines = _render_scene(name, kind, work / key, work, out, pairs=pairs, scale=scale, say=say)
        summary["scenes"][key] = entry.to_dict()
        rows += lines
    (out / "fidelity.md").write_text(_fidelity_md(out, work, pairs, scale, rows))
    write_json_atomic(out / "fidelity.json", summary)
    return RenderReport.from_dict(summary, out_dir)


def _render_scene(name: str, kind: str, ds: Path, work: Path, out: Path, *, pairs: int, scale: float,
                  say: Callable[[str], None]) -> tuple[SceneFidelity, list[str]]:
    """Render ``name`` as ``kind`` into ``ds``, check it, draw its overlays into ``out``: its entry and its rows of
    the fidelity table."""
    from ..dataset import open as open_dataset
    from ..render.check import check_dataset
    from ..render.dataset import render_dataset
    from ..scene.scene import load_scene

    say(f"rendering {name}, {kind} ({pairs} pairs, scale {scale:g})")
    sc = geometric_scene(name, work) if kind == "geometric" else load_scene(name).with_reference_placement()
    m = render_dataset(sc, ds, pairs=pairs, scale=scale, echo=say)
    chk = check_dataset(ds)
    dset = open_dataset(ds)
    views = [v for _f, v in dset.views()]
    rt = [v.seconds["render"] for v in views]
    mt = [v.seconds["maps"] for v in views]
    K = dset.nominal_rig().intrinsics[0]     # the cameras' intrinsics (the truth surfaces are not needed here)
    cd = chk.to_dict()
    entry = SceneFidelity(kind, {**{k: cd[k] for k in ("overall", "per_camera", "passed", "spp")}, "sb": cd["sb"]},
                          (K.width, K.height), m.variant["variant"], float(np.mean(rt)), float(np.mean(mt)),
                          dset.scene().render.feature_spp, next(iter(m.rig["mirrors"].values()))["deformation"]["seed"])
    o, b = chk.overall, chk.sb
    verdict = ('pass' if chk.passed else 'FAIL') if kind == "geometric" else "(no bound)"
    rows = [f"| {name}, {kind} | {K.width}x{K.height} | {len(views)} | subpix | {o.n} | {o.mean_px:.3f} | "
            f"{o.median_px:.3f} | {o.p95_px:.3f} | {o.max_px:.3f} | {verdict} | "
            f"{np.mean(rt):.1f} | {np.mean(mt):.1f} |"]
    if b.n:
        rows.append(f"| | | {chk.sb_views_found} found, {chk.sb_views_not_found} not | SB | {b.n} | {b.mean_px:.3f} | "
                    f"{b.median_px:.3f} | {b.p95_px:.3f} | {b.max_px:.3f} | | | |")
    if kind == "geometric":
        _overlay(ds, views[0], out / f"{name}.corners.png")
        plot_view_maps(ds, views[0], out / f"{name}.{views[0].camera}.maps.png")
    else:
        _overlay(ds, views[0], out / f"{name}.defaults.corners.png")
    return entry, rows


def _fidelity_md(out: Path, work: Path, pairs: int, scale: float, rows: list[str]) -> str:
    from ..render.check import MAX_BOUND_PX, MEAN_BOUND_PX

    md = [
        "# Render fidelity: rendered corners against the exact ground truth",
        "",
        f"Regenerate: `mirrorlab report render --out {out}` (renders into `{work}`; {pairs} image pairs per rig, "
        f"scale {scale:g}, each scene's deformation (its mirrors' manufacturing classes) and assembly errors on, sensor noise on).",
        "",
        "Ground truth: exact non-central projection of each board corner through the ground-truth (deformed) "
        "mirror surface.  Measured two ways on the 8-bit sRGB image: *subpix* = `cv2.cornerSubPix` started at the "
        "nearest integer pixel, window about a third of the local square (its floor is about 0.06 px on clean "
        "renders); *SB* = `cv2.findChessboardCornersSB` (exhaustive, accuracy) on a 3x upscaled crop around the "
        "board, an independent detection with no start from the ground truth, matched one to one to the nearest "
        "ground-truth corner.",
        "",
        "Two renders per rig, same seeds, same surfaces: *geometric* (pinhole cameras, each mirror's class with a smooth "
        "coat: the renderer's geometry against the truth) and *defaults* (the scene as it is: thin lens and rough chrome, "
        "whose blur moves detected corners on purpose, see `results/realism/lens.md` and `effects.md`).",
        "",
        f"Bounds (issue), on the geometric renders: mean <= {MEAN_BOUND_PX} px, max <= {MAX_BOUND_PX} px at full "
        "resolution on both rigs.  The defaults rows have no bound: they show what the blur does to the same check.",
        "",
        "| scene | resolution | views | method | corners | mean px | median px | p95 px | max px | result | render s/view | maps s/view |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
        *rows,
        "",
        "Render time: frame at the scene's `spp` plus the board and LED windows at `feature_spp`, mean over the views "
        "as recorded when they were rendered (the first view of a run also compiles the kernels, 1 to 3 s; warm "
        "single-view figures are in `results/bench/render.json`); maps: per-pixel depth and region maps (two traced "
        "rays per pixel).  Overlays: `*.corners.png` (red cross: ground truth, green "
        "circle: refined corner, 4x nearest-neighbour zoom); `*.maps.png`: image, region mask and depth map of one view.",
        "",
    ]
    return "\n".join(md)
