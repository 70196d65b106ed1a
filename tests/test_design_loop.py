"""The design loop: the geometric rig check, a rig's figures of merit against closed forms and a brute-force
ray cast, rigs placed by their viewpoints, designs as objects, automatic body depth, the as-built body."""

from __future__ import annotations

import dataclasses
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.design.presets import load_design
from mirrorlab.errors import RigError
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise
from mirrorlab.scene.rigcheck import check_rig_geometry
from mirrorlab.scene.scene import Scene
from mirrorlab.scene.metrics import design_metrics, single_mirror_scene

OZAWA = "ozawa2023-vertical"
COMPACT = "jud2014-compact"


def _edited(tmp_path: Path, name: str, *swaps: tuple[str, str]) -> Path:
    text = Path(load_scene(name).source).read_text()
    for a, b in swaps:
        assert a in text, a
        text = text.replace(a, b)
    p = tmp_path / f"{name}-edited.toml"
    p.write_text(text)
    return p


# -- the rig check -------------------------------------------------------------------------------------

def test_the_seed_rigs_pass_the_rig_check_with_their_blockages_as_warnings():
    for name in (COMPACT, OZAWA):
        c = check_rig_geometry(realise(load_scene(name), deform=False, assembly=False))
        assert c.ok, c.problems
        # the compact rig's standoffs each shadow about 1 % of a camera's stereo rays (3 posts of 5 mm at 41 mm)
        assert c.seconds < 5.0
    c = check_rig_geometry(realise(load_scene(COMPACT), deform=False, assembly=False))
    by = c.cameras["top"]["blocked_outgoing"]
    assert 0.005 < by["part 'standoff-0'"] < 0.03
    assert c.baseline["viewpoint_to_viewpoint_mm"] == pytest.approx(110.0, abs=1e-9)


def test_a_rig_whose_lower_mirror_blocks_the_upper_camera_is_refused_in_seconds(tmp_path):
    """The issue's case: the lower sensor moved up between the upper camera and its mirror.  The render is
    refused before anything is rendered, naming the lower mirror, in well under 5 s (it sat at 0/2 views
    for minutes before)."""
    from mirrorlab.render.dataset import render_dataset

    p = _edited(tmp_path, OZAWA, ('vertex_mm = [0.0, 0.0, -132.4]', 'vertex_mm = [0.0, 0.0, 70.0]'),
                ("baseline_mm = 246.0", "baseline_mm = 43.6"))
    c = check_rig_geometry(realise(load_scene(p), deform=False, assembly=False))
    blocked = [q for q in c.problems if q.kind == "blocked"]
    assert blocked and any("mirror 'lower'" in q.message and "camera 'upper'" in q.message for q in blocked), c.problems
    assert any(q.field == "rig.mirrors[1]" for q in blocked)
    t0 = time.perf_counter()
    with pytest.raises(RigError, match="mirror 'lower' blocks") as e:
        render_dataset(p, tmp_path / "ds", pairs=1, scale=0.05, progress=False)
    assert time.perf_counter() - t0 < 5.0
    assert str(p) in str(e.value)
    assert not (tmp_path / "ds" / "manifest.json").exists()


def test_overlapping_bodies_are_refused_naming_both(tmp_path):
    """The lower sensor moved up until the upper camera's housing enters the lower mirror's body; the
    declared baseline updated so that only the collision is wrong."""
    p = _edited(tmp_path, OZAWA, ('vertex_mm = [0.0, 0.0, -132.4]', 'vertex_mm = [0.0, 0.0, -40.0]'),
                ("baseline_mm = 246.0", "baseline_mm = 153.6"))
    c = check_rig_geometry(realise(load_scene(p), deform=False, assembly=False))
    col = [q for q in c.problems if q.kind == "collision"]
    assert any("camera 'upper' body" in q.message and "mirror 'lower' body" in q.message for q in col), c.problems
    assert all(q.kind != "baseline" for q in c.problems)
    hit = next(o for o in c.overlaps if o["a"] == "mirror 'lower' body" and o["b"] == "camera 'upper' body")
    # the housing (29 x 29 mm, from z = -7.8 down to -50.8) holds the lower mirror's body over that square: between
    # its back face (14 mm behind the vertex) and the reflective surface z(r) <= 0 (mesh polygons: a few 0.1 %)
    d = load_design("vstone-vs-c450mr")
    x = np.linspace(-14.5, 14.5, 1201)
    X, Y = np.meshgrid(x, x)
    thick = d.body.depth + d.profile.z(np.hypot(X, Y))
    expected = float(np.trapezoid(np.trapezoid(thick, x, axis=1), x))
    assert hit["volume_mm3"] == pytest.approx(expected, rel=0.01)


