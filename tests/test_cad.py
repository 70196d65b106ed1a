"""CAD export: exact B-rep, watertight STL, volume, sag error against the analytic profile."""

import json

import numpy as np
import pytest

from mirrorlab.design import load_design

pytestmark = pytest.mark.cad


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    from mirrorlab.cad import export_design

    out = tmp_path_factory.mktemp("cad")
    tol = 0.003
    return out, tol, {n: export_design(load_design(n), out, tolerance=tol) for n in ("jud2014-top", "vstone-vs-c450mr")}


@pytest.mark.parametrize("name", ["jud2014-top", "vstone-vs-c450mr"])
def test_stl_is_watertight_with_the_analytic_volume(exports, name):
    import trimesh

    out, tol, summaries = exports
    s = summaries[name]
    m = trimesh.load(out / f"{name}.stl")
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    analytic = load_design(name).revolved_volume_mm3()
    # the bound is 0.5 %; chordal tessellation at 3 um loses ~0.01 % (measured)
    assert abs(m.volume - analytic) / analytic < 0.005
    assert s.to_dict()["volume_mm3"]["brep"] == pytest.approx(analytic, rel=1e-9)  # the B-rep itself is exact
    assert s.watertight is True and s.triangles == len(m.faces)
    with open(out / f"{name}.stl", "rb") as f:
        head = f.read(84)
    assert not head.startswith(b"solid") or int.from_bytes(head[80:84], "little") == len(m.faces)  # binary STL


@pytest.mark.parametrize("name", ["jud2014-top", "vstone-vs-c450mr"])
def test_reflective_surface_within_tolerance(exports, name):
    out, tol, summaries = exports
    rs = summaries[name].to_dict()["reflective_surface"]
    assert rs["brep_max_error_um"] < 1e-3        # <= 1 um asked; exact curves give ~1e-11 um
    assert rs["stl_vertex_max_sag_error_um"] < 1e-3
    # between vertices the facets deviate by at most the linear deflection asked for
    assert 0 < rs["stl_facet_max_sag_error_um"] <= 1000 * tol * 1.05
    # check the file itself: vertices on the reflective annulus lie on the profile
    import trimesh

    d = load_design(name)
    m = trimesh.load(out / f"{name}.stl")
    v = m.vertices
    r = np.hypot(v[:, 0], v[:, 1])
    p = d.profile
    on = (r > p.aperture_radius + 1e-3) & (r < p.outer_radius - 1e-3) & (v[:, 2] > d.body.back_z + 1e-3)
    top = on & (np.abs(v[:, 2] - p.z(r)) < 0.01)
    assert top.sum() > 1000
    # binary STL stores float32: spacing 3.8e-6 mm for 32..64 mm, so rounding x, y (r by up to 2.7e-6 mm,
    # times slopes below 1) and z (1.9e-6 mm) moves a vertex off the profile by at most ~5e-6 mm
    # (measured 1.2-2.0e-6); bound 2x that worst case
    assert np.abs(v[top, 2] - p.z(r[top])).max() < 1e-5


def test_summary_json_and_step_round_trip(exports):
    import cadquery as cq

    out, tol, summaries = exports
    s = json.loads((out / "jud2014-top.json").read_text())
    assert s["tessellation"]["tolerance_mm"] == tol
    assert s["mass_g"] == pytest.approx(s["volume_mm3"]["stl"] * s["density_g_cm3"] / 1000)
    w = s["walls_mm"]
    assert min(v for k, v in w.items() if k != "min_wall") >= w["min_wall"]
    assert w["pocket_roof"] > 0 and "between_holes" in w
    step = cq.importers.importStep(str(out / "jud2014-top.step"))
    assert step.val().Volume() == pytest.approx(s["volume_mm3"]["brep"], rel=1e-6)
    bb = step.val().BoundingBox()
    d = load_design("jud2014-top")
    assert bb.zmin == pytest.approx(d.body.back_z, abs=1e-6)
    assert bb.zmax == pytest.approx(0.0, abs=1e-6)  # vertex ring at z = 0 (mirror frame)
    assert bb.xmax == pytest.approx(d.body.flange_radius, abs=1e-6)


def test_body_features_are_cut(exports):
    """The pocket, bore and bolt holes really are in the solid: probe points inside them."""
    from mirrorlab.cad.solid import build_solid

    d = load_design("jud2014-top")
    ms = build_solid(d)
    import cadquery as cq

    def inside(x, y, z):
        return ms.solid.isInside(cq.Vector(x, y, z))

    b = d.body
    assert not inside(0, 0, b.back_z + b.pocket_depth / 2)          # camera pocket
    assert not inside(b.pocket_width / 2 - 0.5, b.pocket_height / 2 - 0.5, b.back_z + 1)
    assert not inside(0, 0, -3.0)                                    # aperture bore
    assert not inside(b.bolt_circle_radius, 0, b.back_z + 1)         # bolt hole 0
    assert inside(b.bolt_circle_radius, 2.5, b.back_z + 1)           # flange between holes
    assert inside(0, 20.0, -10.0)                                    # body under the surface
    assert not inside(0, 20.0, float(d.profile.z(20.0)) + 0.01)      # just above the reflective surface
