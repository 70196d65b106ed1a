"""The cadquery adapter: the only module in mirrorlab that imports cadquery / OpenCascade.

Builds the mirror body as an exact B-rep in the mirror frame (mm).  The
reflective profile is revolved from exact curves: the rim as a quadratic
Bezier (which *is* the rim polynomial) and the main part as an OpenCascade
hyperbola arc (which *is* eq. 1), written as its exact rational B-spline.  So
the CAD surface equals the analytic profile to rounding error.  Then the
aperture bore, the camera pocket, the back flange and its bolt holes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import cadquery as cq
from OCP.BRep import BRep_Tool
from OCP.BRepAdaptor import BRepAdaptor_Surface
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge
from OCP.BRepMesh import BRepMesh_IncrementalMesh
from OCP.GC import GC_MakeArcOfHyperbola
from OCP.GeomConvert import GeomConvert
from OCP.gp import gp_Ax2, gp_Dir, gp_Hypr, gp_Pnt
from OCP.TopAbs import TopAbs_Orientation
from OCP.TopLoc import TopLoc_Location

from ..design.mirror import MirrorDesign

__all__ = ["MirrorSolid", "build_solid"]

_ON_SURFACE_MM = 1e-6


@dataclass(frozen=True, eq=False)
class MirrorSolid:
    """A built body: the cadquery solid plus which of its faces are reflective."""

    design: MirrorDesign
    solid: "cq.Solid"
    reflective: tuple[int, ...]  # indices into solid.Faces()

    def faces(self) -> list["cq.Face"]:
        return self.solid.Faces()

    def is_valid(self) -> bool:
        return bool(self.solid.isValid())

    def volume_mm3(self) -> float:
        return float(self.solid.Volume())

    def export_step(self, path: str) -> None:
        cq.exporters.export(cq.Workplane().add(self.solid), path, exportType="STEP")

    def surface_error_mm(self, n: int = 41) -> float:
        """Largest |z - profile(r)| (mm) over an ``n x n`` (u, v) sample of each reflective B-rep face."""
        worst = 0.0
        prof = self.design.profile
        faces = self.faces()
        for i in self.reflective:
            ad = BRepAdaptor_Surface(faces[i].wrapped)
            us = np.linspace(ad.FirstUParameter(), ad.LastUParameter(), n)
            vs = np.linspace(ad.FirstVParameter(), ad.LastVParameter(), n)
            pts = np.array([[ad.Value(u, v).Coord() for v in vs] for u in us]).reshape(-1, 3)
            r = np.hypot(pts[:, 0], pts[:, 1])
            worst = max(worst, float(np.abs(pts[:, 2] - prof.z(r)).max()))
        return worst

    def tessellate(self, tolerance: float, angular_tolerance: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Triangulate: ``vertices (V, 3)`` mm, ``triangles (T, 3)`` outward-wound, ``reflective (T,)`` bool.

        Vertices are per face (shared edges appear once per face); merge them
        for a connected mesh.
        """
        BRepMesh_IncrementalMesh(self.solid.wrapped, tolerance, False, angular_tolerance, True)
        verts, tris, refl = [], [], []
        offset = 0
        reflective = set(self.reflective)
        for k, f in enumerate(self.faces()):
            loc = TopLoc_Location()
            poly = BRep_Tool.Triangulation_s(f.wrapped, loc)
            if poly is None:
                continue
            trsf = loc.Transformation()
            nv = poly.NbNodes()
            v = np.array([poly.Node(i).Transformed(trsf).Coord() for i in range(1, nv + 1)], dtype=float)
            t = np.array([poly.Triangle(i).Get() for i in range(1, poly.NbTriangles() + 1)], dtype=np.int64) - 1
            if f.wrapped.Orientation() == TopAbs_Orientation.TopAbs_REVERSED:
                t = t[:, [0, 2, 1]]
            verts.append(v)
            tris.append(t + offset)
            refl.append(np.full(len(t), k in reflective))
            offset += nv
        return np.concatenate(verts), np.concatenate(tris), np.concatenate(refl)


def _hyperbola_edge(a: float, b: float, r0: float, r1: float, r2: float) -> "cq.Edge":
    """Exact arc of ``z = b - (b/a) sqrt((r - r0)^2 + a^2)`` for ``r1 <= r <= r2`` in the XZ plane.

    Parametrised ``r = r0 + a sinh(u)``, ``z = b - b cosh(u)``: a hyperbola
    centred at ``(r0, b)`` with its transverse axis along ``-z``.
    """
    ax = gp_Ax2(gp_Pnt(r0, 0.0, b), gp_Dir(0.0, -1.0, 0.0), gp_Dir(0.0, 0.0, -1.0))
    hyp = gp_Hypr(ax, b, a)
    u1, u2 = math.asinh((r1 - r0) / a), math.asinh((r2 - r0) / a)
    arc = GC_MakeArcOfHyperbola(hyp, u1, u2, True).Value()
    # as a rational quadratic B-spline: still exact (a conic), and unlike a STEP HYPERBOLA entity
    # revolved into a SURFACE_OF_REVOLUTION it survives a STEP round trip through OpenCascade
    return cq.Edge(BRepBuilderAPI_MakeEdge(GeomConvert.CurveToBSplineCurve_s(arc)).Edge())


