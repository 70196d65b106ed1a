"""Checks on a mirror's exported STL before it is sent to a printer.

The design is exported as the user would print it (:func:`mirrorlab.cad.export.export_design`), the STL
is read back with trimesh, and in the print orientation a slicer expects (mm, ``+z`` up, the back face
on the bed, the reflective surface on top):

* watertight and consistently wound (slicers mis-slice non-manifold meshes), volume against the design's;
* wall thickness: rays cast inward along the surface normal from points spread over the mesh; the
  thinnest against twice the nozzle width (slicers drop thinner walls);
* overhangs: the area of downward-facing faces steeper than 45 deg from the vertical (needing support),
  the bed face excluded;
* the stair-step cusp height ``c = L |n_z|`` of layer height ``L`` over the reflective surface
  (Dolenc and Makela 1994; ``n_z`` the normal's component along the build axis), as a map.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ..serialize import DocumentResult

__all__ = ["printability_report", "PrintabilityReport", "cusp_map"]

OVERHANG_DEG = 45.0


def cusp_map(design, layer_height_mm: float, n: int = 161) -> dict[str, np.ndarray]:
    """Cusp height (mm) ``L |n_z|`` on an ``n x n`` grid over the reflective surface (NaN outside it)."""
    from ..surfaces.design import DesignSurface

    p = design.profile
    x = np.linspace(-p.outer_radius, p.outer_radius, n)
    X, Y = np.meshgrid(x, x)
    r, phi = np.hypot(X, Y), np.arctan2(Y, X)
    on = (r >= p.aperture_radius) & (r <= p.outer_radius)
    c = np.full(X.shape, np.nan)
    nz = DesignSurface.of(design).normal(r[on], phi[on])[..., 2]
    c[on] = layer_height_mm * np.abs(nz)
    return {"x_mm": x, "cusp_mm": c}


@dataclass(frozen=True)
class PrintabilityReport(DocumentResult):
    """The checks above for one mirror (:func:`printability_report`; the metrics' ``printability.MIRROR`` is
    :meth:`to_dict`): watertight and consistently wound, the thinnest wall (mm) and whether it reaches the limit,
    the overhang area (mm^2) and the largest cusp (um)."""

    watertight: bool
    winding_consistent: bool
    min_wall_mm: float
    wall_ok: bool
    overhang_area_mm2: float
    cusp_max_um: float
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PrintabilityReport":
        w = d["wall_thickness"]
        return cls(bool(d["watertight"]), bool(d["winding_consistent"]), float(w["min_mm"]), bool(w["ok"]),
                   float(d["overhang"]["area_mm2"]), float(d["cusp"]["max_um"]), dict(d))


def printability_report(design, make, *, n_samples: int = 1500, tolerance_mm: float = 0.01) -> PrintabilityReport:
    """The checks above for ``design`` printed with ``make`` (:class:`~mirrorlab.scene.metrics.MakeSettings`):
    ``n_samples`` points of the STL for the wall thickness, the export at ``tolerance_mm``."""
    import trimesh

    from ..cad.export import export_design
    from ..geometry.solids import from_mesh

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        summary = export_design(design, tmp, tolerance=tolerance_mm, density_g_cm3=make.density_g_cm3)
        mesh = trimesh.load_mesh(f"{tmp}/{summary.files['stl']}")
    t_export = time.perf_counter() - t0
    # print orientation: back face on the bed (mirror frame z = -depth -> 0)
    mesh.apply_translation([0.0, 0.0, float(design.body.depth)])
    solid = from_mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    pts, fi = trimesh.sample.sample_surface(mesh, n_samples, seed=0)
    nrm = mesh.face_normals[fi]
    thick = np.full(len(pts), np.inf)
    reach = 2.0 * float(np.max(mesh.extents))
    for k, (p, nv) in enumerate(zip(pts, nrm)):
        a = p - 1e-4 * nv
        hits = solid.ray_cast(a.tolist(), (a - reach * nv).tolist())
        ds = [h.distance * reach for h in hits if h.distance * reach > 1e-3]
        if ds:
            thick[k] = ds[0]
    k_min = int(np.argmin(thick))
    limit = 2.0 * make.nozzle_mm
    fn = mesh.face_normals
    cz = mesh.triangles_center[:, 2]
    on_bed = cz < 1e-3
    steep = (fn[:, 2] < -math.cos(math.radians(OVERHANG_DEG))) & ~on_bed
    area = mesh.area_faces
    cm = cusp_map(design, make.layer_height_mm)
    c = cm["cusp_mm"]
    pmin = pts[k_min]
    return PrintabilityReport.from_dict({
        "stl_triangles": int(len(mesh.faces)), "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_error_percent": summary.volume_error_percent,
        "orientation": "mm; +z up (build direction); back face on the bed at z = 0; reflective surface on top",
        "wall_thickness": {"min_mm": float(thick[k_min]), "p1_mm": float(np.percentile(thick[np.isfinite(thick)], 1)),
                           "limit_mm": limit, "ok": bool(thick[k_min] >= limit), "samples": int(n_samples),
                           "thinnest_at_r_z_mm": [float(np.hypot(pmin[0], pmin[1])), float(pmin[2] - design.body.depth)]},
        "overhang": {"limit_deg": OVERHANG_DEG, "area_mm2": float(area[steep].sum()),
                     "fraction_of_area": float(area[steep].sum() / area.sum()),
                     "note": "downward faces steeper than the limit, bed face excluded (e.g. the pocket's ceiling: a bridge)"},
        "cusp": {"layer_height_mm": make.layer_height_mm, "max_um": float(np.nanmax(c) * 1000),
                 "mean_um": float(np.nanmean(c) * 1000), "min_um": float(np.nanmin(c) * 1000)},
        "seconds": {"export": t_export, "total": time.perf_counter() - t0},
    })