def test_attached_parts_may_touch_what_they_hold():
    """Ozawa's holder arms reach 0.5 mm into the camera bodies they are screwed to (attached_to): no collision;
    the same arm without attached_to is one."""
    sc = load_scene(OZAWA)
    assert check_rig_geometry(realise(sc, deform=False, assembly=False)).ok
    parts = tuple(dataclasses.replace(p, attached_to="") for p in sc.rig.parts)
    sc2 = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, parts=parts))
    c = check_rig_geometry(realise(sc2, deform=False, assembly=False))
    assert any("part 'upper-arm'" in q.message for q in c.problems if q.kind == "collision")
    hit = next(o for o in c.overlaps if "upper-arm" in o["b"])
    assert hit["volume_mm3"] == pytest.approx(16 * 16 * 0.5, rel=0.05)   # 16 x 16 mm arm, 0.5 mm into the body


def test_a_baseline_that_disagrees_with_the_viewpoints_is_refused(tmp_path):
    """The stereo baseline is viewpoint to viewpoint (110 mm for the compact rig, whose vertices are 90 mm apart)."""
    p = _edited(tmp_path, COMPACT, ("baseline_mm = 110.0", "baseline_mm = 90.0"))
    c = check_rig_geometry(realise(load_scene(p), deform=False, assembly=False))
    (b,) = [q for q in c.problems if q.kind == "baseline"]
    assert b.field == "rig.baseline_mm" and "110.00 mm apart" in b.message


def test_the_render_accepts_an_old_scene_files_vertex_to_vertex_baseline_with_a_warning(tmp_path):
    """A dataset's scene.json written before the stereo baseline was defined viewpoint to viewpoint says 90 mm (the
    compact rig's vertex-to-vertex distance): the render's check warns (the dataset resumes); 100 mm is refused."""
    from mirrorlab.render.dataset import check_rig

    p = _edited(tmp_path, COMPACT, ("baseline_mm = 110.0", "baseline_mm = 90.0"))
    c = check_rig(realise(load_scene(p), deform=False, assembly=False))
    assert c.ok and any("vertex-to-vertex" in w for w in c.warnings)
    p = _edited(tmp_path, COMPACT, ("baseline_mm = 110.0", "baseline_mm = 100.0"))
    with pytest.raises(RigError, match="rig.baseline_mm"):
        check_rig(realise(load_scene(p), deform=False, assembly=False))


@pytest.mark.render
def test_board_placement_gives_up_after_a_few_tries_with_the_reasons_counted(tmp_path):
    """Boards that can never qualify (squares of at least 500 px asked for): refused after max_tries draws (40 by
    default; 12 here, each try projects the board for both cameras), the reasons counted, naming the camera."""
    from mirrorlab.render.dataset import render_dataset
    from mirrorlab.scene.world import BoardPlacement

    assert BoardPlacement().max_tries == 40
    text = (Path(__file__).parent / "data" / "tiny-vertical.toml").read_text()
    p = tmp_path / "tiny.toml"
    assert "min_square_px = 5.0\n" in text
    p.write_text(text.replace("min_square_px = 5.0\n", "min_square_px = 500.0\nmax_tries = 12\n"))
    t0 = time.perf_counter()
    with pytest.raises(RigError, match=r"after 12 tries \(.*\(\d+x\)") as e:
        render_dataset(p, tmp_path / "ds", pairs=1, scale=0.25, progress=False, deform=False, assembly=False)
    counts = [int(x) for x in re.findall(r"\((\d+)x\)", str(e.value))]
    assert sum(counts) == 12
    assert "squares smaller than 500.0 px" in str(e.value) and re.search(r"(upper|lower): squares", str(e.value))
    assert time.perf_counter() - t0 < 60.0


