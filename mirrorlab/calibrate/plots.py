"""Calibration and score plots: residual map per camera, surface error map per mirror (Agg, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["residual_maps", "surface_error_maps"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def residual_maps(result, path: str | Path, title: str = "", scale: float | None = None) -> Path:
    """One panel per camera: corners at their detected pixel, arrows = residual (magnified), colour = |residual|."""
    plt = _plt()
    st, obs, res = result.state, result.obs, result.residuals_px
    e = np.linalg.norm(res, axis=1)
    n = len(st.camera_names)
    fig, axs = plt.subplots(1, n, figsize=(6.5 * n, 5.2), squeeze=False)
    vmax = float(np.percentile(e, 99)) if e.size else 1.0
    scale = scale or (60.0 / max(vmax, 1e-9))
    for c, ax in enumerate(axs[0]):
        K = st.intrinsics[c]
        s = obs.camera == c
        if s.any():
            p, r = obs.px[s], res[s]
            ax.quiver(p[:, 0], p[:, 1], r[:, 0] * scale, r[:, 1] * scale, e[s], angles="xy", scale_units="xy", scale=1,
                      cmap="viridis", clim=(0, vmax), width=0.002)
            sc = ax.scatter(p[:, 0], p[:, 1], c=e[s], s=3, cmap="viridis", vmin=0, vmax=vmax)
            fig.colorbar(sc, ax=ax, label="reprojection error (px)")
            rms = float(np.sqrt(np.mean(e[s] ** 2)))
        else:
            rms = float("nan")
        ax.set_xlim(0, K.width)
        ax.set_ylim(K.height, 0)
        ax.set_aspect("equal")
        ax.set_title(f"{st.camera_names[c]}: rms {rms:.3f} px, n={int(s.sum())} (arrows x{scale:.0f})")
    fig.suptitle(title or "residuals (predicted - detected)")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def surface_error_maps(maps: dict[str, dict], path: str | Path, title: str = "") -> Path:
    """Per mirror a polar map of the height error (um) over the region the cameras use (like Jud Fig. 10)."""
    plt = _plt()
    n = len(maps)
    fig, axs = plt.subplots(1, n, figsize=(5.6 * n, 5.0), subplot_kw={"projection": "polar"}, squeeze=False)
    for ax, (name, m) in zip(axs[0], maps.items()):
        R, P, E = m["r"], m["phi"], m["error_um"]
        v = float(np.nanpercentile(np.abs(E), 99)) or 1.0
        pc = ax.pcolormesh(P, R, E, cmap="RdBu_r", vmin=-v, vmax=v, shading="auto")
        ax.set_title(f"{name}: rms {m['rms_um']:.2f} um, max {m['max_um']:.2f} um")
        ax.set_yticklabels([])
        fig.colorbar(pc, ax=ax, label="calibrated - true height (um)", shrink=0.8)
    fig.suptitle(title or "surface error after removing the gauge freedoms")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
