"""Reference tables and plots committed under ``results/``, each from one command.

``mirrorlab report foundation --out results/foundation`` regenerates
``results/foundation/``: CAD export accuracy of every preset, the default
deformation of each (statistics and Jud Fig. 10 style maps), and how well
even polynomials of Jud eq. 2 can represent each design profile at all.
"""

from __future__ import annotations

import dataclasses
import platform
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..serialize import DocumentResult, write_json_atomic

__all__ = ["foundation_report", "FoundationReport", "CadExportRow", "DeformationRow", "PolyCapacityRow"]


@dataclass(frozen=True)
class CadExportRow:
    """One preset's CAD export at one tessellation tolerance: triangles, watertightness, the STL's volume error
    (%), the B-rep's and the STL's largest sag errors (um), mass (g) and export time (s)."""

    design: str
    tolerance_um: float
    triangles: int
    watertight: bool
    volume_error_percent: float
    brep_max_error_um: float
    stl_vertex_max_sag_error_um: float
    stl_facet_max_sag_error_um: float
    mass_g: float
    export_s: float

    @classmethod
    def of(cls, design: str, tolerance_mm: float, s: Mapping[str, Any]) -> "CadExportRow":
        """From an export's summary document ``s``."""
        rs = s["reflective_surface"]
        return cls(design, tolerance_mm * 1000, s["tessellation"]["triangles"], s["watertight"],
                   s["volume_mm3"]["stl_error_percent"], rs["brep_max_error_um"], rs["stl_vertex_max_sag_error_um"],
                   rs["stl_facet_max_sag_error_um"], s["mass_g"], s["timing_s"]["total"])

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class DeformationRow:
    """One preset's default deformation: its statistics (``stats_um``: the deformation products' ``stats``, in
    um under their ``_mm`` names), the height field's grid, its worst interpolation error (um), time (s)."""

    design: str
    seed: int
    stats_um: Mapping[str, float]
    grid: str
    interp_max_um: float
    seconds: float

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DeformationRow":
        own = {"design", "seed", "grid", "interp_max_um", "seconds"}
        return cls(d["design"], d["seed"], {k: v for k, v in d.items() if k not in own}, d["grid"], d["interp_max_um"],
                   d["seconds"])

    def to_dict(self) -> dict[str, Any]:
        return {"design": self.design, "seed": self.seed, **self.stats_um, "grid": self.grid,
                "interp_max_um": self.interp_max_um, "seconds": self.seconds}