# -- placing rigs ----------------------------------------------------------------------------------------

def test_a_rig_placed_by_its_baseline_equals_the_rig_placed_by_its_vertices():
    """Leaving out both mirrors' vertex_mm and giving baseline_mm stacks the viewpoints at +-baseline/2; for
    the compact rig that is the file's own placement (vertices +-45 mm: viewpoints 10 mm behind each)."""
    sc = load_scene(COMPACT)
    mirrors = tuple(dataclasses.replace(m, vertex_mm=None) for m in sc.rig.mirrors)
    sc2 = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, mirrors=mirrors))
    a, b = realise(sc, deform=False, assembly=False), realise(sc2, deform=False, assembly=False)
    for n in a.mirrors:
        np.testing.assert_allclose(b.mirrors[n].T_world_mirror, a.mirrors[n].T_world_mirror, atol=1e-12)
    for n in a.cameras:
        np.testing.assert_allclose(b.cameras[n].T_world_cam, a.cameras[n].T_world_cam, atol=1e-12)
    # and by a viewpoint: the top mirror's viewpoint 55 mm above the rig origin
    mirrors = (dataclasses.replace(sc.rig.mirrors[0], vertex_mm=None, viewpoint_mm=(0.0, 0.0, 55.0)), sc.rig.mirrors[1])
    c = realise(dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, mirrors=mirrors)), deform=False, assembly=False)
    np.testing.assert_allclose(c.mirrors["top"].T_world_mirror, a.mirrors["top"].T_world_mirror, atol=1e-12)


def test_a_scene_takes_design_objects_and_writes_them_inline():
    sc = load_scene(COMPACT)
    d = load_design("jud2014-top")
    d2 = d.replace(profile=dataclasses.replace(d.profile, a=32.0))
    mirrors = (dataclasses.replace(sc.rig.mirrors[0], design=d2), sc.rig.mirrors[1])
    sc2 = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, mirrors=mirrors))
    rr = realise(sc2, deform=False, assembly=False)
    assert rr.mirrors["top"].design.profile.a == 32.0
    back = Scene.from_dict(sc2.to_dict())          # the design written inline, read back as an object
    assert back.rig.mirrors[0].design == d2
    assert realise(back, deform=False, assembly=False).mirrors["top"].design.profile.a == 32.0


def test_body_depth_auto_is_the_smallest_valid_depth_and_follows_the_profile():
    """The issue's case: a sweep over a that left 4 of 8 designs invalid (body.depth too shallow) with a fixed depth."""
    from mirrorlab.errors import DesignError

    d = load_design("vstone-vs-c450mr")
    auto = d.replace(body=dataclasses.replace(d.body, depth="auto"))
    def need(design) -> float:
        """min_wall under the lowest surface point, and the flange's top no higher than the surface's edge"""
        p = design.profile
        z_min = float(np.min(p.z(np.linspace(0, p.outer_radius, 4001))))
        return max(design.body.min_wall - z_min, design.body.flange_thickness - float(p.z(p.outer_radius)))

    assert auto.body.depth == pytest.approx(math.ceil(need(auto) * 10) / 10, abs=1e-9)
    assert auto.depth_auto
    with pytest.raises(DesignError, match=r"body\.(depth|flange_thickness)"):
        d.replace(body=dataclasses.replace(d.body, depth=auto.body.depth - 0.2))
    for a in (10.0, 15.0, 20.0, 29.0, 40.0):
        deeper = auto.replace(profile=dataclasses.replace(auto.profile, a=a))   # never invalid for its depth
        assert deeper.body.depth - 0.1 - 1e-9 < need(deeper) <= deeper.body.depth + 1e-9
        with pytest.raises(DesignError, match=r"body\.(depth|flange_thickness)"):   # 0.2 mm shallower fails
            deeper.replace(body=dataclasses.replace(deeper.body, depth=deeper.body.depth - 0.2))
    assert auto.to_dict()["provenance"]["body.depth"].startswith("auto:")


