"""Calibration and score plots: residual map per camera, surface error map per mirror (Agg, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["residual_maps", "surface_error_maps", "uncertainty_plot"]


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


def uncertainty_plot(desc: dict, path: str | Path, title: str = "") -> Path:
    """Predicted height sigma maps (um, total) per mirror over (r, phi), and depth sigma against range."""
    plt = _plt()
    mirrors = desc.get("mirrors", {})
    n = len(mirrors) + 1
    fig, axs = plt.subplots(1, n, figsize=(5.2 * n, 4.4), squeeze=False)
    for ax, (name, e) in zip(axs[0], mirrors.items()):
        part = e.get("total") or e["noise"]
        S = np.asarray(part["sigma_um"])
        r, phi = np.asarray(e["r_mm"]), np.degrees(np.asarray(e["phi_rad"]))
        im = ax.pcolormesh(phi, r, S, shading="auto", cmap="magma")
        fig.colorbar(im, ax=ax, label="height sigma (um)")
        ax.set_xlabel("phi (deg)")
        ax.set_ylabel("r (mm)")
        ax.set_title(f"mirror {name}: rms {part['height_rms_um']:.1f} um, piston {part['piston_sigma_um']:.1f}, "
                     f"shape {part['shape_rms_um']:.1f}", fontsize=9)
    ax = axs[0][-1]
    rows = [r for r in desc.get("depth_against_range", []) if "noise" in r]
    if rows:
        rng = np.array([r["range_mm"] for r in rows]) / 1e3
        for part, style in (("noise", "-o"), ("total", "--s")):
            if part in rows[0]:
                ax.plot(rng, [r[part]["depth_sigma_mm"] for r in rows], style, label=part)
        ax.plot(rng, [r["pixel_noise_depth_sigma_mm"] for r in rows], ":", label="new pixels' noise alone")
        ax.set_yscale("log")
        ax.set_xlabel("range (m)")
        ax.set_ylabel("depth sigma (mm)")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(f"depth sigma (pixel noise {desc.get('sigma_px', float('nan')):.3f} px)", fontsize=9)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    from ..atomic import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)
    return Path(path)
