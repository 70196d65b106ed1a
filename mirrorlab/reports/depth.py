"""``mirrorlab report depth``: dense depth quality of both rigs against the renderer's ground truth.

One frame of each seed rig (full resolution, the scene's board and targets, depth/region maps on)
is rendered into the work folder if missing; each geometry (nominal CAD, as-built truth, and a
calibration if one is given or found) measures it; ``results/depth/dense.md`` and ``dense.json``
list the matched fraction, median and 90th-percentile relative error, and the matched fractions
on featureless and textured pixels; per rig and geometry the depth image and the quality figure.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

from ..provenance import redo_command
from ..serialize import DocumentResult, write_json_atomic

__all__ = ["depth_report", "DepthReport", "DepthRow", "dense_table", "RIGS"]

RIGS = ("ozawa2023-vertical", "jud2014-compact")


@dataclass(frozen=True)
class DepthRow:
    """One rig's frame measured through one geometry: the expansion and distance methods, the panorama (px) and its
    elevation band (deg), the baseline (mm), the matcher's disparities, the first frame's time (s) and the depth
    quality against the renderer's truth (``quality``: matched fractions, relative errors (%), ...)."""

    rig: str
    geometry: str
    expansion: str
    distance: str
    panorama: str
    elevation_deg: tuple[float, float]
    baseline_mm: float
    disparities: int
    time_per_frame_s: float
    quality: Mapping[str, Any] = field(default_factory=dict)

    _OWN = ("rig", "geometry", "expansion", "distance", "panorama", "elevation_deg", "baseline_mm", "disparities",
            "time_per_frame_s")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DepthRow":
        return cls(*(d[k] for k in cls._OWN), {k: v for k, v in d.items() if k not in cls._OWN})

    def to_dict(self) -> dict[str, Any]:
        return {"rig": self.rig, "geometry": self.geometry, "expansion": self.expansion, "distance": self.distance,
                "panorama": self.panorama, "elevation_deg": list(self.elevation_deg), "baseline_mm": self.baseline_mm,
                "disparities": self.disparities, "time_per_frame_s": self.time_per_frame_s, **self.quality}

    def summary_line(self) -> str:
        q = self.quality
        return (f"{self.rig} {self.geometry}: matched {q.get('matched_fraction', 0) * 100:.1f} %, median "
                f"{q.get('median_rel_error_pct')} %, p90 {q.get('p90_rel_error_pct')} %")