# -- figures of merit against closed forms (central hyperboloid, camera at its outer focus) --------------

def _central_closed_form(design, fx: float, r: np.ndarray):
    """Image radius (px) and the outgoing ray's elevation (rad, mirror axis up) of mirror radius ``r``."""
    p = design.profile
    F = p.b + p.c
    z = p.z(r)
    return fx * r / (F - z), np.arctan2(z - (p.b - p.c), r)


def test_single_mirror_metrics_against_the_closed_form():
    d = load_design("vstone-vs-c450mr")
    sc = single_mirror_scene(d)
    m = design_metrics(sc)
    c = m.cameras["camera"]
    K = realise(sc, deform=False, assembly=False).cameras["camera"].intrinsics
    r = np.linspace(1e-3, d.profile.outer_radius, 200001)
    rho, el = _central_closed_form(d, K.fx, r)
    # rim radius (exact projection of the rim circle) and the focal length that fills the short side
    assert c["rim_radius_px"] == pytest.approx(rho[-1], rel=1e-9)
    assert c["focal_fill_mm"] * rho[-1] / 6.0 == pytest.approx(1944 / 2, rel=1e-9)
    # the stereo band without occlusion: lowest elevation at the rim (1-degree bins: within a bin)
    lo, hi = c["stereo_band_unoccluded_deg"]
    assert abs(lo - math.degrees(el[-1])) <= 1.0 + 1e-9
    # px per degree along elevation at the horizon: d rho / d elevation (the fan's neighbours: secants 1-2 px apart)
    k = int(np.argmin(np.abs(el)))
    drho_del = np.gradient(rho, el)[k] * math.pi / 180
    assert c["radial_px_per_deg_horizon"] == pytest.approx(abs(drho_del), rel=0.02)
    # along azimuth: the image circle's length over the ray's circle, rho / cos(elevation) per radian
    assert c["tangential_px_per_deg_horizon"] == pytest.approx(rho[k] * math.pi / 180 / math.cos(el[k]), rel=0.02)


def test_depth_resolution_of_a_central_pair_against_the_closed_form():
    """Ozawa's rig, both sensors central: the range change for one pixel in either image, from the closed-form
    mapping (image radius against elevation) and the triangle of the two viewpoints."""
    sc = load_scene(OZAWA)
    m = design_metrics(sc)
    rr = realise(sc, deform=False, assembly=False)
    d = rr.mirrors["upper"].design
    K = rr.cameras["upper"].intrinsics
    from mirrorlab.scene.rigcheck import viewpoints_world

    vp = viewpoints_world(rr)
    r = np.linspace(1e-3, d.profile.outer_radius, 400001)
    rho_px, el_m = _central_closed_form(d, K.fx, r)
    el = -el_m                                   # both mirrors face down: world elevation is the mirror's, negated
    order = np.argsort(el)
    dpx_del = np.gradient(rho_px[order], el[order])
    e0 = math.radians(m.pair["depth_elevation_deg"])
    centre = 0.5 * (vp["upper"] + vp["lower"])
    checked = 0
    for row in m.pair["depth"]:
        if row["step_1px_mm"] is None:
            continue
        checked += 1
        R = row["range_mm"]
        X = centre[2] + R * math.sin(e0)
        horiz = R * math.cos(e0)
        J = np.zeros((2, 2))
        for i, cam in enumerate(("upper", "lower")):
            dz = X - vp[cam][2]
            t = math.atan2(dz, horiz)
            k = float(np.interp(t, el[order], dpx_del))
            q = horiz * horiz + dz * dz
            J[i] = [k * (-dz / q), k * (horiz / q)]
        step = float(np.max(np.abs(np.linalg.inv(J)[0])))
        assert row["step_1px_mm"] == pytest.approx(step, rel=0.02), row
    assert checked >= 4     # of the five default ranges (0.25 m is inside the blind zone at this elevation)


