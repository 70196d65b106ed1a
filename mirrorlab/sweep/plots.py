"""Plots of the design loop: a rig's coverage, depth resolution and angular resolution; a sweep's figures
against its parameters and the Pareto front of chosen figures."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["metrics_plots", "sweep_plots", "pareto_mask"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def metrics_plots(m, out_dir: str | Path, stem: str = "metrics") -> list[Path]:
    """``STEM.coverage.png`` (each camera's azimuth coverage against elevation, occluded and not, and the
    common band), ``STEM.depth.png`` (depth step for one pixel and depth sigma against range),
    ``STEM.resolution.png`` (px per degree along elevation over the fan of rays, per camera)."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    bins = m.maps.get("elevation_bins_deg")
    if bins is not None:
        fig, ax = plt.subplots(figsize=(7, 4))
        for name, c in m.maps["cameras"].items():
            line, = ax.plot(bins, c["coverage"], label=f"camera {name}")
            ax.plot(bins, c["coverage_unoccluded"], ls=":", color=line.get_color(), label=f"camera {name}, no occlusion")
        if "common_coverage" in m.maps:
            ax.fill_between(bins, 0, m.maps["common_coverage"], color="0.8", label="both")
        band = (m.pair or {}).get("common_band_deg")
        ax.set(xlabel="elevation (deg, rig frame)", ylabel="fraction of azimuths seen", ylim=(0, 1.05),
               title=f"{m.scene}: stereo coverage" + (f" (common {band[0]:+.0f}..{band[1]:+.0f} deg)" if band else ""))
        ax.legend(fontsize=7)
        fig.tight_layout()
        files.append(out / f"{stem}.coverage.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    if m.pair and m.pair.get("depth"):
        d = [r for r in m.pair["depth"] if r["step_1px_mm"] is not None]
        if d:
            fig, ax = plt.subplots(figsize=(6, 4))
            R = [r["range_mm"] for r in d]
            ax.loglog(R, [r["step_1px_mm"] for r in d], "o-", label="range step for 1 px (either image)")
            ax.loglog(R, [r["sigma_mm"] for r in d], "s--", label=f"sigma for {m.pair['noise_px']:.3g} px noise")
            ax.set(xlabel="range (mm)", ylabel="mm", title=f"{m.scene}: depth resolution (elevation {m.pair['depth_elevation_deg']:+.0f} deg)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            files.append(out / f"{stem}.depth.png")
            fig.savefig(files[-1], dpi=110)
            plt.close(fig)
    cams = m.maps.get("cameras", {})
    if cams:
        fig, axs = plt.subplots(2, len(cams), figsize=(5 * len(cams), 7.5), squeeze=False)
        for j, (name, c) in enumerate(cams.items()):
            res = c["resolution"]
            for i, (key, what) in enumerate((("radial_px_per_deg", "along elevation"), ("tangential_px_per_deg", "along azimuth"))):
                ax = axs[i][j]
                v = res[key]
                ok = np.isfinite(v)
                sc = ax.scatter(res["azimuth_deg"][ok], res["elevation_deg"][ok], c=v[ok], s=4, cmap="viridis")
                fig.colorbar(sc, ax=ax, label=f"px per deg ({what})")
                ax.set(xlabel="azimuth (deg)", ylabel="elevation (deg)", title=f"camera {name}: {what}")
        fig.suptitle(f"{m.scene}: angular resolution")
        fig.tight_layout()
        files.append(out / f"{stem}.resolution.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def pareto_mask(values: np.ndarray, senses: Sequence[str]) -> np.ndarray:
    """Rows of ``values`` ``(N, K)`` not dominated by any other (``senses``: ``max`` or ``min`` per column;
    rows with a NaN are never on the front)."""
    v = np.asarray(values, float) * np.array([-1.0 if s == "max" else 1.0 for s in senses])
    ok = np.all(np.isfinite(v), 1)
    front = ok.copy()
    for i in np.nonzero(ok)[0]:
        others = v[ok]
        dom = np.all(others <= v[i], 1) & np.any(others < v[i], 1)
        front[i] = not dom.any()
    return front


def sweep_plots(rows: list[dict[str, Any]], params: Sequence[str], figures: Sequence[str], out_dir: str | Path,
                pareto: Sequence[tuple[str, str]] = ()) -> list[Path]:
    """``figures.png``: each figure against each parameter (one panel per pair); ``pareto.png``: the first
    two Pareto objectives against each other, the front marked."""
    plt = _plt()
    out = Path(out_dir)
    files = []
    ok_rows = [r for r in rows if r.get("status") == "ok"]
    num_params = [p for p in params if all(isinstance(r.get(p), (int, float)) for r in ok_rows) and ok_rows]
    if ok_rows and num_params and figures:
        one = len(num_params) == 1          # one parameter: the figures side by side, four to a row
        nr, nc = ((math.ceil(len(figures) / 4), min(4, len(figures))) if one else (len(figures), len(num_params)))
        fig, axs = plt.subplots(nr, nc, figsize=(3.6 * nc, 2.6 * nr), squeeze=False)
        for ax in axs.ravel()[len(figures):] if one else ():
            ax.set_visible(False)
        for i, f in enumerate(figures):
            for j, p in enumerate(num_params):
                ax = axs[i // 4][i % 4] if one else axs[i][j]
                others = [q for q in num_params if q != p]
                groups: dict[tuple, list] = {}
                for r in ok_rows:
                    groups.setdefault(tuple(r.get(q) for q in others), []).append(r)
                for key, g in sorted(groups.items(), key=lambda kv: str(kv[0])):
                    g = sorted(g, key=lambda r: r[p])
                    y = [np.nan if r.get(f) is None else r.get(f) for r in g]
                    ax.plot([r[p] for r in g], y, "o-", ms=3,
                            label=", ".join(f"{q}={v:g}" for q, v in zip(others, key)) if others else None)
                ax.set(xlabel=p if (one or i == nr - 1) else "", ylabel=f if (one or j == 0) else "")
                ax.tick_params(labelsize=7)
                ax.xaxis.label.set_size(8)
                ax.yaxis.label.set_size(8)
                if others and i == 0 and j == 0 and len(groups) <= 8:
                    ax.legend(fontsize=6)
        fig.tight_layout()
        files.append(out / "figures.png")
        fig.savefig(files[-1], dpi=100)
        plt.close(fig)
    if len(pareto) >= 2 and ok_rows:
        (f1, s1), (f2, s2) = pareto[0], pareto[1]
        V = np.array([[np.nan if r.get(f1) is None else r[f1], np.nan if r.get(f2) is None else r[f2]] for r in ok_rows], float)
        front = pareto_mask(np.array([[np.nan if r.get(f) is None else r[f] for f, _ in pareto] for r in ok_rows], float),
                            [s for _, s in pareto])
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.scatter(V[~front, 0], V[~front, 1], s=14, color="0.6", label="dominated")
        order = np.argsort(V[front, 0])
        ax.plot(V[front, 0][order], V[front, 1][order], "o-", color="C3", label="Pareto front")
        ax.set(xlabel=f"{f1} ({s1})", ylabel=f"{f2} ({s2})", title="Pareto front" + (f" (of {len(pareto)} objectives)" if len(pareto) > 2 else ""))
        ax.legend(fontsize=8)
        fig.tight_layout()
        files.append(out / "pareto.png")
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)
    return files


def _fmt(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return f"{v:.4g}" if isinstance(v, float) else str(v)