def _profile_edges(design: MirrorDesign) -> list["cq.Edge"]:
    """Closed profile (r, z) in the XZ plane, counter-clockwise, starting at the aperture edge."""
    p, bd = design.profile, design.body
    V = lambda r, z: cq.Vector(r, 0.0, z)  # noqa: E731
    r_in, R = p.aperture_radius, p.outer_radius
    z_in = float(p.z(r_in))
    z_R = float(p.z(R))
    edges: list[cq.Edge] = []
    r_h = r_in
    if p.has_rim:
        rj = p.rim_junction_radius
        z0, s0, _ = (float(x) for x in p.derivs(np.array(r_in)))
        zj = float(p.z(rj))
        z1 = z0 + s0 * (rj - r_in) / 2.0  # control point: a quadratic Bezier in linear r is the rim polynomial
        edges.append(cq.Edge.makeBezier([V(r_in, z0), V((r_in + rj) / 2.0, z1), V(rj, zj)]))
        r_h = rj
    edges.append(_hyperbola_edge(p.a, p.b, p.r0, r_h, R))
    zb, zf = bd.back_z, bd.flange_top_z
    pts = [V(R, z_R)]
    if bd.flange_radius > R:
        pts += [V(R, zf), V(bd.flange_radius, zf), V(bd.flange_radius, zb)]
    else:
        pts += [V(R, zb)]
    pts += [V(r_in, zb), V(r_in, z_in)]
    for a_, b_ in zip(pts[:-1], pts[1:]):
        edges.append(cq.Edge.makeLine(a_, b_))
    return edges


def build_solid(design: MirrorDesign) -> MirrorSolid:
    """Build the body of ``design`` (mm, mirror frame): revolve, then cut pocket and bolt holes."""
    bd = design.body
    wire = cq.Wire.assembleEdges(_profile_edges(design))
    solid = cq.Solid.revolve(wire, [], 360.0, cq.Vector(0, 0, 0), cq.Vector(0, 0, 1))
    if bd.has_pocket:
        box = cq.Solid.makeBox(bd.pocket_width, bd.pocket_height, bd.pocket_depth,
                               pnt=cq.Vector(-bd.pocket_width / 2, -bd.pocket_height / 2, bd.back_z))
        solid = solid.cut(box)
    if bd.bolt_count > 0:
        holes = []
        for k in range(bd.bolt_count):
            ang = 2 * math.pi * k / bd.bolt_count
            c = cq.Vector(bd.bolt_circle_radius * math.cos(ang), bd.bolt_circle_radius * math.sin(ang), bd.back_z - 1.0)
            holes.append(cq.Solid.makeCylinder(bd.bolt_hole_diameter / 2, bd.flange_thickness + 2.0, pnt=c))
        solid = solid.cut(cq.Compound.makeCompound(holes))
    if not isinstance(solid, cq.Solid):
        sols = solid.Solids()
        if len(sols) != 1:
            raise RuntimeError(f"{design.name}: body is not one solid after the cuts ({len(sols)} pieces)")
        solid = sols[0]
    return MirrorSolid(design, solid, _reflective_faces(design, solid))


def _reflective_faces(design: MirrorDesign, solid: "cq.Solid") -> tuple[int, ...]:
    """Faces whose sample points all lie on the profile, strictly inside the reflective annulus."""
    p = design.profile
    out = []
    for k, f in enumerate(solid.Faces()):
        ad = BRepAdaptor_Surface(f.wrapped)
        u = np.linspace(ad.FirstUParameter(), ad.LastUParameter(), 5)
        v = np.linspace(ad.FirstVParameter(), ad.LastVParameter(), 5)
        pts = np.array([ad.Value(a, b).Coord() for a in u for b in v])
        r = np.hypot(pts[:, 0], pts[:, 1])
        on = np.abs(pts[:, 2] - p.z(r)) < _ON_SURFACE_MM
        mid = pts[len(pts) // 2]
        rm = math.hypot(mid[0], mid[1])
        if on.all() and p.aperture_radius + 1e-6 < rm < p.outer_radius - 1e-6:
            out.append(k)
    if not out:
        raise RuntimeError(f"{design.name}: no reflective face found in the built body")
    return tuple(out)
