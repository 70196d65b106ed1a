"""Plots a person would rather look at than read (matplotlib, Agg backend, PNG)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .design.mirror import MirrorDesign
from .surfaces.heightfield import HeightField

__all__ = ["deviation_stats", "plot_deviation_map"]


def _grid(r_in: float, r_out: float, n_r: int = 240, n_phi: int = 720) -> tuple[np.ndarray, np.ndarray]:
    r = np.linspace(r_in, r_out, n_r)
    phi = 2 * np.pi * np.arange(n_phi) / n_phi
    return np.meshgrid(r, phi, indexing="ij")


def deviation_stats(hf: HeightField, r_in: float, r_out: float) -> dict[str, float]:
    """Deviation statistics (mm) of a height field's grid part over ``r_in..r_out``.

    ``asym_*``: deviation from the rotationally averaged surface (Jud Fig. 10);
    ``total_*``: deviation from the base (design) surface.
    """
    R, P = _grid(r_in, r_out)
    dz = hf.deviation_derivatives(R, P).z
    asym = dz - dz.mean(axis=1, keepdims=True)
    return {
        "asym_max_abs_mm": float(np.abs(asym).max()),
        "asym_ptp_mm": float(asym.max() - asym.min()),
        "asym_rms_mm": float(np.sqrt(np.mean(asym**2))),
        "total_min_mm": float(dz.min()),
        "total_max_mm": float(dz.max()),
        "total_rms_mm": float(np.sqrt(np.mean(dz**2))),
    }


def plot_deviation_map(
    hf: HeightField,
    design: MirrorDesign,
    path: str | os.PathLike,
    title: str = "",
    vmax_mm: float = 0.25,
) -> Path:
    """Write a PNG like Jud et al. Fig. 10: deviation from the rotationally averaged surface.

    Three panels: (a) deviation from the rotational average, colour scale
    ``-vmax_mm .. +vmax_mm`` (blue to red); (b) total deviation from the design;
    (c) the rotational average of the deviation against radius with its
    min/max band.  The rim junction is drawn dashed.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    p = design.profile
    R, P = _grid(p.inner_radius, p.outer_radius)
    dz = hf.deviation_derivatives(R, P).z
    mean = dz.mean(axis=1)
    asym = dz - mean[:, None]
    fig = plt.figure(figsize=(15, 5.2))
    Pc = np.concatenate([P, P[:, :1] + 2 * np.pi], axis=1)
    Rc = np.concatenate([R, R[:, :1]], axis=1)

    def polar(idx: int, data: np.ndarray, vmax: float, label: str, sub: str) -> None:
        ax = fig.add_subplot(1, 3, idx, projection="polar")
        dc = np.concatenate([data, data[:, :1]], axis=1)
        m = ax.pcolormesh(Pc, Rc, dc, cmap="RdBu_r", vmin=-vmax, vmax=vmax, shading="gouraud")
        if p.has_rim:
            t = np.linspace(0, 2 * np.pi, 361)
            ax.plot(t, np.full_like(t, p.rim_junction_radius), "k--", lw=0.8)
        ax.set_ylim(0, p.outer_radius)
        ax.set_yticklabels([])
        ax.set_title(sub, fontsize=10)
        cb = fig.colorbar(m, ax=ax, shrink=0.8, pad=0.08)
        cb.set_label(label)

    polar(1, asym, vmax_mm, "mm", f"(a) deviation from rotational average\nmax |.| = {np.abs(asym).max():.3f} mm")
    tv = max(float(np.abs(dz).max()), 1e-6)
    polar(2, dz, tv, "mm", f"(b) deviation from design\nrange {dz.min():.3f} .. {dz.max():.3f} mm")
    ax = fig.add_subplot(1, 3, 3)
    r = R[:, 0]
    ax.fill_between(r, dz.min(axis=1) * 1e3, dz.max(axis=1) * 1e3, color="0.8", label="min..max over phi")
    ax.plot(r, mean * 1e3, "k", label="rotational average")
    if p.has_rim:
        ax.axvline(p.rim_junction_radius, color="k", ls="--", lw=0.8, label="rim junction")
    ax.set_xlabel("r (mm)")
    ax.set_ylabel("dz (um)")
    ax.set_title("(c) deviation against radius", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.suptitle(title or f"{design.name}: surface deviation", fontsize=12)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
    return path
