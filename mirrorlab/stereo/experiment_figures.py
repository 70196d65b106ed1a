"""The distance experiment's table beside Ozawa et al. Table 2 and its figures, from ``distance.json``
(:mod:`mirrorlab.stereo.experiment`)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .geometry import CENTRED

__all__ = ["distance_table", "distance_plot", "examples_figure", "depth_resolution"]


def depth_resolution(distance_mm: np.ndarray, baseline_mm: float, f_v: float, step_px: float = 1.0) -> np.ndarray:
    """Change of the distance (mm) for a disparity step of ``step_px``: ``Y^2 step / (B f_v)``."""
    Y = np.asarray(distance_mm, float)
    return Y * Y * step_px / (baseline_mm * f_v)


def examples_figure(doc: dict[str, Any], out: Path, centre_col: int, half: int = 160) -> Path | None:
    """``examples.png``: per distance, the upper panorama around the target and each geometry's
    depth image (first repeat; hue = distance, black = no match, white = target pixels unmatched)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.images import read_png

    ex = Path(out) / "examples"
    keys = [k for k in doc["results"][next(iter(doc["results"]))]]
    names = list(doc["results"])
    if not keys or not (ex / f"{keys[0]}m" / "pano_upper.png").exists():
        return None
    cols = 1 + len(names)
    fig, ax = plt.subplots(len(keys), cols, figsize=(3.2 * cols, 1.6 * len(keys) + 0.6), squeeze=False)
    for i, k in enumerate(keys):
        pano = read_png(ex / f"{k}m" / "pano_upper.png")
        W = pano.shape[1]
        idx = np.arange(centre_col - half, centre_col + half) % W
        ax[i, 0].imshow(pano[:, idx], cmap="gray", aspect="auto")
        ax[i, 0].set_ylabel(f"{float(k):g} m", fontsize=9)
        for j, n in enumerate(names):
            f = ex / f"{k}m" / f"depth.{n}.png"
            if f.exists():
                ax[i, 1 + j].imshow(read_png(f)[:, idx], aspect="auto")
            if i == 0:
                ax[i, 1 + j].set_title(f"depth, {n}", fontsize=9)
        if i == 0:
            ax[i, 0].set_title("upper panorama", fontsize=9)
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle("distance experiment, first repeat per distance (hue: distance, log 0.3-10 m; black: no match; "
                 "white: target pixels without a match)", fontsize=9)
    fig.tight_layout()
    path = Path(out) / "examples.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def distance_table(doc: dict[str, Any]) -> str:
    """Markdown table of a distance experiment beside Ozawa et al. Table 2."""
    st = doc["settings"]
    names = list(doc["results"])
    lines = [f"# Distance experiment: {doc['scene']}", "",
             f"{st['repeats']} repeats per distance (sensor noise {'on' if st['noise'] else 'off'}, target jitter "
             f"+-{st['jitter']['distance_mm']:g} mm / +-{st['jitter']['azimuth_deg']:g} deg / +-{st['jitter']['yaw_deg']:g} deg yaw), "
             f"scale {st['scale']:g}, deformation {'on' if st['deform'] else 'off'}, assembly errors "
             f"{'on' if st['assembly'] else 'off'}; panorama {st['panorama']['width']}x{st['panorama']['height']} "
             f"(elevation {st['panorama']['elevation_deg'][0]:g}..{st['panorama']['elevation_deg'][1]:g} deg), "
             f"StereoSGBM {st['matcher']['mode']} block {st['matcher']['block_size']}, {st['matcher']['num_disparities']} disparities.",
             "", "Geometries: " + "; ".join(f"`{n}` = {g['source']} geometry, {g['expansion']} expansion, distance by "
                                            f"{g['distance']}, baseline {g['baseline_mm']:.1f} mm"
                                            for n, g in doc["geometries"].items()), "",
             *_centre_lines(doc),
             "Measured: the median of the SGM distances over the target's central 60 % (Ozawa's method: "
             "semi-global matching, then distance); refined: the disparity of that region by direct photometric "
             "alignment (a plane of disparities with gain and offset, Gauss-Newton from the SGM values), at the "
             "target's centre.  Relative error (RE): mean over the repeats of |measured - actual| / actual, each "
             "repeat against its own jittered actual distance; sd: standard deviation of the measured distances; "
             "1 px: distance change for one pixel of disparity (Y^2 / (B f_v)).  (n of N): only n of the N repeats had "
             "enough matched target pixels (at least 10 % of the region); the others are failures with their reason "
             "in distance.json.", ""]
    head = "| actual (m) | Ozawa measured (m) | Ozawa MAE (m) | Ozawa RE (%) |"
    sep = "|---|---|---|---|"
    for n in names:
        head += f" {n} measured (m) | {n} MAE (m) | {n} RE (%) | {n} sd (m) | {n} refined RE (%) |"
        sep += "---|---|---|---|---|"
    head += " 1 px (m) |"
    sep += "---|"
    lines += [head, sep]
    keys = list(doc["results"][names[0]])
    for k in keys:
        oz = doc["ozawa_table2"].get(k)
        row = f"| {float(k):.2f} | " + (" | ".join(f"{v:.2f}" if i < 2 else f"{v:.1f}" for i, v in enumerate(oz)) if oz else "- | - | -") + " |"
        for n in names:
            s = doc["results"][n][k]
            if not s.get("n"):
                row += " failed | - | - | - | - |"
                continue
            rf = s.get("refined", {})
            fails = f" ({s['n']} of {s['n'] + s['failed']})" if s["failed"] else ""
            row += (f" {s['measured_m']:.3f}{fails} | {s['mean_abs_error_m']:.3f} | {s['relative_error_pct']:.2f} | {s['std_m']:.3f} |"
                    + (f" {rf['relative_error_pct']:.2f} |" if rf.get("n") else " - |"))
        row += f" {doc['results'][names[0]][k]['resolution_1px_mm'] / 1000:.3f} |"
        lines.append(row)
    def worst(n, key=None):
        vals = [(s.get(key, {}) if key else s).get("relative_error_pct", float("nan")) for s in doc["results"][n].values()]
        return max(vals) if vals else float("nan")

    lines += ["", "Max relative error: " + "; ".join(f"{n} {worst(n):.2f} % (refined {worst(n, 'refined'):.2f} %)"
                                                      for n in names)
              + "; Ozawa et al. 2.6 %.", "", f"Redo: `{doc['redo']}`"
              + (f" (code at commit {doc['commit']})" if doc.get("commit") else ""), ""]
    return "\n".join(lines)


