"""Designs: presets, serialisation, profile continuity, and field-naming validation errors."""

import dataclasses
import math

import numpy as np
import pytest

from mirrorlab.design import MirrorDesign, load_design
from mirrorlab.errors import DesignError


def test_presets_exist_with_provenance(presets):
    assert {"vstone-vs-c450mr", "jud2014-top", "jud2014-bottom"} <= set(presets)
    v = presets["vstone-vs-c450mr"].profile
    assert (v.a, v.b, 2 * v.outer_radius, v.r0) == (29.0, 40.0, 45.0, 0.0)
    assert round(v.c, 1) == 49.4  # Ozawa Table 1
    assert presets["vstone-vs-c450mr"].viewpoint_z == pytest.approx(40.0 + math.hypot(29, 40))
    for name in ("jud2014-top", "jud2014-bottom"):
        d = presets[name]
        assert d.profile.r0 == 10.0  # Jud eq. 1
        assert d.profile.has_rim and d.profile.aperture_radius > 0 and d.body.has_pocket
        # every value the paper does not give is marked as an assumption
        assert all(("assumption" in t) for k, t in d.provenance.items() if k != "profile.r0")
    for d in presets.values():
        assert d.provenance, d.name


def test_round_trip_dict_and_toml(presets, tmp_path):
    for d in presets.values():
        assert MirrorDesign.from_dict(d.to_dict()) == d
        p = d.save(tmp_path / f"{d.name}.toml")
        assert MirrorDesign.load(p) == d


def test_replace_derives_a_derived_viewpoint_again_and_keeps_a_given_one(presets, tmp_path):
    """Design sweep: the Vstone preset (viewpoint derived: the outer focus) with b = 40 -> 42 mm
    puts the camera at the new focus b + c = 42 + sqrt(29^2 + 42^2) = 93.039 mm, not at the old
    89.406 mm; a viewpoint given in the design file (Jud: 98 mm) or to replace() is kept.  Exact
    formulas: tolerance 1e-9 mm (float rounding)."""
    v = presets["vstone-vs-c450mr"]
    assert not v.viewpoint_z_given and v.viewpoint_z == pytest.approx(40 + math.hypot(29, 40), abs=1e-9)
    v42 = v.replace(profile=dataclasses.replace(v.profile, b=42.0))
    assert v42.viewpoint_z == pytest.approx(42 + math.hypot(29, 42), abs=1e-9)
    assert round(v42.viewpoint_z, 3) == 93.039 and not v42.viewpoint_z_given
    # a derived viewpoint stays derived through the dict, the file and back (it is written: exactly b + c)
    assert v42.to_dict()["viewpoint_z"] == v42.viewpoint_z
    assert not MirrorDesign.from_dict(v42.to_dict()).viewpoint_z_given
    assert MirrorDesign.from_dict(v42.to_dict()) == v42
    assert MirrorDesign.load(v42.save(tmp_path / "v42.toml")) == v42
    # given in the design file: kept
    j = presets["jud2014-top"]
    assert j.viewpoint_z_given and j.replace(profile=dataclasses.replace(j.profile, b=42.0)).viewpoint_z == 98.0
    # given to replace: kept through later profile changes and a round trip, until asked to derive
    g = v.replace(viewpoint_z=95.0)
    assert g.viewpoint_z_given and g != v.replace()
    g42 = g.replace(profile=dataclasses.replace(g.profile, b=42.0))
    assert g42.viewpoint_z == 95.0 and g42.to_dict()["viewpoint_z"] == 95.0
    assert MirrorDesign.load(g42.save(tmp_path / "g42.toml")) == g42
    assert g42.replace(viewpoint_z=None).viewpoint_z == pytest.approx(v42.viewpoint_z, abs=1e-9)
    # a derived viewpoint cannot follow a profile without a single focus
    with pytest.raises(DesignError) as ei:
        v.replace(profile=dataclasses.replace(v.profile, r0=2.0))
    assert ei.value.field == "viewpoint_z"


def test_central_profile_is_the_two_sheet_hyperboloid(presets):
    p = presets["vstone-vs-c450mr"].profile
    r = np.linspace(0, 40, 101)
    Z = p.b - p.z(r)  # vertex shifted to the origin: Z = b - z
    np.testing.assert_allclose(r**2 / p.a**2 - Z**2 / p.b**2, -1.0, atol=1e-12)


@pytest.mark.parametrize("name", ["jud2014-top", "jud2014-bottom"])
def test_rim_joins_hyperbola_with_continuous_height_and_slope(presets, name):
    p = presets[name].profile
    rj = p.rim_junction_radius
    eps = 1e-9
    z_in, s_in, c_in = (float(x) for x in p.derivs(np.array(rj - eps)))
    z_out, s_out, c_out = (float(x) for x in p.derivs(np.array(rj + eps)))
    # jumps of order eps * slope / eps * curvature are all a continuous profile can show
    assert abs(z_in - z_out) < 1e-8
    assert abs(s_in - s_out) < 1e-8
    # the rim is its own polynomial: curvature jumps (C1, not C2) and the slope at the aperture is the design value
    assert abs(c_in - c_out) > 1e-3
    assert float(p.derivs(np.array(p.aperture_radius))[1]) == pytest.approx(p.rim_inner_slope, abs=1e-12)
    # second order polynomial: third differences vanish on the rim
    r = np.linspace(p.aperture_radius, rj - 1e-6, 7)
    assert np.abs(np.diff(p.z(r), 3)).max() < 1e-11


