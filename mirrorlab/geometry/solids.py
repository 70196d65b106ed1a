"""Closed meshes of the rig's solids and Boolean operations on them (the one adapter of ``manifold3d``).

A mirror body is the design's cross-section in ``(r, z)`` (mirror frame, mm) revolved about the axis,
less the camera pocket and the bolt holes; an as-built mirror body has the ground-truth (deformed)
reflective surface as its top (:func:`mirror_body` with ``surface``).  Camera bodies (lens barrel and
housing) and the rig's parts are cylinders and boxes.  Everything here is exact geometry on meshes:
``overlap_mm3`` is the volume two solids share (a collision when above a small tolerance), which the
rig check uses; :func:`to_mesh` gives vertices and faces for STL files and trimesh.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["PRINT_ORIENTATION", "mirror_outline_rz", "mirror_body", "from_mesh", "summary", "cylinder", "box", "transformed", "overlap_mm3", "to_mesh", "volume_mm3",
           "is_manifold"]


#: how a print-ready STL is placed (stated in every summary that writes one)
PRINT_ORIENTATION = ("mm; +z is the build direction and the mirror's axis; the back face lies on the bed at z = 0; "
                     "the reflective surface faces up (no support on it)")


def _m():
    import manifold3d

    return manifold3d


def mirror_outline_rz(design, n: int = 96) -> np.ndarray:
    """The body's cross-section ``(K, 2)`` in ``(r, z)`` (mm, mirror frame), counter-clockwise: back face,
    flange, outer wall, the reflective profile from the outer radius to the aperture, the bore."""
    p, bd = design.profile, design.body
    r = np.linspace(p.outer_radius, p.aperture_radius, n)
    if p.has_rim:   # the junction as a vertex, so the rim's polygon is exact at its ends
        r = np.unique(np.concatenate([r, [p.rim_junction_radius]]))[::-1]
    z = p.z(r)
    pts = [(p.aperture_radius, bd.back_z), (bd.flange_radius, bd.back_z)]
    if bd.flange_radius > p.outer_radius:
        pts += [(bd.flange_radius, bd.flange_top_z), (p.outer_radius, bd.flange_top_z)]
    pts += list(zip(r, z))
    poly = np.array(pts, float)
    area = 0.5 * np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1])
    return poly if area > 0 else poly[::-1]


def _manifold(v: np.ndarray, f: np.ndarray):
    m = _m()
    return m.Manifold(m.Mesh64(np.ascontiguousarray(v, np.float64), np.ascontiguousarray(f, np.uint64)))


def _frame_z(axis: np.ndarray) -> np.ndarray:
    """A rotation ``(3, 3)`` whose ``z`` column is ``axis`` (normalised)."""
    z = axis / np.linalg.norm(axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = ref - np.dot(ref, z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def transformed(solid, T: np.ndarray):
    """``solid`` moved by the ``(4, 4)`` pose ``T`` (its frame -> the target frame)."""
    return solid.transform(np.ascontiguousarray(np.asarray(T, float)[:3, :4]))


def cylinder(p0, p1, radius: float, n: int = 48):
    """Closed cylinder of ``radius`` from ``p0`` to ``p1`` (mm)."""
    from ..frames import make_T

    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    L = float(np.linalg.norm(p1 - p0))
    c = _m().Manifold.cylinder(L, radius, radius, n)
    return transformed(c, make_T(_frame_z(p1 - p0), p0))


def box(lo, hi, T: np.ndarray | None = None):
    """Box from corner ``lo`` to ``hi`` (mm, its own frame), placed by ``T`` (default identity)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    b = _m().Manifold.cube(list(hi - lo)).translate(list(lo))
    return transformed(b, T) if T is not None else b


