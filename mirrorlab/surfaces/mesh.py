"""Render meshes: a surface sampled on a regular polar grid with analytic vertex normals.

Reflective meshes must carry the normals of the analytic surface, not of their
facets: with facet normals a corner seen in the mirror moves by 0.3 to 8 px,
with analytic per-vertex normals on a 256 x 1024 grid by about 0.001 px
(measured on this kind of machine, see the project notes).  The grid is
regular in ``r`` and ``phi``; triangles wind counter-clockwise seen from
``+z`` so that facet and vertex normals agree in sign.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .base import Surface

__all__ = ["SurfaceMesh", "surface_mesh"]


@dataclass(frozen=True, eq=False)
class SurfaceMesh:
    """Triangle mesh of a mirror surface in the mirror frame (mm).

    ``vertices`` ``(V, 3)``, ``normals`` ``(V, 3)`` unit analytic normals,
    ``faces`` ``(F, 3)`` vertex indices, ``uv`` ``(V, 2)`` = ``(r, phi)`` of
    each vertex (mm, rad).
    """

    vertices: np.ndarray
    normals: np.ndarray
    faces: np.ndarray
    uv: np.ndarray

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, vertex_normals=self.normals, process=False)

    def write(self, path) -> None:
        """Write PLY (with the analytic normals) or STL, by the file's suffix."""
        from pathlib import Path

        from ..atomic import atomic_path

        path = Path(path)
        m = self.to_trimesh()
        if path.suffix.lower() == ".ply":
            data = m.export(file_type="ply", vertex_normal=True, encoding="binary")
        else:
            data = m.export(file_type=path.suffix.lower().lstrip("."))
        with atomic_path(path) as tmp:
            tmp.write_bytes(data if isinstance(data, bytes) else data.encode())


def surface_mesh(surface: Surface, r_min: float, r_max: float, n_r: int = 256, n_phi: int = 1024) -> SurfaceMesh:
    """Sample ``surface`` on ``n_r`` radii in ``[r_min, r_max]`` (mm) and ``n_phi`` angles.

    With ``r_min == 0`` the innermost ring is a single vertex on the axis
    (a triangle fan).  Normals come from :meth:`Surface.normal` (analytic).
    """
    if n_r < 2 or n_phi < 3:
        raise ValueError("need n_r >= 2 and n_phi >= 3")
    r = np.linspace(r_min, r_max, n_r)
    phi = 2.0 * np.pi * np.arange(n_phi) / n_phi
    centre = r_min == 0.0
    R, P = np.meshgrid(r[1:] if centre else r, phi, indexing="ij")
    rr, pp = R.ravel(), P.ravel()
    if centre:
        rr = np.concatenate([[0.0], rr])
        pp = np.concatenate([[0.0], pp])
    p = surface.point(rr, pp)
    n = surface.normal(rr, pp)
    if centre:
        # on the axis the polar normal depends on the direction of approach: use the Cartesian form
        n[0] = surface.normal_xy(np.array(0.0), np.array(0.0))
    rings = n_r - 1 if centre else n_r
    off = 1 if centre else 0
    idx = off + np.arange(rings * n_phi).reshape(rings, n_phi)
    a = idx[:-1, :]
    b = idx[1:, :]
    c = np.roll(idx[1:, :], -1, axis=1)
    d = np.roll(idx[:-1, :], -1, axis=1)
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([a, c, d], -1).reshape(-1, 3)])
    if centre:
        first = idx[0]
        fan = np.stack([np.zeros(n_phi, dtype=idx.dtype), first, np.roll(first, -1)], -1)
        faces = np.concatenate([fan, faces])
    return SurfaceMesh(p, n, faces.astype(np.int64), np.stack([rr, pp], -1))