def _with(d: MirrorDesign, **changes):
    data = d.to_dict()
    for key, val in changes.items():
        sec, _, f = key.partition("__")
        if f:
            if val is None:
                data[sec].pop(f, None)
            else:
                data[sec][f] = val
        else:
            data[sec] = val
    return data


@pytest.mark.parametrize(
    "changes, field, words",
    [
        ({"profile__a": 0.0}, "profile.a", "positive"),
        ({"profile__b": -3.0}, "profile.b", "positive"),
        ({"profile__aperture_radius": 9.0}, "profile.aperture_radius", "rim_junction_radius"),
        ({"profile__rim_junction_radius": 35.0}, "profile.rim_junction_radius", "outer_radius"),
        ({"profile__rim_junction_radius": 40.0}, "profile.rim_junction_radius", "outer_radius"),
        ({"profile__rim_inner_slope": -30.0}, "profile.rim_inner_slope", "folds back"),
        ({"profile__rim_inner_slope": 6.0}, "profile", "exceeds 80 deg"),
        ({"profile__rim_inner_slope": None}, "profile.rim_inner_slope", "required"),
        ({"body__flange_thickness": 20.0}, "body.flange_thickness", "intersects the mount"),
        ({"body__pocket_depth": 27.0}, "body.pocket_depth", "min_wall"),
        ({"body__depth": 12.5}, "body.depth", "min_wall"),
        ({"body__pocket_width": 60.0}, "body.pocket_width", "outer wall"),
        ({"body__bolt_circle_radius": 36.0}, "body.bolt_circle_radius", "cut into"),
        ({"body__bolt_count": 60}, "body.bolt_count", "do not fit"),
        ({"viewpoint_z": 0.5}, "viewpoint_z", "in front"),
        ({"profile__a": "thirty"}, "profile.a", "number"),
        ({"profile__colour": 3}, "profile.colour", "unknown field"),
        ({"profile__outer_radius": None}, "profile.outer_radius", "missing"),
    ],
)
def test_bad_designs_are_rejected_naming_the_field(presets, changes, field, words):
    with pytest.raises(DesignError) as ei:
        MirrorDesign.from_dict(_with(presets["jud2014-top"], **changes), source="cad/x.toml")
    e = ei.value
    assert e.field == field, str(e)
    assert words in str(e)
    assert str(e).startswith(f"cad/x.toml: {field}: ")


def test_central_profile_folding_back_from_a_near_viewpoint(presets):
    # a viewpoint just above a wide, strongly curved mirror sees the outer part edge-on
    data = _with(presets["vstone-vs-c450mr"], profile__outer_radius=60.0, body__depth=45.0, body__flange_radius=62.0)
    data["viewpoint_z"] = 20.0
    with pytest.raises(DesignError, match="folds back") as ei:
        MirrorDesign.from_dict(data)
    assert ei.value.field == "profile"


def test_design_file_errors_name_the_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("name = 'x'\n[profile]\na = 1.0\nb = \n")
    with pytest.raises(DesignError, match=str(bad)):
        MirrorDesign.load(bad)
    f = tmp_path / "neg.toml"
    d = load_design("vstone-vs-c450mr").to_dict()
    d["profile"]["b"] = -1.0
    import tomli_w

    f.write_text(tomli_w.dumps(d))
    with pytest.raises(DesignError) as ei:
        load_design(f)
    assert str(ei.value).startswith(f"{f}: profile.b: ")
    with pytest.raises(DesignError, match="no design file or preset"):
        load_design("no-such-mirror")


def test_analytic_volume_by_independent_quadrature(presets):
    # cross-check revolved_volume_mm3 with a plain midpoint sum (1e5 rings)
    for d in presets.values():
        p, b = d.profile, d.body
        n = 100000
        edges = np.linspace(p.aperture_radius, p.outer_radius, n + 1)
        r = (edges[:-1] + edges[1:]) / 2
        v = np.sum(2 * np.pi * r * (p.z(r) - b.back_z) * np.diff(edges))
        v += np.pi * (b.flange_radius**2 - p.outer_radius**2) * b.flange_thickness
        if b.has_pocket:
            v -= (b.pocket_width * b.pocket_height - np.pi * p.aperture_radius**2) * b.pocket_depth
        v -= b.bolt_count * np.pi * (b.bolt_hole_diameter / 2) ** 2 * b.flange_thickness
        assert d.revolved_volume_mm3() == pytest.approx(v, rel=1e-8)
