"""Plots of a rig's figures of merit (:mod:`mirrorlab.scene.metrics`): its coverage, depth resolution and angular
resolution."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .metrics import DesignMetrics

__all__ = ["metrics_plots"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def metrics_plots(m: DesignMetrics, out_dir: str | Path, stem: str = "metrics") -> list[Path]:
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