# -- the blind zone and overlap against a brute-force forward ray cast --------------------------------------

def _forward_rays(rr, camera: str, azimuth: float, n_az: int = 720, n_r: int = 600):
    """A dense fan of ``camera``'s stereo rays heading within 4 deg of ``azimuth``, with occlusion found
    independently of the metrics' analytic solids: each leg is cast against the union of the rig's solids as exact
    meshes (manifold3d ray casts): the camera-mirror leg must be clear, the outgoing ray is kept up to its first hit."""
    import manifold3d

    from mirrorlab.scene.rigcheck import rig_solids
    from mirrorlab.scene.sight import REGION_STEREO, camera_sight

    s = camera_sight(rr, camera, n_az=n_az, n_r=n_r)
    ok = (s.region == REGION_STEREO) & s.in_image
    ok &= np.abs(np.angle(np.exp(1j * (s.azimuth - azimuth)))) < math.radians(4.0)
    P, D = s.origin_world[ok], s.direction_world[ok]
    C = rr.cameras[camera].T_world_cam[:3, 3]
    mirror = rr.cameras[camera].mirror
    solids = rig_solids(rr)
    union = lambda skip: manifold3d.Manifold.batch_boolean([x[3] for x in solids if x[1] not in skip],  # noqa: E731
                                                           manifold3d.OpType.Add)
    inc, out = union({f"mirror:{mirror}", f"camera:{camera}"}), union({f"mirror:{mirror}"})
    keep = np.zeros(len(P), bool)
    t_out = np.full(len(P), np.inf)
    far = 30000.0
    for k, (p, d) in enumerate(zip(P, D)):
        a = p - 0.05 * (p - C) / np.linalg.norm(p - C)
        if inc.ray_cast(C.tolist(), a.tolist()):
            continue
        keep[k] = True
        hits = out.ray_cast((p + 1e-3 * d).tolist(), (p + far * d).tolist())
        if hits:
            t_out[k] = hits[0].distance * far
    return P[keep], D[keep], t_out[keep]


def _seen_forward(rays, X: np.ndarray) -> np.ndarray:
    """Whether some ray of ``rays`` passes within half the rays' spacing of each point ``X`` ``(N, 3)``, before
    it meets a solid (a brute-force forward ray cast)."""
    P, D, t_out = rays
    out = np.zeros(len(X), bool)
    for j, x in enumerate(X):
        v = x - P
        t = np.sum(v * D, 1)
        perp = np.linalg.norm(v - t[:, None] * D, axis=1)
        out[j] = np.any((t > 0) & (t < t_out) & (perp < 0.006 * np.linalg.norm(v, axis=1) + 0.5))
    return out


