"""Reference tables and plots committed under ``results/``, each from one command.

``mirrorlab report foundation --out results/foundation`` regenerates
``results/foundation/``: CAD export accuracy of every preset, the default
deformation of each (statistics and Jud Fig. 10 style maps), and how well
even polynomials of Jud eq. 2 can represent each design profile at all.
"""

from __future__ import annotations

import platform
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .serialize import write_json_atomic

__all__ = ["foundation_report"]


def foundation_report(out_dir: str | Path, tolerances: tuple[float, ...] = (0.005, 0.002, 0.001), seed: int = 1,
                      echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write ``out_dir/{foundation.json, cad_export.md, deformation.md, poly_capacity.md, *.deviation.png}``."""
    from .cad import export_design
    from .deform import Deformation, DeformationSpec
    from .deform.products import write_deformation_products
    from .design import load_design, preset_names
    from .pipeline import versions
    from .surfaces import EvenPolynomial

    say = echo or (lambda _m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows_cad, rows_def, rows_poly = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name in preset_names():
            d = load_design(name)
            for tol in tolerances:
                say(f"{name}: export at {tol * 1000:g} um")
                s = export_design(d, Path(tmp) / f"{name}-{tol}", tolerance=tol)
                rs = s["reflective_surface"]
                rows_cad.append({
                    "design": name, "tolerance_um": tol * 1000, "triangles": s["tessellation"]["triangles"],
                    "watertight": s["watertight"], "volume_error_percent": s["volume_mm3"]["stl_error_percent"],
                    "brep_max_error_um": rs["brep_max_error_um"],
                    "stl_vertex_max_sag_error_um": rs["stl_vertex_max_sag_error_um"],
                    "stl_facet_max_sag_error_um": rs["stl_facet_max_sag_error_um"],
                    "mass_g": s["mass_g"], "export_s": s["timing_s"]["total"],
                })
            say(f"{name}: deformation seed {seed}")
            t0 = time.perf_counter()
            ds = write_deformation_products(Deformation(d, DeformationSpec(seed=seed)), Path(tmp) / f"{name}-def",
                                            mesh_resolution=(64, 256), write_stl=False)
            shutil.copy(Path(tmp) / f"{name}-def" / ds["files"]["deviation_plot"], out / f"{name}.deviation.png")
            st = ds["stats"]
            rows_def.append({"design": name, "seed": seed, **{k: v * 1000 for k, v in st.items()},
                             "grid": f"{ds['grid']['n_r']}x{ds['grid']['n_phi']}",
                             "interp_max_um": ds["heightfield_interpolation_error"]["max_mm"] * 1000,
                             "seconds": time.perf_counter() - t0})
            p = d.profile
            r = np.linspace(p.stereo_inner_radius, p.outer_radius, 600)
            for k in (2, 4, 6, 8, 10):
                fit = EvenPolynomial.fit(r, p.z(r), k, p.outer_radius)
                rows_poly.append({"design": name, "k": k,
                                  "max_error_um": float(np.abs(fit.sag(r, 0) - p.z(r)).max() * 1000)})

    def table(rows: list[dict[str, Any]], cols: list[tuple[str, str, str]]) -> str:
        head = "| " + " | ".join(c[1] for c in cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n"
        return head + "".join("| " + " | ".join(format(r[c[0]], c[2]) for c in cols) + " |\n" for r in rows)

    cad_md = ("# CAD export accuracy of the presets\n\nRegenerate: `mirrorlab report foundation --out results/foundation`."
              " Tolerance is the tessellation's linear deflection. B-rep error: exported solid's reflective faces "
              "against the analytic profile; STL vertex / facet error: sag error of the STL at its vertices and at "
              "triangle centroids and edge midpoints (what the deflection bounds). Volume error: STL against the "
              "analytic volume of the revolved profile minus pocket and holes.\n\n"
              + table(rows_cad, [("design", "design", "s"), ("tolerance_um", "tolerance (um)", "g"),
                                 ("triangles", "triangles", "d"), ("watertight", "watertight", ""),
                                 ("volume_error_percent", "volume error (%)", "+.4f"),
                                 ("brep_max_error_um", "B-rep max error (um)", ".1e"),
                                 ("stl_vertex_max_sag_error_um", "STL vertex max (um)", ".1e"),
                                 ("stl_facet_max_sag_error_um", "STL facet max (um)", ".3f"),
                                 ("mass_g", "mass (g)", ".1f"), ("export_s", "export (s)", ".2f")]))
    def_md = (f"# Default manufacturing deformation (seed {seed})\n\nObjet Eden 350V print (16 um layers), hand "
              "sanding (0.3 mm smoothing, asymmetric removal scaled to 0.25 mm, Jud et al. Fig. 10), chrome coat. "
              "`asym`: deviation from the rotationally averaged surface; `total`: from the design. Maps: "
              "`<design>.deviation.png`. `interp max`: worst difference between the ground-truth height field and "
              "the analytic deformation at cell centres.\n\n"
              + table(rows_def, [("design", "design", "s"), ("asym_max_abs_mm", "asym max abs (um)", ".1f"),
                                 ("asym_rms_mm", "asym rms (um)", ".1f"), ("total_min_mm", "total min (um)", ".1f"),
                                 ("total_max_mm", "total max (um)", ".1f"), ("grid", "grid", "s"),
                                 ("interp_max_um", "interp max (um)", ".3f"), ("seconds", "time (s)", ".1f")]))
    poly_md = ("# How well Jud eq. 2 (even polynomial) can represent each design profile\n\n"
               "Least-squares fit over the stereo part (rim junction or aperture to the outer radius), max |error|. "
               "A central hyperboloid is even in r and is fitted to nanometres by k = 6; the radially offset "
               "profile of the compact rig (r0 = 10 mm) is not even in r and keeps micrometre errors at k = 10, "
               "one reason for the polynomial model's weaker results in Jud et al. Table 1b.\n\n"
               + table(rows_poly, [("design", "design", "s"), ("k", "k", "d"), ("max_error_um", "max error (um)", ".3g")]))
    (out / "cad_export.md").write_text(cad_md)
    (out / "deformation.md").write_text(def_md)
    (out / "poly_capacity.md").write_text(poly_md)
    summary = {"schema": "mirrorlab.report.foundation/1", "command": f"mirrorlab report foundation --out {out_dir}",
               "machine": {"platform": platform.platform(), "processor": platform.processor()},
               "versions": versions(), "cad_export": rows_cad, "deformation": rows_def, "poly_capacity": rows_poly}
    write_json_atomic(out / "foundation.json", summary)
    return summary


# ----------------------------------------------------------------------------- render fidelity
RENDER_SCENES = ("jud2014-compact", "ozawa2023-vertical")


def _overlay(ds: Path, view: dict[str, Any], out_png: Path, pad: int = 40) -> None:
    """Crop of a view around its board with ground-truth (red) and refined (green) corners, 4x."""
    import cv2

    from .io.images import read_png
    from .render.check import _refine
    from .render.truth import square_px
    from .serialize import read_json

    gt = read_json(ds / view["gt"])
    img = read_png(ds / view["image"])
    grey = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY).astype(np.float32)
    px = np.array([[np.nan, np.nan] if c is None else c for c in gt["corners_px"]], float)
    cols, rows = gt["board_pattern"]
    ref, _ = _refine(grey, px, square_px(px, cols, rows), 3.0)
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


def plot_view_maps(ds: Path, view: dict[str, Any], out_png: Path) -> None:
    """Three panels of one view: the image, the region mask and the depth along the reflected ray."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap, LogNorm

    from .io.images import read_png, read_view_exr
    from .render.truth import REGION_CODES

    img = read_png(ds / view["image"])
    ch = read_view_exr(ds / view["exr"])
    step = max(1, img.shape[1] // 1200)
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.6), constrained_layout=True)
    ax[0].imshow(img[::step, ::step])
    ax[0].set_title(f"{view['camera']}: rendered image")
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