@dataclass(frozen=True)
class PolyCapacityRow:
    """How well an even polynomial of ``k`` terms (Jud eq. 2) fits a preset's profile: max |error| (um)."""

    design: str
    k: int
    max_error_um: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class FoundationReport(DocumentResult):
    """The foundation report (``foundation.json`` is :meth:`to_dict`): its three tables' rows; ``out_dir`` as
    the caller named it."""

    cad_export: tuple[CadExportRow, ...]
    deformation: tuple[DeformationRow, ...]
    poly_capacity: tuple[PolyCapacityRow, ...]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "FoundationReport":
        return cls(tuple(CadExportRow(**r) for r in d["cad_export"]), tuple(DeformationRow.from_dict(r) for r in d["deformation"]),
                   tuple(PolyCapacityRow(**r) for r in d["poly_capacity"]), str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report foundation`` prints."""
        return [f"wrote {self.out_dir}/cad_export.md, deformation.md, poly_capacity.md, foundation.json and deviation maps"]


def foundation_report(out_dir: str | Path, *, tolerances: tuple[float, ...] = (0.005, 0.002, 0.001), seed: int = 1,
                      echo: Callable[[str], None] | None = None) -> FoundationReport:
    """Write ``out_dir/{foundation.json, cad_export.md, deformation.md, poly_capacity.md, *.deviation.png}``: every
    preset exported at each of ``tolerances`` (mm), its default deformation of ``seed`` and its polynomial capacity."""
    from ..design import load_design, preset_names
    from ..provenance import versions

    say = echo or (lambda _m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows_cad: list[CadExportRow] = []
    rows_def: list[DeformationRow] = []
    rows_poly: list[PolyCapacityRow] = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in preset_names():
            d = load_design(name)
            rows_cad += [_cad_row(name, d, tol, Path(tmp), say) for tol in tolerances]
            rows_def.append(_deformation_row(name, d, seed, Path(tmp), out, say))
            rows_poly += _poly_rows(name, d)
    doc = {"schema": "mirrorlab.report.foundation/1", "command": f"mirrorlab report foundation --out {out_dir}",
           "machine": {"platform": platform.platform(), "processor": platform.processor()},
           "versions": versions(), "cad_export": [r.to_dict() for r in rows_cad],
           "deformation": [r.to_dict() for r in rows_def], "poly_capacity": [r.to_dict() for r in rows_poly]}
    for fname, text in _markdown(doc).items():
        (out / fname).write_text(text)
    write_json_atomic(out / "foundation.json", doc)
    return FoundationReport.from_dict(doc, out_dir)


def _cad_row(name: str, d, tol: float, tmp: Path, say: Callable[[str], None]) -> CadExportRow:
    from ..cad import export_design

    say(f"{name}: export at {tol * 1000:g} um")
    return CadExportRow.of(name, tol, export_design(d, tmp / f"{name}-{tol}", tolerance=tol).to_dict())


def _deformation_row(name: str, d, seed: int, tmp: Path, out: Path, say: Callable[[str], None]) -> DeformationRow:
    """The default class's deformation of ``seed`` (its deviation map copied to ``out/NAME.deviation.png``)."""
    from ..deform import Deformation
    from ..deform.manufacturing import DEFAULT_CLASS, load_deformation_spec, manufacturing_class_path
    from ..deform.products import write_deformation_products

    say(f"{name}: deformation seed {seed}")
    t0 = time.perf_counter()
    spec = load_deformation_spec(str(manufacturing_class_path(DEFAULT_CLASS)), seed)
    ds = write_deformation_products(Deformation(d, spec), tmp / f"{name}-def",
                                    mesh_resolution=(64, 256), write_stl=False).to_dict()
    shutil.copy(tmp / f"{name}-def" / ds["files"]["deviation_plot"], out / f"{name}.deviation.png")
    return DeformationRow(name, seed, {k: v * 1000 for k, v in ds["stats"].items()},
                          f"{ds['grid']['n_r']}x{ds['grid']['n_phi']}",
                          ds["heightfield_interpolation_error"]["max_mm"] * 1000, time.perf_counter() - t0)


def _poly_rows(name: str, d) -> list[PolyCapacityRow]:
    """Least-squares even polynomials of k = 2 .. 10 terms over the stereo part of ``d``'s profile."""
    from ..surfaces import EvenPolynomial

    p = d.profile
    r = np.linspace(p.stereo_inner_radius, p.outer_radius, 600)
    rows = []
    for k in (2, 4, 6, 8, 10):
        fit = EvenPolynomial.fit(r, p.z(r), k, p.outer_radius)
        rows.append(PolyCapacityRow(name, k, float(np.abs(fit.sag(r, 0) - p.z(r)).max() * 1000)))
    return rows


def _table(rows: Sequence[Mapping[str, Any]], cols: list[tuple[str, str, str]]) -> str:
    head = "| " + " | ".join(c[1] for c in cols) + " |\n|" + "|".join("---" for _ in cols) + "|\n"
    return head + "".join("| " + " | ".join(format(r[c[0]], c[2]) for c in cols) + " |\n" for r in rows)


def _markdown(doc: Mapping[str, Any]) -> dict[str, str]:
    """``cad_export.md``, ``deformation.md`` and ``poly_capacity.md`` (file name -> text) from the JSON document."""
    from ..deform.manufacturing import DEFAULT_CLASS

    seed = doc["deformation"][0]["seed"] if doc["deformation"] else 1
    cad_md = ("# CAD export accuracy of the presets\n\nRegenerate: `mirrorlab report foundation --out results/foundation`."
              " Tolerance is the tessellation's linear deflection. B-rep error: exported solid's reflective faces "
              "against the analytic profile; STL vertex / facet error: sag error of the STL at its vertices and at "
              "triangle centroids and edge midpoints (what the deflection bounds). Volume error: STL against the "
              "analytic volume of the revolved profile minus pocket and holes.\n\n"
              + _table(doc["cad_export"], [("design", "design", "s"), ("tolerance_um", "tolerance (um)", "g"),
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
              + _table(doc["deformation"], [("design", "design", "s"), ("asym_max_abs_mm", "asym max abs (um)", ".1f"),
                                            ("asym_rms_mm", "asym rms (um)", ".1f"), ("total_min_mm", "total min (um)", ".1f"),
                                            ("total_max_mm", "total max (um)", ".1f"), ("grid", "grid", "s"),
                                            ("interp_max_um", "interp max (um)", ".3f"), ("seconds", "time (s)", ".1f")]))
    poly_md = ("# How well Jud eq. 2 (even polynomial) can represent each design profile\n\n"
               "Least-squares fit over the stereo part (rim junction or aperture to the outer radius), max |error|. "
               "A central hyperboloid is even in r and is fitted to nanometres by k = 6; the radially offset "
               "profile of the compact rig (r0 = 10 mm) is not even in r and keeps micrometre errors at k = 10, "
               "one reason for the polynomial model's weaker results in Jud et al. Table 1b.\n\n"
               + _table(doc["poly_capacity"], [("design", "design", "s"), ("k", "k", "d"), ("max_error_um", "max error (um)", ".3g")]))
    return {"cad_export.md": cad_md, "deformation.md": def_md, "poly_capacity.md": poly_md}


# ----------------------------------------------------------------------------- render fidelity