def _centre_lines(doc: dict[str, Any]) -> list[str]:
    """The image centres a ``nominal-centred`` geometry measured (none: no lines)."""
    c = doc["geometries"].get(CENTRED, {}).get("image_centre")
    if not c:
        return []
    return ["Image centres of `nominal-centred` (the mirror's rim found in one frame; x, y px): " + "; ".join(
        f"{cam}: detected ({v['detected_px'][0]:.2f}, {v['detected_px'][1]:.2f}), nominal ({v['nominal_px'][0]:.2f}, "
        f"{v['nominal_px'][1]:.2f}), as-built rim ({v['true_rim_centre_px'][0]:.2f}, {v['true_rim_centre_px'][1]:.2f}), "
        f"detected - true ({v['detected_minus_true_px'][0]:+.3f}, {v['detected_minus_true_px'][1]:+.3f})"
        for cam, v in c.items()) + ".", ""]


def distance_plot(doc: dict[str, Any], path: Path) -> Path:
    """Relative error against distance per geometry, Ozawa's, and the analytic depth resolution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    oz = doc["ozawa_table2"]
    xs = np.array([float(k) for k in oz])
    a1.plot(xs, [v[0] for v in oz.values()], "k^--", label="Ozawa et al. (real)")
    a2.plot(xs, [max(v[2], 0.01) for v in oz.values()], "k^--", label="Ozawa et al. (real; 0.0 % drawn at 0.01)")
    a2.axhline(1.0, color="r", lw=0.8, ls="--", label="target 1 %")
    B, fv = None, None
    for n, res in doc["results"].items():
        ks = [k for k in res if res[k].get("n")]
        x = np.array([res[k]["actual_m"] for k in ks])
        a1.errorbar(x, [res[k]["measured_m"] for k in ks], yerr=[res[k]["std_m"] for k in ks], fmt="o-", capsize=3, label=n)
        line, = a2.plot(x, [res[k]["relative_error_pct"] for k in ks], "o-", label=f"{n} (SGM median)")
        kr = [k for k in ks if res[k].get("refined", {}).get("n")]
        if kr:
            a2.plot([res[k]["actual_m"] for k in kr], [res[k]["refined"]["relative_error_pct"] for k in kr], "s--",
                    color=line.get_color(), label=f"{n} (refined)")
        B, fv = doc["geometries"][n]["baseline_mm"], doc["geometries"][n]["f_v_px"]
    xx = np.linspace(0.5, max(xs.max(), 1.0) * 1.05, 100)
    a1.plot(xx, xx, color="0.7", lw=0.8)
    if B:
        for step, ls in ((1.0, ":"), (1 / 16, "-.")):
            a2.plot(xx, depth_resolution(xx * 1000, B, fv, step) / (xx * 1000) * 100, color="0.4", ls=ls,
                    label=f"{'1' if step == 1 else '1/16'} px disparity step")
    a1.set_xlabel("actual distance (m)")
    a1.set_ylabel("measured distance (m)")
    a2.set_xlabel("actual distance (m)")
    a2.set_ylabel("relative error (%)")
    a2.set_yscale("log")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3, which="both")
    fig.suptitle(f"{doc['scene']}: distance experiment ({doc['settings']['repeats']} repeats per distance)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