def test_blind_zone_and_overlap_heights_against_a_brute_force_ray_cast():
    sc = load_scene(OZAWA)
    m = design_metrics(sc)
    rr = realise(sc, deform=False, assembly=False)
    from mirrorlab.scene.rigcheck import viewpoints_world

    vp = viewpoints_world(rr)
    centre = 0.5 * (vp["upper"] + vp["lower"])
    az = math.radians(45.0)
    rays = {c: _forward_rays(rr, c, az) for c in ("upper", "lower")}
    u = np.array([math.cos(az), math.sin(az), 0.0])
    edge = m.pair["blind_zone_from_mm"]
    rho = np.geomspace(edge, 20000.0, 73)
    step = rho[1] / rho[0]
    checked = 0
    for b in m.pair["blind_zone"][1::3]:
        e = math.radians(b["elevation_deg"])
        X = centre + rho[:, None] * (math.cos(e) * u + math.sin(e) * np.array([0.0, 0.0, 1.0]))
        inside = rr.scene.world.room.contains(X, 1.0)
        both = _seen_forward(rays["upper"], X) & _seen_forward(rays["lower"], X)
        both |= ~inside
        far = np.flip(np.cumprod(np.flip(both)).astype(bool))
        brute = float(rho[int(np.argmax(far))]) if far.any() and inside[int(np.argmax(far))] else None
        if b["nearest_mm"] is None or brute is None:
            assert b["nearest_mm"] == brute, (b, brute)
            continue
        assert brute / step**2 <= b["nearest_mm"] <= brute * step**2, (b, brute)
        checked += 1
    assert checked >= 2
    # overlap heights at 1 m: the band of heights both see, within three of the metric's 12.5 mm steps
    h = next(x for x in m.pair["overlap_heights"] if x["distance_mm"] == 1000.0)
    z = np.linspace(centre[2] - 2500, centre[2] + 2500, 401)
    z = z[(z > rr.scene.world.room.lo[2]) & (z < rr.scene.world.room.hi[2])]
    X = centre + 1000.0 * u + (z - centre[2])[:, None] * np.array([0.0, 0.0, 1.0])
    both = _seen_forward(rays["upper"], X) & _seen_forward(rays["lower"], X)
    assert both.any()
    dz = z[1] - z[0]
    assert abs(z[both].min() - h["heights_mm"][0]) <= 3 * dz
    assert abs(z[both].max() - h["heights_mm"][1]) <= 3 * dz


def test_the_common_band_does_not_depend_on_the_fan_of_rays():
    """The joint coverage is per world azimuth cell, each cell taking its nearest image radius: a coarser fan gives
    the same common band (the compact rig's -9..+9 deg; its cameras' images are mirrored in azimuth)."""
    bands = {f: design_metrics(COMPACT, n_az=f[0], n_r=f[1]).pair["common_band_deg"] for f in ((48, 128), (72, 160))}
    assert bands[(48, 128)] == bands[(72, 160)] == [-9.0, 9.0]


def test_metrics_of_a_rig_take_about_a_second():
    """The target is <= 1 s per rig on an idle 2-core machine; a shared test worker gets a generous bound."""
    design_metrics(COMPACT)                 # imports and compilation out of the way
    t0 = time.perf_counter()
    m = design_metrics(COMPACT)
    assert time.perf_counter() - t0 < 10.0
    assert m.pair["common_band_deg"] is not None and m.check["ok"]
    figs = m.figures()
    assert figs["pair.baseline_mm"] == pytest.approx(110.0)
    assert figs["pair.depth_step_1px_mm@2000"] > figs["pair.depth_step_1px_mm@1000"] > 0


# -- printing the as-built mirror ------------------------------------------------------------------------------

def test_the_as_built_body_is_watertight_and_its_volume_follows_the_surface(tmp_path):
    """The design's own surface gives the revolved body's volume (polygon error of the grid only); a deformed
    surface moves it by the mean height change times the area."""
    from mirrorlab.deform.manufacturing import Deformation, load_deformation_spec, manufacturing_class_path
    from mirrorlab.deform.products import write_print_body
    from mirrorlab.surfaces.design import DesignSurface

    d = load_design("jud2014-bottom")
    nom = write_print_body(d, tmp_path / "nominal.stl", surface=DesignSurface.of(d), n_r=96, n_phi=384)
    assert nom.watertight and nom.manifold and nom.winding_consistent
    # 384 segments: a circle's polygon loses 1 - sin(2 pi/n)/(2 pi/n) = 4.5e-5 of the area
    assert nom.volume_mm3 == pytest.approx(d.revolved_volume_mm3(), rel=2e-4)
    assert nom.bounds_mm[0][2] == pytest.approx(0.0, abs=1e-9)          # back face on the bed
    deformation = Deformation(d, load_deformation_spec(str(manufacturing_class_path("objet-sanded")), 1))
    hf = deformation.ground_truth()
    built = write_print_body(d, tmp_path / "built.stl", surface=hf, n_r=96, n_phi=384)
    assert built.watertight and built.manifold
    r = np.linspace(d.profile.aperture_radius, d.profile.outer_radius, 400)
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    R, P = np.meshgrid(r, phi, indexing="ij")
    dz = hf.sag(R, P) - DesignSurface.of(d).sag(R, P)
    expected = float(np.trapezoid(2 * np.pi * r * dz.mean(1), r))
    assert built.volume_mm3 - nom.volume_mm3 == pytest.approx(expected, rel=0.05, abs=5.0)