@dataclass(frozen=True)
class DepthReport(DocumentResult):
    """The dense depth report (``dense.json`` is :meth:`to_dict`): a row per rig and geometry; ``out_dir`` as the
    caller named it."""

    rows: tuple[DepthRow, ...]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "DepthReport":
        return cls(tuple(DepthRow.from_dict(r) for r in d["rows"]), str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report depth`` prints."""
        return [r.summary_line() for r in self.rows] + [f"wrote {self.out_dir}/dense.md, dense.json and figures"]


def depth_report(out: str | Path = "results/depth", work: str | Path = "runs/depth", scale: float = 1.0, *,
                 calibrations: dict[str, str] | None = None, calib_work: str | Path = "runs/calib",
                 echo: Callable[[str], None] | None = None) -> DepthReport:
    """Render (if missing) and measure one frame of each rig of :data:`RIGS` through each geometry, into ``out``.
    ``calibrations``: per rig a CALIB.json; default: the calibration of the scene's
    ``stereo.calibration_model`` that ``mirrorlab report calibration`` keeps in ``calib_work``."""
    from ..dataset import open as open_dataset
    from ..render.dataset import render_dataset
    from ..scene.scene import load_scene
    from .calibration import calibration_path

    say = echo or (lambda m: None)
    out_dir = out
    out, work = Path(out), Path(work)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for rig in RIGS:
        st = load_scene(rig).stereo
        ds = work / f"{rig}-frame"
        say(f"{rig}: frame in {ds}")
        render_dataset(load_scene(rig).with_reference_placement(), ds, pairs=1, scale=scale, seed=st.report_seed, maps=True, progress=False, echo=say)
        dset = open_dataset(ds)
        cp = calibrations.get(rig) if calibrations is not None else calibration_path(calib_work, rig, st.calibration_model)
        for name, make in _geometries(dset, ds, cp, scale, say):
            rows.append(_depth_row(rig, name, make(), ds / "frames" / "0000", out, work, say).to_dict())
    doc = {"schema": "mirrorlab.depth-report/1", "rows": rows,
           "redo": redo_command("report depth", (), {"out": out, "work": work, "scale": scale})}
    write_json_atomic(out / "dense.json", doc)
    (out / "dense.md").write_text(dense_table(doc))
    return DepthReport.from_dict(doc, out_dir)


def _geometries(dset, ds: Path, cp: str | Path | None, scale: float,
                say: Callable[[str], None]) -> list[tuple[str, Callable[[], Any]]]:
    """The geometries the frame of dataset ``dset`` (folder ``ds``) is measured through: nominal, truth and, at full
    resolution, the calibration ``cp`` where it exists; each as (name, maker)."""
    from ..stereo.geometry import from_calibration, from_dataset

    geoms = [("nominal", lambda: from_dataset(dset, "nominal")), ("truth", lambda: from_dataset(dset, "truth"))]
    if cp and Path(cp).exists() and scale == 1.0:
        geoms.append((f"calibration {Path(cp).name}", lambda cp=cp: from_calibration(cp, ds / "scene.json")))
    elif cp:
        say(f"  no calibration {cp} (run `mirrorlab report calibration` for it); skipped")
    return geoms


def _depth_row(rig: str, name: str, g, fdir: Path, out: Path, work: Path, say: Callable[[str], None]) -> DepthRow:
    """The frame ``fdir`` measured through geometry ``g`` (in ``work/RIG-depth/KIND``); its figures copied to
    ``out/RIG/KIND``."""
    from ..stereo.run import default_spec, depth_frame

    spec = default_spec(g)
    kind = name.split()[0]
    say(f"  {name}: depth")
    doc = depth_frame([str(fdir)], work / f"{rig}-depth" / kind, g, spec, echo=say).to_dict()
    d = out / rig / kind
    d.mkdir(parents=True, exist_ok=True)
    for f in ("depth.png", "quality.png", "depth.json"):
        src = work / f"{rig}-depth" / kind / f
        if src.exists():
            shutil.copyfile(src, d / f)
    return DepthRow(rig, name, doc["expansion"], doc["distance_method"], f"{spec.width}x{spec.height}",
                    tuple(spec.elevation_deg), doc["baseline_mm"], doc["matcher"]["num_disparities"],
                    doc["timing_s"]["total"], dict(doc.get("quality", {})))


def _f(v, fmt="{:.2f}"):
    return "-" if v is None else fmt.format(v)


def dense_table(doc: Mapping[str, Any]) -> str:
    lines = ["# Dense depth against the renderer's ground truth", "",
             "One rendered frame per rig (full resolution, the scene's checkerboard and targets in a textured room, "
             "sensor noise on), StereoSGBM (3-way, block 5) on the two panoramas.  Truth: the distance from the "
             "stereo axis of the world point each upper-panorama pixel images (renderer's depth map along the "
             "as-built reflected ray).  Matched: pixels with a disparity among those with truth in the mirror's "
             "stereo region.  Featureless: local grey-level sd < 2 over 7x7 px (posts, stand, flat parts); "
             "the quality figures show where matching fails (featureless parts, the repetitive checkerboard).", "",
             "| rig | geometry | expansion / distance | panorama | baseline (mm) | matched (%) | median rel. error (%) | "
             "p90 rel. error (%) | within 5 % | matched on featureless / textured (%) | first frame (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        mf = r.get("matched_fraction")
        lines.append(
            f"| {r['rig']} | {r['geometry']} | {r['expansion']} / {r['distance']} | {r['panorama']} "
            f"({r['elevation_deg'][0]:.1f}..{r['elevation_deg'][1]:.1f} deg) | {r['baseline_mm']:.1f} | "
            f"{_f(mf * 100 if mf is not None else None, '{:.1f}')} | {_f(r.get('median_rel_error_pct'))} | "
            f"{_f(r.get('p90_rel_error_pct'))} | {_f(r.get('within_5pct') * 100 if r.get('within_5pct') is not None else None, '{:.1f}')} % | "
            f"{_f((r.get('matched_fraction_featureless') or 0) * 100, '{:.1f}')} / "
            f"{_f((r.get('matched_fraction_textured') or 0) * 100, '{:.1f}')} | {r['time_per_frame_s']:.3f} |")
    lines += ["", "First frame: the time of this single run, including one-off costs (fixed-point maps, compiled "
              "kernels); per-frame timings are in results/bench/depth.json.", "",
              f"Redo: `{doc['redo']}` (the frames are rendered into the work folder if missing).", ""]
    return "\n".join(lines)