def render_report(out_dir: str | Path = "results/render", work_dir: str | Path = "runs/render-report",
                  pairs: int = 2, scale: float = 1.0, echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Render both seed rigs at ``scale`` with deformation and assembly errors on, run the
    fidelity check, and write ``fidelity.md``, ``fidelity.json`` and overlay crops to ``out_dir``."""
    from .render.check import MAX_BOUND_PX, MEAN_BOUND_PX, check_dataset
    from .render.dataset import render_dataset

    say = echo or (lambda m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    work = Path(work_dir)
    rows = []
    summary: dict[str, Any] = {"schema": "mirrorlab.render-report/1", "pairs": pairs, "scale": scale, "scenes": {}}
    for name in RENDER_SCENES:
        say(f"rendering {name} ({pairs} pairs, scale {scale:g})")
        ds = work / name
        m = render_dataset(name, ds, pairs=pairs, scale=scale, echo=say)
        chk = check_dataset(ds)
        views = [v for f in m["frames"] for v in f["views"]]
        rt = [v["seconds"]["render"] for v in views]
        mt = [v["seconds"]["maps"] for v in views]
        K = next(iter(m["rig"]["cameras"].values()))["intrinsics"]
        summary["scenes"][name] = {"check": {k: chk[k] for k in ("overall", "per_camera", "passed", "spp")},
                                   "resolution": [K["width"], K["height"]], "variant": m["variant"]["variant"],
                                   "render_s_per_view": float(np.mean(rt)), "maps_s_per_view": float(np.mean(mt)),
                                   "feature_spp": m["scene"]["render"]["feature_spp"],
                                   "deformation_seed": next(iter(m["rig"]["mirrors"].values()))["deformation"]["seed"]}
        o, b = chk["overall"], chk["sb"]
        summary["scenes"][name]["check"]["sb"] = b
        rows.append(f"| {name} | {K['width']}x{K['height']} | {len(views)} | subpix | {o['n']} | {o['mean_px']:.3f} | "
                    f"{o['median_px']:.3f} | {o['p95_px']:.3f} | {o['max_px']:.3f} | {'pass' if chk['passed'] else 'FAIL'} | "
                    f"{np.mean(rt):.1f} | {np.mean(mt):.1f} |")
        if b.get("n"):
            rows.append(f"| | | {b['views_found']} found, {b['views_not_found']} not | SB | {b['n']} | {b['mean_px']:.3f} | "
                        f"{b['median_px']:.3f} | {b['p95_px']:.3f} | {b['max_px']:.3f} | | | |")
        _overlay(ds, views[0], out / f"{name}.corners.png")
        plot_view_maps(ds, views[0], out / f"{name}.{views[0]['camera']}.maps.png")
    md = [
        "# Render fidelity: rendered corners against the exact ground truth",
        "",
        f"Regenerate: `mirrorlab report render --out {out}` (renders into `{work}`; {pairs} image pairs per rig, "
        f"scale {scale:g}, default deformation `objet-sanded` and assembly errors on, sensor noise on).",
        "",
        "Ground truth: exact non-central projection of each board corner through the ground-truth (deformed) "
        "mirror surface.  Measured two ways on the 8-bit sRGB image: *subpix* = `cv2.cornerSubPix` started at the "
        "nearest integer pixel, window about a third of the local square (its floor is about 0.06 px on clean "
        "renders); *SB* = `cv2.findChessboardCornersSB` (exhaustive, accuracy) on a 3x upscaled crop around the "
        "board, an independent detection with no start from the ground truth, matched one to one to the nearest "
        "ground-truth corner.",
        "",
        f"Bounds (issue): mean <= {MEAN_BOUND_PX} px, max <= {MAX_BOUND_PX} px at full resolution on both rigs.",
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
    (out / "fidelity.md").write_text("\n".join(md))
    write_json_atomic(out / "fidelity.json", summary)
    return summary
