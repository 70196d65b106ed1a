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

from ..serialize import write_json_atomic

__all__ = ["foundation_report"]


def foundation_report(out_dir: str | Path, tolerances: tuple[float, ...] = (0.005, 0.002, 0.001), seed: int = 1,
                      echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Write ``out_dir/{foundation.json, cad_export.md, deformation.md, poly_capacity.md, *.deviation.png}``."""
    from ..cad import export_design
    from ..deform import Deformation
    from ..deform.manufacturing import DEFAULT_CLASS, load_deformation_spec, manufacturing_class_path
    from ..deform.products import write_deformation_products
    from ..design import load_design, preset_names
    from ..provenance import versions
    from ..surfaces import EvenPolynomial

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
            spec = load_deformation_spec(str(manufacturing_class_path(DEFAULT_CLASS)), seed)
            ds = write_deformation_products(Deformation(d, spec), Path(tmp) / f"{name}-def",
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
    def_md = (f"# Default manufacturing deformation (class `{DEFAULT_CLASS}`, seed {seed})\n\nObjet Eden 350V print "
              "(16 um layers), hand sanding (0.3 mm smoothing; asymmetric removal of 0.24 mm amplitude, its spectrum "
              "and radial scale fitted to Jud et al. Table 1, results/realism/jud-table1.md), chrome coat. "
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
