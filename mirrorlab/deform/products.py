"""Files of a realised deformation: ground-truth EXR, render mesh, deviation plot, JSON."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..geometry.solids import PRINT_ORIENTATION
from ..io.exr import write_heightfield_exr
from ..plots import deviation_stats, plot_deviation_map
from ..serialize import DocumentResult, write_json_atomic
from ..surfaces.mesh import surface_mesh
from .manufacturing import Deformation

__all__ = ["write_deformation_products", "write_print_body", "DeformationProducts", "PrintBody"]


@dataclass(frozen=True)
class PrintBody:
    """A body written as a printable STL (:func:`write_print_body`; the deformation summary's ``body`` is
    :meth:`to_dict`): the file's name, its orientation, watertight / consistently wound / a valid 2-manifold,
    its volume against the design's (mm^3), its triangles, the body's ``(n_r, n_phi)`` grid, its bounds
    ``((x, y, z) min, max)`` (mm) and which surface is its reflective top."""

    file: str
    orientation: str
    watertight: bool
    winding_consistent: bool
    manifold: bool
    volume_mm3: float
    volume_design_mm3: float
    triangles: int
    grid: tuple[int, int]
    bounds_mm: tuple[tuple[float, float, float], tuple[float, float, float]]
    surface: str

    def to_dict(self) -> dict[str, Any]:
        return {"file": self.file, "orientation": self.orientation, "watertight": self.watertight,
                "winding_consistent": self.winding_consistent, "manifold": self.manifold, "volume_mm3": self.volume_mm3,
                "volume_design_mm3": self.volume_design_mm3, "triangles": self.triangles, "grid": list(self.grid),
                "bounds_mm": [list(b) for b in self.bounds_mm], "surface": self.surface}


def write_print_body(design, path: str | Path, *, surface=None, n_r: int = 192, n_phi: int = 768) -> PrintBody:
    """Write ``design``'s body as a binary STL in the print orientation (:data:`PRINT_ORIENTATION`), its
    reflective top ``surface`` (None: the design's profile) on an ``n_r x n_phi`` grid."""
    import trimesh

    from ..atomic import atomic_path
    from ..frames import make_T
    from ..geometry import solids

    body = solids.transformed(solids.mirror_body(design, surface=surface, n_r=n_r, n_phi=n_phi),
                              make_T(None, [0.0, 0.0, float(design.body.depth)]))
    v, f = solids.to_mesh(body)
    m = trimesh.Trimesh(v, f, process=False)
    with atomic_path(Path(path)) as tmp:
        tmp.write_bytes(m.export(file_type="stl"))
    lo, hi = np.asarray(m.bounds).tolist()
    return PrintBody(Path(path).name, PRINT_ORIENTATION, bool(m.is_watertight), bool(m.is_winding_consistent),
                     solids.is_manifold(body), float(m.volume), design.revolved_volume_mm3(), int(len(f)), (n_r, n_phi),
                     (tuple(lo), tuple(hi)),
                     "the design's profile" if surface is None else "the deformed (ground-truth) surface")


@dataclass(frozen=True)
class DeformationProducts(DocumentResult):
    """The files of a realised deformation (:func:`write_deformation_products`; ``STEM.json`` is :meth:`to_dict`):
    the stem, the deformation's seed, the files by role (``heightfield``, ``mesh_ply``, ``deviation_plot``,
    ``mesh_stl``, ``body_stl``: names in the output folder), the deviation statistics (mm,
    :func:`mirrorlab.plots.deviation_stats`) and the resolution warnings."""

    stem: str
    seed: int
    files: Mapping[str, str]
    stats: Mapping[str, float]
    warnings: tuple[str, ...]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DeformationProducts":
        files = dict(d["files"])
        return cls(files["heightfield"].removesuffix(".heightfield.exr"), int(d["spec"]["seed"]), files,
                   dict(d["stats"]), tuple(d["warnings"]), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab deform`` (and ``cad export --deform``) prints on stdout: one line; the warnings go to
        stderr (:meth:`warning_lines`)."""
        st = self.stats
        return [f"  deformation seed {self.seed}: deviation from rotational average max |.| "
                f"{st['asym_max_abs_mm'] * 1000:.1f} um, from design {st['total_min_mm'] * 1000:.1f} .. "
                f"{st['total_max_mm'] * 1000:.1f} um; files: {', '.join(self.files.values())}"]

    def warning_lines(self) -> list[str]:
        """The resolution warnings as the command line prints them (on stderr)."""
        return [f"  warning: {w}" for w in self.warnings]


def write_deformation_products(deformation: Deformation, out_dir: str | Path, *, stem: str | None = None,
                               mesh_resolution: tuple[int, int] = (256, 1024),
                               write_stl: bool = True) -> DeformationProducts:
    """Write the ground truth of ``deformation`` into ``out_dir``; return a summary.

    Files (``STEM`` defaults to ``<design>.deform<seed>``):

    * ``STEM.json``: the deformation (design, spec with seed, layer phase) and statistics,
    * ``STEM.heightfield.exr``: the ground-truth height field (design base + ``dz`` grid),
    * ``STEM.surface.ply``: render mesh with analytic per-vertex normals (``mesh_resolution``: its
      ``(n_r, n_phi)`` grid),
    * ``STEM.surface.stl``: the same surface for CAD viewers (no normals),
    * ``STEM.body.stl``: the as-built mirror as a watertight body (the printed body with this deformed
      reflective surface on top; pocket and bolt holes cut), in the print orientation a slicer expects:
      mm, ``+z`` the build direction (the mirror's axis), the back face on the bed at ``z = 0``, the
      reflective surface up (:data:`PRINT_ORIENTATION`; with ``write_stl``),
    * ``STEM.deviation.png``: deviation map like Jud et al. Fig. 10.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = deformation
    stem = stem or f"{d.design.name}.deform{d.spec.seed}"
    t0 = time.perf_counter()
    hf = d.ground_truth()
    t_gt = time.perf_counter() - t0
    p = d.design.profile
    stats = deviation_stats(hf, p.inner_radius, p.outer_radius)
    interp = d.interpolation_error(hf)
    files = {
        "heightfield": f"{stem}.heightfield.exr",
        "mesh_ply": f"{stem}.surface.ply",
        "deviation_plot": f"{stem}.deviation.png",
    }
    write_heightfield_exr(out / files["heightfield"], hf, {"design": d.design.name, "seed": str(d.spec.seed)})
    n_r, n_phi = mesh_resolution
    mesh = surface_mesh(hf, p.inner_radius, p.outer_radius, n_r, n_phi)
    mesh.write(out / files["mesh_ply"])
    body = None
    if write_stl:
        files["mesh_stl"] = f"{stem}.surface.stl"
        mesh.write(out / files["mesh_stl"])
        files["body_stl"] = f"{stem}.body.stl"
        body = write_print_body(d.design, out / files["body_stl"], surface=hf, n_r=min(n_r, 192), n_phi=min(n_phi, 768))
    # printed mirrors on Jud et al.'s fixed +-0.25 mm scale (comparable plots); unsanded ones (a commercial form
    # error of a few um) on their own scale, which would otherwise be blank
    vmax = 0.25 if d.spec.sanding is not None else max(1e-6, 1.05 * float(stats["asym_max_abs_mm"]))
    plot_deviation_map(hf, d.design, out / files["deviation_plot"], vmax_mm=vmax,
                       title=f"{d.design.name}, deformation seed {d.spec.seed}: deviation (Jud et al. Fig. 10 style)")
    summary = {
        **d.to_dict(),
        "files": files,
        "grid": {"n_r": hf.shape[0], "n_phi": hf.shape[1], "r_min_mm": hf.r_min, "r_max_mm": hf.r_max},
        "mesh": {"n_r": n_r, "n_phi": n_phi, "vertices": int(len(mesh.vertices)), "faces": int(len(mesh.faces))},
        **({"body": body.to_dict()} if body is not None else {}),
        "stats": stats,
        "heightfield_interpolation_error": interp,
        "warnings": d.resolution_warnings(hf, error=interp),
        "timing_s": {"ground_truth": t_gt, "total": time.perf_counter() - t0},
    }
    write_json_atomic(out / f"{stem}.json", summary)
    return DeformationProducts(stem, int(d.spec.seed), dict(files), dict(stats), tuple(summary["warnings"]), summary)
