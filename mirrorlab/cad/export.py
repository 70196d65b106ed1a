"""STEP/STL export of a mirror body with a JSON summary (mm, mirror frame)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..atomic import atomic_path
from ..errors import InputError
from ..geometry.solids import PRINT_ORIENTATION
from ..design.mirror import MirrorDesign
from ..serialize import DocumentResult, write_json_atomic

__all__ = ["export_design", "CadExport", "CAD_EXPORT_SCHEMA", "DEFAULT_DENSITY_G_CM3"]

CAD_EXPORT_SCHEMA = "mirrorlab.cad-export/1"

# Objet VeroWhitePlus (RGD835) datasheet density, 1.17-1.18 g/cm^3; an assumption for Jud et al.'s print material
DEFAULT_DENSITY_G_CM3 = 1.18


def _mesh_errors(design: MirrorDesign, v: np.ndarray, tri: np.ndarray, refl: np.ndarray) -> dict[str, float]:
    """Sag errors (mm) of the reflective triangles against the analytic profile.

    ``vertex``: at the STL vertices (they lie on the exact B-rep surface).
    ``facet``: at triangle centroids and edge midpoints, i.e. the chordal
    deviation the tessellation tolerance bounds.
    """
    prof = design.profile
    t = tri[refl]
    vi = np.unique(t)
    pv = v[vi]
    err_v = np.abs(pv[:, 2] - prof.z(np.hypot(pv[:, 0], pv[:, 1])))
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    samples = np.concatenate([(a + b + c) / 3, (a + b) / 2, (b + c) / 2, (c + a) / 2])
    err_f = np.abs(samples[:, 2] - prof.z(np.hypot(samples[:, 0], samples[:, 1])))
    return {"vertex_max_mm": float(err_v.max()), "facet_max_mm": float(err_f.max()),
            "facet_rms_mm": float(np.sqrt(np.mean(err_f**2)))}


@dataclass(frozen=True)
class CadExport(DocumentResult):
    """A mirror body's export (:func:`export_design`; ``OUT/<name>.json`` is :meth:`to_dict`): the design's name,
    the files written (``step``, ``stl``, ``print_stl``: names in the output folder), the STL's triangles and
    watertightness, its volume error against the analytic volume (%), the mass (g), the largest sag error of its
    facets on the reflective surface (um), the tessellation tolerance asked (mm) and the export's time (s)."""

    name: str
    files: Mapping[str, str]
    triangles: int
    watertight: bool
    volume_error_percent: float
    mass_g: float
    facet_max_sag_error_um: float
    tolerance_mm: float
    seconds: float
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CadExport":
        if d.get("schema") != CAD_EXPORT_SCHEMA:
            raise InputError(f"unsupported schema {d.get('schema')!r} (this version reads {CAD_EXPORT_SCHEMA})",
                             field="schema")
        return cls(str(d["design"]["name"]), dict(d["files"]), int(d["tessellation"]["triangles"]), bool(d["watertight"]),
                   float(d["volume_mm3"]["stl_error_percent"]), float(d["mass_g"]),
                   float(d["reflective_surface"]["stl_facet_max_sag_error_um"]),
                   float(d["tessellation"]["tolerance_mm"]), float(d["timing_s"]["total"]), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab cad export`` prints of the export: triangles, watertightness, volume and mass; the
        reflective surface's errors against the tolerance."""
        s = self.document
        rs = s["reflective_surface"]
        return [f"{self.name}: {self.triangles} triangles, watertight={self.watertight}, "
                f"volume {s['volume_mm3']['stl']:.1f} mm^3 ({self.volume_error_percent:+.4f} % vs analytic), "
                f"mass {self.mass_g:.1f} g",
                f"  reflective surface: B-rep error {rs['brep_max_error_um']:.2g} um, STL vertices "
                f"{rs['stl_vertex_max_sag_error_um']:.2g} um, facets {self.facet_max_sag_error_um:.3f} um "
                f"(tolerance {self.tolerance_mm * 1000:g} um)"]


def export_design(design: MirrorDesign, out_dir: str | os.PathLike, *, tolerance: float = 0.002,
                  angular_tolerance: float = 0.1, density_g_cm3: float | None = None,
                  progress: Callable[[str], None] | None = None) -> CadExport:
    """Write ``OUT/<name>.step``, binary ``OUT/<name>.stl``, ``OUT/<name>.print.stl`` and ``OUT/<name>.json``;
    return the summary.

    ``tolerance`` is the tessellation's linear deflection (mm) and
    ``angular_tolerance`` its angular deflection (rad); ``density_g_cm3`` the material's for the mass (None:
    :data:`DEFAULT_DENSITY_G_CM3`).  The summary holds the
    volume (mesh, B-rep and analytic), mass, triangle count, watertightness and
    winding (trimesh), the sag error of the STL on the reflective surface, the
    B-rep surface error and the wall clearances.  Every file is written under a
    temporary name and renamed, so an interrupted export leaves no partial file.
    """
    from .solid import build_solid

    say = progress or (lambda _m: None)
    if not tolerance > 0:
        raise ValueError(f"tolerance must be positive, got {tolerance}")
    density = DEFAULT_DENSITY_G_CM3 if density_g_cm3 is None else density_g_cm3
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    name = design.name
    t0 = time.perf_counter()
    say(f"{name}: building B-rep")
    ms = build_solid(design)
    t_build = time.perf_counter() - t0

    say(f"{name}: writing STEP")
    t1 = time.perf_counter()
    step = out / f"{name}.step"
    with atomic_path(step) as tmp_step:
        ms.export_step(str(tmp_step))
    t_step = time.perf_counter() - t1

    say(f"{name}: tessellating (tolerance {tolerance} mm)")
    t2 = time.perf_counter()
    stl = _write_stls(design, ms, out, tolerance, angular_tolerance)
    timing = {"build": t_build, "step": t_step, "tessellate_and_stl": time.perf_counter() - t2}
    result = _result(design, ms, stl, step.name, (tolerance, angular_tolerance), density, timing, t0)
    write_json_atomic(out / f"{name}.json", result.to_dict())
    return result


@dataclass(frozen=True)
class _Stl:
    """The tessellated body as written: its mesh (mirror frame), the STL files' names, the pole triangles dropped
    and the sag errors of the reflective triangles (:func:`_mesh_errors`)."""

    mesh: Any
    stl: str
    print_stl: str
    n_degenerate: int
    errors: Mapping[str, float]


def _write_stls(design: MirrorDesign, ms, out: Path, tolerance: float, angular_tolerance: float) -> _Stl:
    """Tessellate the B-rep ``ms`` and write ``<name>.stl`` (mirror frame) and ``<name>.print.stl`` (the same mesh
    where a slicer wants it: back face on the bed, reflective surface up)."""
    import trimesh

    v, tri, refl = ms.tessellate(tolerance, angular_tolerance)
    errors = _mesh_errors(design, v, tri, refl)
    mesh = trimesh.Trimesh(v, tri, process=False)
    mesh.merge_vertices()
    keep = mesh.nondegenerate_faces()  # OCC repeats the pole node of faces that reach the axis
    n_degenerate = int((~keep).sum())
    mesh.update_faces(keep)
    mesh.remove_unreferenced_vertices()
    stl = out / f"{design.name}.stl"
    with atomic_path(stl) as tmp_stl:
        tmp_stl.write_bytes(mesh.export(file_type="stl"))
    printable = mesh.copy()
    printable.apply_translation([0.0, 0.0, float(design.body.depth)])
    print_stl = out / f"{design.name}.print.stl"
    with atomic_path(print_stl) as tmp_stl:
        tmp_stl.write_bytes(printable.export(file_type="stl"))
    return _Stl(mesh, stl.name, print_stl.name, n_degenerate, errors)


def _result(design: MirrorDesign, ms, stl: _Stl, step: str, tolerances: tuple[float, float], density_g_cm3: float,
            timing: Mapping[str, float], t0: float) -> CadExport:
    """The export's summary: B-rep ``ms``, the STLs ``stl``, the STEP file's name, the tessellation's linear and
    angular ``tolerances``, the density, the steps' ``timing`` (s) and the export's start ``t0``
    (``time.perf_counter``)."""
    mesh, errors = stl.mesh, stl.errors
    tolerance, angular_tolerance = tolerances
    analytic = design.revolved_volume_mm3()
    vol = float(mesh.volume)
    return CadExport.from_dict({
        "schema": CAD_EXPORT_SCHEMA,
        "design": design.to_dict(),
        "files": {"step": step, "stl": stl.stl, "print_stl": stl.print_stl},
        "units": "mm (mirror frame: z = mirror axis towards the viewing camera, origin at the vertex)",
        "print_stl": {"file": stl.print_stl, "orientation": PRINT_ORIENTATION,
                      "note": "the STL translated by body.depth along z; STEP and the other STL stay in the mirror frame"},
        "tessellation": {"tolerance_mm": tolerance, "angular_tolerance_rad": angular_tolerance,
                         "triangles": int(len(mesh.faces)), "vertices": int(len(mesh.vertices)),
                         "degenerate_pole_triangles_dropped": stl.n_degenerate},
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_mm3": {"stl": vol, "brep": ms.volume_mm3(), "analytic": analytic,
                       "stl_error_percent": 100.0 * (vol - analytic) / analytic},
        "density_g_cm3": density_g_cm3,
        "mass_g": vol * density_g_cm3 / 1000.0,
        "reflective_surface": {
            "brep_max_error_um": 1000.0 * ms.surface_error_mm(),
            "stl_vertex_max_sag_error_um": 1000.0 * errors["vertex_max_mm"],
            "stl_facet_max_sag_error_um": 1000.0 * errors["facet_max_mm"],
            "stl_facet_rms_sag_error_um": 1000.0 * errors["facet_rms_mm"],
            "area_mm2": design.surface_area_mm2(),
            "faces": len(ms.reflective),
        },
        "walls_mm": {"min_wall": design.body.min_wall,
                     **{k: v_ for k, v_ in design.wall_clearances().items() if np.isfinite(v_)}},
        "bounds_mm": np.asarray(mesh.bounds).tolist(),
        "timing_s": {**timing, "total": time.perf_counter() - t0},
    })