def test_monocular_rim_view_and_making_figures_against_closed_forms():
    """A design with an inner rim alone, facing up: its rim's rays (reflected by the profile's own slope, a closed
    form here) reach the ceiling between the distances the metric reports, to within the fan's sampling; the
    mass is the analytic volume times the density; the print time the volume over the FDM flow."""
    from mirrorlab.scene.metrics import MakeSettings

    d = load_design("jud2014-bottom")
    sc = single_mirror_scene(d)
    make = MakeSettings(density_g_cm3=1.25, layer_height_mm=0.15, line_width_mm=0.5, speed_mm_s=30.0)
    m = design_metrics(sc, make=make)
    mono = m.cameras["camera"]["monocular"]
    assert mono["floor"] is None and mono["ceiling"] is not None
    p = d.profile
    r = np.linspace(p.aperture_radius, p.rim_junction_radius, 20001)
    z, dz, _ = p.derivs(r)
    F = d.viewpoint_z
    inc = np.stack([r, z - F], 1)                          # (radial, axial) from the pinhole to the surface point
    inc /= np.linalg.norm(inc, axis=1, keepdims=True)
    n = np.stack([-dz, np.ones_like(dz)], 1) / np.sqrt(1 + dz * dz)[:, None]
    out = inc - 2 * np.sum(inc * n, 1, keepdims=True) * n
    up = out[:, 1] > 0
    room = sc.world.room
    r, z, out = r[up], z[up], out[up]
    t = (room.hi[2] - 1000.0 - z) / out[:, 1]               # the mirror's vertex 1 m above the floor
    dist = np.abs(r + t * out[:, 0])                        # the rim throws its rays across the axis
    # the camera's own lens (radius 6 mm, 0.5..10.5 mm behind the pinhole) and housing (30 x 30 mm, to 30.5 mm)
    # stop the rays that come back near the axis: the nearest radius of each ray over that height, against the
    # lens radius (surely blocked below it) and the housing's half diagonal (surely clear above it)
    zz = F + np.array([0.5, 30.5])
    rr_ = r[:, None] + (zz[None, :] - z[:, None]) / out[:, 1:2] * out[:, 0:1]
    closest = np.where(np.sign(rr_[:, 0]) != np.sign(rr_[:, 1]), 0.0, np.abs(rr_).min(1))
    # and the walls: inside at any azimuth within half the room's shorter side, at some azimuth up to its half diagonal
    half = (room.hi[:2] - room.lo[:2]) / 2
    maybe = (dist <= float(np.hypot(*half))) & (closest > 6.0)
    surely = (dist <= float(half.min())) & (closest > 15.0 * math.sqrt(2))
    c = mono["ceiling"]
    # the fan samples the rim every few px: its extremes lie between the closed form's sure and possible ends
    assert dist[maybe].min() - 1.0 <= c["nearest_mm"] <= dist[surely].min() * 1.05
    assert dist[surely].max() * 0.95 <= c["farthest_mm"] <= dist[maybe].max() + 1.0
    mm = m.mirrors["mirror"]
    assert mm["mass_g"] == pytest.approx(d.revolved_volume_mm3() / 1000 * 1.25, rel=1e-12)
    assert mm["print_time_h"] == pytest.approx(d.revolved_volume_mm3() / (0.15 * 0.5 * 30.0) / 3600, rel=1e-12)