def _column(surface, r_in: float, r_out: float, z_back: float, n_r: int, n_phi: int):
    """Closed solid between the plane ``z = z_back`` and ``surface`` over ``r_in <= r <= r_out``."""
    phi = np.linspace(0.0, 2 * np.pi, n_phi, endpoint=False)
    r = np.linspace(r_in, r_out, n_r)
    if r_in <= 0:
        r = r[1:]
    R, P = np.meshgrid(r, phi, indexing="ij")
    ztop = surface.sag(R, P)
    xy = np.stack([R * np.cos(P), R * np.sin(P)], axis=-1)
    top = np.concatenate([xy, ztop[..., None]], axis=-1).reshape(-1, 3)
    bot = np.concatenate([xy, np.full_like(ztop, z_back)[..., None]], axis=-1).reshape(-1, 3)
    nr = len(r)
    nt = nr * n_phi
    idx = lambda k, j: k * n_phi + (j % n_phi)  # noqa: E731
    faces = []
    k, j = np.meshgrid(np.arange(nr - 1), np.arange(n_phi), indexing="ij")
    k, j = k.ravel(), j.ravel()
    a, b, c, d = idx(k, j), idx(k + 1, j), idx(k + 1, j + 1), idx(k, j + 1)
    faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]                       # top, normal +z
    faces += [np.stack([a + nt, c + nt, b + nt], 1), np.stack([a + nt, d + nt, c + nt], 1)]   # bottom, -z
    jj = np.arange(n_phi)
    o0, o1 = idx(nr - 1, jj), idx(nr - 1, jj + 1)                                  # outer wall
    faces += [np.stack([o0, o0 + nt, o1 + nt], 1), np.stack([o0, o1 + nt, o1], 1)]
    verts = [top, bot]
    if r_in > 0:                                                                  # inner wall (the bore)
        i0, i1 = idx(0, jj), idx(0, jj + 1)
        faces += [np.stack([i0, i1 + nt, i0 + nt], 1), np.stack([i0, i1, i1 + nt], 1)]
    else:                                                                         # fans to the axis
        ct, cb = 2 * nt, 2 * nt + 1
        verts.append(np.array([[0.0, 0.0, float(surface.sag(np.array(0.0), np.array(0.0)))], [0.0, 0.0, z_back]]))
        i0, i1 = idx(0, jj), idx(0, jj + 1)
        faces += [np.stack([np.full(n_phi, ct), i0, i1], 1), np.stack([np.full(n_phi, cb), i1 + nt, i0 + nt], 1)]
    return _manifold(np.concatenate(verts), np.concatenate(faces))


def mirror_body(design, surface=None, n_r: int = 96, n_phi: int = 128):
    """The mirror's printed body (mirror frame, mm) as a closed solid.

    ``surface`` None: the design's profile revolved (``n_phi`` segments).  Otherwise the reflective top is
    ``surface`` (e.g. the seeded ground truth, a height field) sampled on an ``n_r x n_phi`` polar grid:
    the as-built mirror, body and all.  Pocket and bolt holes are cut from both."""
    m = _m()
    p, bd = design.profile, design.body
    if surface is None:
        outline = mirror_outline_rz(design)
        body = m.CrossSection([outline.tolist()]).revolve(n_phi)
    else:
        body = _column(surface, p.aperture_radius, p.outer_radius, bd.back_z, n_r, n_phi)
        if bd.flange_radius > p.outer_radius:
            ring = (m.Manifold.cylinder(bd.flange_thickness, bd.flange_radius, bd.flange_radius, n_phi)
                    - m.Manifold.cylinder(bd.flange_thickness + 2, p.outer_radius - 0.01, p.outer_radius - 0.01, n_phi)
                    .translate([0, 0, -1])).translate([0, 0, bd.back_z])
            body = body + ring
    if bd.has_pocket:
        body = body - box([-bd.pocket_width / 2, -bd.pocket_height / 2, bd.back_z - 1.0],
                          [bd.pocket_width / 2, bd.pocket_height / 2, bd.pocket_top_z])
    for i in range(bd.bolt_count):
        a = 2 * math.pi * i / bd.bolt_count
        c = np.array([bd.bolt_circle_radius * math.cos(a), bd.bolt_circle_radius * math.sin(a)])
        body = body - cylinder([*c, bd.back_z - 1.0], [*c, bd.flange_top_z + 1.0], bd.bolt_hole_diameter / 2, 24)
    return body


def overlap_mm3(a, b) -> float:
    """Volume (mm^3) that solids ``a`` and ``b`` share."""
    return float((a ^ b).volume())


def volume_mm3(a) -> float:
    return float(a.volume())


def is_manifold(a) -> bool:
    """Whether ``a`` is a valid closed 2-manifold (manifold3d's status, and not empty)."""
    return a.status() == _m().Error.NoError and not a.is_empty()


def to_mesh(a) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``(V, 3)`` (mm) and triangles ``(F, 3)`` of solid ``a``."""
    mesh = a.to_mesh64()
    return np.asarray(mesh.vert_properties, float)[:, :3], np.asarray(mesh.tri_verts, np.int64)


def summary(a) -> dict[str, Any]:
    v, f = to_mesh(a)
    return {"vertices": int(len(v)), "triangles": int(len(f)), "volume_mm3": volume_mm3(a),
            "bounds_mm": [v.min(0).tolist(), v.max(0).tolist()] if len(v) else None}


def from_mesh(vertices: np.ndarray, faces: np.ndarray):
    """A solid from a closed triangle mesh (vertices ``(V, 3)`` mm, faces ``(F, 3)``), e.g. an STL read back."""
    m = _m()
    mesh = m.Mesh64(np.ascontiguousarray(vertices, np.float64), np.ascontiguousarray(faces, np.uint64))
    mesh.merge()
    return m.Manifold(mesh)
