"""Scene files, cameras, non-central projection and the Mitsuba scene dict (no rendering)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.frames import apply_T, invert_T, make_T
from mirrorlab.geometry.projection import backproject, project_points
from mirrorlab.geometry.rays import closest_distance_to_point, reflect
from mirrorlab.scene import PinholeCamera, load_scene, scene_names
from mirrorlab.scene.realise import realise

DATA = Path(__file__).parent / "data"


def test_both_seed_rigs_load_and_are_possible():
    from mirrorlab.render.dataset import check_rig

    assert {"jud2014-compact", "ozawa2023-vertical"} <= set(scene_names())
    for name in ("jud2014-compact", "ozawa2023-vertical"):
        sc = load_scene(name)
        rr = realise(sc, deform=False)
        check_rig(rr)  # raises on an impossible rig
        assert len(rr.cameras) == 2 and len(rr.mirrors) == 2
    oz = realise(load_scene("ozawa2023-vertical"), deform=False, assembly=False)
    c = oz.cameras["lower"].intrinsics
    assert (c.width, c.height) == (5472, 3648) and c.fx == pytest.approx(12.0 / 2.4e-3)
    # baseline between the two viewpoints (inner foci, z = b - c in each mirror frame) is 246 mm
    foci = [apply_T(m.T_world_mirror, [0, 0, m.design.profile.b - m.design.profile.c]) for m in oz.mirrors.values()]
    assert np.linalg.norm(foci[0] - foci[1]) == pytest.approx(246.0, abs=1e-9)
    jud = realise(load_scene("jud2014-compact"), deform=False, assembly=False)
    assert jud.cameras["bottom"].intrinsics.width == 2592 and jud.cameras["bottom"].intrinsics.height == 1944
    # each Jud camera sits at the design viewpoint of the mirror it views, inside the other mirror
    for cam in jud.cameras.values():
        p = apply_T(invert_T(jud.mirrors[cam.mirror].T_world_mirror), cam.T_world_cam[:3, 3])
        assert p == pytest.approx([0, 0, jud.mirrors[cam.mirror].design.viewpoint_z], abs=1e-9)


def test_assembly_errors_and_deformation_are_applied():
    sc = load_scene("jud2014-compact")
    rr = realise(sc)
    for m in rr.mirrors.values():
        assert not np.allclose(m.T_world_mirror, m.T_world_mirror_nominal)
        assert type(m.surface).__name__ == "HeightField"
    nominal = realise(sc, deform=False, assembly=False)
    for m in nominal.mirrors.values():
        assert np.array_equal(m.T_world_mirror, m.T_world_mirror_nominal)


def test_camera_distortion_round_trip_and_scaling():
    K = PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5, (-0.2, 0.05, 0.001, -0.0005, 0.0))
    rng = np.random.default_rng(0)
    px = rng.uniform([0, 0], [640, 480], (500, 2))
    d = K.rays(px)
    assert np.max(np.abs(K.project(d) - px)) < 1e-9
    # the OpenCV pixel convention survives scaling: the image centre stays the image centre
    Ks = PinholeCamera(2592, 1944, 2727.0, 2727.0, 1295.5, 971.5).scaled(0.25)
    assert (Ks.width, Ks.height, Ks.cx, Ks.cy) == (648, 486, 323.5, 242.5)


def test_projection_round_trip_on_deformed_surface_off_axis_camera():
    """Forward (Fermat, Newton) then backward hits the world point to 1e-8 mm; the reflection law holds."""
    rr = realise(load_scene("jud2014-compact"))
    cam = rr.cameras["bottom"]
    mir = rr.mirrors[cam.mirror]
    T_mc = invert_T(mir.T_world_mirror) @ cam.T_world_cam
    assert np.linalg.norm(T_mc[:2, 3]) > 0.05  # the assembly error puts the camera off the axis
    rng = np.random.default_rng(1)
    az = rng.uniform(-np.pi, np.pi, 400)
    X_w = np.stack([800 * np.cos(az), 800 * np.sin(az), rng.uniform(100, 260, 400)], axis=1)
    X_m = apply_T(invert_T(mir.T_world_mirror), X_w)
    px, refl = project_points(mir.surface, cam.intrinsics, T_mc, X_m, mir.r_stereo)
    ok = refl.converged
    assert ok.mean() > 0.9
    bp = backproject(mir.surface, cam.intrinsics, T_mc, px[ok])
    assert np.max(closest_distance_to_point(bp.origin, bp.direction, X_m[ok])) < 1e-8
    # reflection law at the solved point: the reflected camera ray points at the world point
    d_in = refl.point[ok] - T_mc[:3, 3]
    d_out = reflect(d_in / np.linalg.norm(d_in, axis=1, keepdims=True), refl.normal[ok])
    to_x = X_m[ok] - refl.point[ok]
    to_x /= np.linalg.norm(to_x, axis=1, keepdims=True)
    assert np.max(np.linalg.norm(d_out - to_x, axis=1)) < 1e-9


def _write(tmp_path, text):
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return p


def _base_text():
    return (DATA / "tiny-vertical.toml").read_text()


def test_bad_scene_files_name_file_and_field(tmp_path):
    p = _write(tmp_path, _base_text().replace("width = 800\n", "", 1))
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert str(p) in str(e.value) and "rig.cameras[0].width" in str(e.value) and "missing" in str(e.value)
    p = _write(tmp_path, _base_text().replace("square_mm = 60.0", "square_mm = \"big\""))
    with pytest.raises(InputError, match=r"world\.board\.square_mm: expected a number"):
        load_scene(p)
    p = _write(tmp_path, _base_text().replace('mirror = "upper"', 'mirror = "middle"'))
    with pytest.raises(InputError, match=r"rig\.cameras\[0\]\.mirror"):
        load_scene(p)
    p = _write(tmp_path, _base_text().replace("[world.board]", "[world.board]\ncolour = 3"))
    with pytest.raises(InputError, match=r"world\.board\.colour: unknown field"):
        load_scene(p)
    p = _write(tmp_path, _base_text().replace("lens_front_mm = 2.0", "lens_front_mm = -1.0", 1))
    with pytest.raises(InputError, match=r"rig\.cameras\[0\]\.lens_front_mm"):
        load_scene(p)
    with pytest.raises(InputError, match="no scene file"):
        load_scene("no-such-scene")


def test_impossible_rigs_are_refused(tmp_path):
    from mirrorlab.render.dataset import RigError, check_rig

    # camera pinhole 5 mm behind the vertex: inside the glass of a mirror without aperture
    p = _write(tmp_path, _base_text().replace("lens_front_mm = 2.0", "lens_front_mm = 2.0\ndistance_mm = -5.0", 1))
    with pytest.raises(RigError, match="inside the body of mirror 'upper'") as e:
        check_rig(realise(load_scene(p)))
    assert "rig.cameras[0]" in str(e.value)
    p = _write(tmp_path, _base_text() + '\n[[world.leds]]\nname = "out"\nposition_mm = [9000.0, 0.0, 100.0]\n')
    with pytest.raises(RigError, match="behind a wall"):
        check_rig(realise(load_scene(p)))
    p = _write(tmp_path, _base_text().replace('name = "upper"\nmirror = "upper"', 'name = "upper"\nmirror = "upper"\ntilt_deg = [80.0, 0.0]'))
    with pytest.raises(RigError, match="does not see mirror"):
        check_rig(realise(load_scene(p)))


def test_scene_dict_is_inspectable_without_rendering():
    from mirrorlab.render.scene_dict import MITSUBA_FROM_OPENCV, build_scene_dict

    sc = load_scene(DATA / "tiny-vertical.toml")
    rr = realise(sc, deform=False)
    assets = {k: f"/nonexistent/{k}" for k in
              [f"mirror__{m}" for m in rr.mirrors] + [f"room__{w}" for w in
               ("floor", "ceiling", "wall_xmin", "wall_xmax", "wall_ymin", "wall_ymax")]}
    d = build_scene_dict(rr, assets, sc.render, sc.world.board, np.eye(4))
    for name, cam in rr.cameras.items():
        s = d[f"sensor__{name}"]
        K = cam.intrinsics
        assert s["fov_axis"] == "x" and s["fov"] == pytest.approx(math.degrees(2 * math.atan(K.width / (2 * K.fx))))
        assert s["film"]["rfilter"]["type"] == "box"
        assert np.allclose(s["to_world"]["transform"], cam.T_world_cam @ MITSUBA_FROM_OPENCV)
    for name in rr.mirrors:
        m = d[f"mirror__{name}"]
        assert m["bsdf"]["type"] == "conductor" and m["face_normals"] is False and "emitter" not in m
    # everything else is self-lit with a black BSDF
    others = [v for k, v in d.items() if isinstance(v, dict) and k.split("__")[0] in ("room", "board", "static", "target")]
    assert len(others) == 6 + 2 + 1  # walls, board (checker + surround), merged solids
    pieces = {p["name"] for p in d["static__solids"]["pieces"]}
    assert {f"camera_lens__{c}" for c in rr.cameras} | {f"camera_body__{c}" for c in rr.cameras} <= pieces
    assert d["static__solids"]["emitter"]["radiance"]["type"] == "mesh_attribute"
    for v in others:
        assert v["emitter"]["type"] == "area" and v["bsdf"]["reflectance"]["value"] == [0.0, 0.0, 0.0]


def test_mitsuba_sensor_matches_opencv_pixel_convention():
    """Rays Mitsuba generates for pixel centres equal PinholeCamera.rays (off-centre principal point)."""
    from mirrorlab.render.backend import load_mitsuba
    from mirrorlab.render.scene_dict import sensor_dict

    mi, _ = load_mitsuba()
    K = PinholeCamera(64, 48, 50.0, 50.0, 30.0, 20.0)
    T = make_T(np.eye(3), [1.0, 2.0, 3.0])
    sd = sensor_dict(K, T, 4, "independent")
    sd["to_world"] = mi.ScalarTransform4f(sd["to_world"]["transform"])
    s = mi.load_dict(sd)
    for u, v in [(0, 0), (10, 30), (63, 47), (30, 20)]:
        ray, _ = s.sample_ray(0.0, 0.5, mi.Point2f((u + 0.5) / K.width, (v + 0.5) / K.height), mi.Point2f(0.5, 0.5))
        d = np.array(ray.d, float).ravel()
        assert d == pytest.approx(K.rays(np.array([u, v], float)), abs=2e-6)


def test_sensor_noise_statistics_and_quantisation():
    """Shot noise is Poisson in electrons, read noise Gaussian; checked on a flat field
    (4e4 pixels: the variance estimate is good to about 1.5 %, bound 5 %)."""
    from mirrorlab.scene.sensor import apply_sensor
    from mirrorlab.scene.scene import SensorModel

    m = SensorModel(noise=True, full_well_e=8000.0, read_noise_e=3.0, exposure=0.5, bits=16, response="linear")
    flat = np.full((200, 200, 1), 0.6)
    dn = apply_sensor(flat, m, seed=4).astype(float)
    e = dn / 65535.0 * m.full_well_e
    mean_e = 0.6 * 0.5 * 8000.0
    assert e.mean() == pytest.approx(mean_e, rel=2e-3)
    assert e.var() == pytest.approx(mean_e + 3.0**2, rel=0.05)
    assert np.array_equal(dn, apply_sensor(flat, m, seed=4))           # seeded
    assert not np.array_equal(dn, apply_sensor(flat, m, seed=5))
    clean = apply_sensor(flat, SensorModel(noise=False, bits=8, response="linear", exposure=1.0), seed=0)
    assert clean.dtype == np.uint8 and np.all(clean == round(0.6 * 255))


def test_sensor_noise_is_a_continuous_function_of_the_radiance():
    """Renders differ in the last bits between CPUs (drjit compiles for the host's vector width:
    62-70 % of the values of an 800 x 600 render differ, by at most 1e-5 relative, between AVX2 and
    AVX-512).  With a fixed number of draws per pixel the noise image stays the same: a 1e-5
    relative change moves a pixel only where it sits on a quantisation step (measured 0.04 % of
    the pixels, bound 2 %), and by one grey level at most.  Low means use the
    exact Poisson quantile: P(K = 0) = exp(-mu) (2e5 draws: sampling error 0.001, bound 0.005)."""
    from mirrorlab.scene.sensor import apply_sensor, poisson_quantile
    from mirrorlab.scene.scene import SensorModel

    g = np.random.default_rng(3)
    m = SensorModel(noise=True, full_well_e=8000.0, read_noise_e=3.0, exposure=0.85, bits=8, response="srgb")
    rad = g.uniform(0.0, 1.0, (300, 400, 3)).astype(np.float32)
    rad2 = (rad * (1 + g.uniform(-1e-5, 1e-5, rad.shape))).astype(np.float32)
    a, b = apply_sensor(rad, m, 7).astype(int), apply_sensor(rad2, m, 7).astype(int)
    assert np.mean(a != b) < 0.02 and np.abs(a - b).max() <= 1
    k = poisson_quantile(np.full(200000, 2.5), g.standard_normal(200000))
    assert np.all(k == np.round(k)) and np.mean(k == 0) == pytest.approx(np.exp(-2.5), abs=0.005)
    assert k.var() == pytest.approx(2.5, rel=0.02)                     # sampling error of the variance ~0.7 %
    assert np.all(poisson_quantile(np.zeros(5), g.standard_normal(5)) == 0)   # no light, no shot noise
    # the exact branch's tail: Phi(z) rounds to 1 above z ~ 8.3; z is capped at 6 there (the 6-sigma
    # quantile of Poisson(0.01) is 3, of Poisson(39) about 81)
    far = poisson_quantile(np.array([0.01, 39.0, 0.01, 39.0]), np.array([9.0, 9.0, -9.0, -9.0]))
    assert list(far[[0, 2, 3]]) == [3.0, 0.0, 8.0] and 75 <= far[1] <= 85, far
    # the two branches meet: below and at 40 e- the quantiles differ by less than one electron
    z = np.linspace(-3.0, 3.0, 61)
    assert np.abs(poisson_quantile(np.full(61, 39.999), z) - poisson_quantile(np.full(61, 40.0), z)).max() < 1.0
    with pytest.raises(ValueError, match="NaN or infinite"):
        apply_sensor(np.full((2, 2, 3), np.nan), m, 1)


def test_embedded_cameras_follow_their_host_mirror_when_the_baseline_changes(tmp_path):
    from mirrorlab.render.dataset import check_rig

    text = (Path(load_scene("jud2014-compact").source)).read_text()
    text = text.replace("vertex_mm = [0.0, 0.0, 45.0]", "vertex_mm = [0.0, 0.0, 60.0]")
    text = text.replace("vertex_mm = [0.0, 0.0, -45.0]", "vertex_mm = [0.0, 0.0, -60.0]")
    # the rest of the rig follows, or the rig check refuses it: the standoffs' ends, the rig 15 mm higher
    # (the bottom mirror's back would enter the robot body), the stereo baseline (viewpoint to viewpoint)
    text = text.replace("-72.0]", "-87.0]").replace(", 72.0]", ", 87.0]")
    text = text.replace("position_mm = [0.0, 0.0, 175.0]", "position_mm = [0.0, 0.0, 190.0]")
    text = text.replace("baseline_mm = 110.0", "baseline_mm = 140.0")
    p = tmp_path / "wide.toml"
    p.write_text(text)
    rr = realise(load_scene(p), deform=False, assembly=False)
    check_rig(rr)
    for cam in rr.cameras.values():
        host = rr.mirrors[cam.name]  # each camera is embedded in the mirror of its own name
        p_host = apply_T(invert_T(host.T_world_mirror), cam.T_world_cam[:3, 3])
        assert p_host == pytest.approx([0.0, 0.0, -8.0], abs=1e-9)
        # 120 mm baseline: the viewed mirror is now 128 mm away, not the design's 98 mm
        p_view = apply_T(invert_T(rr.mirrors[cam.mirror].T_world_mirror), cam.T_world_cam[:3, 3])
        assert p_view[2] == pytest.approx(128.0, abs=1e-9)


def test_render_camera_covers_distorted_and_non_square_cameras():
    """The ideal square-pixel render camera sees every pixel of the real camera (so resampling
    never reads outside the render), and is the camera itself when nothing needs resampling."""
    from mirrorlab.render.scene_dict import render_intrinsics

    K = PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5)
    assert render_intrinsics(K)[0] is K
    for K in (PinholeCamera(640, 480, 500.0, 520.0, 300.0, 250.0),
              PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5, (-0.25, 0.08, 0.001, 0.0, 0.0))):
        Kr, _ = render_intrinsics(K)
        assert Kr.fx == Kr.fy == max(K.fx, K.fy)
        q = Kr.project(K.rays(K.pixel_grid().reshape(-1, 2)))
        assert q.min() >= 0.0 and q[:, 0].max() <= Kr.width - 1 and q[:, 1].max() <= Kr.height - 1


def test_describe_rig_reports_mirror_size_bands_and_overlap():
    """The compact rig's stereo bands meet only near the horizon (the two cameras look in opposite
    directions); the overlap at 1 m contains the rig centre; the Vstone rim image radius is
    f * R / (viewpoint_z - s(R)) = 5000 * 22.5 / 100.0 = 1125 px (1 % for assembly errors)."""
    from click.testing import CliRunner

    from mirrorlab.cli import main
    from mirrorlab.scene.describe import describe_rig

    d = describe_rig(realise(load_scene("jud2014-compact"), deform=False), distance_mm=1000.0)
    bot, top = d.cameras["bottom"].stereo_elevation_deg, d.cameras["top"].stereo_elevation_deg
    assert bot[1] < 15 and top[0] > -15 and bot[0] < -60 and top[1] > 60
    lo, hi = d.heights_mm
    assert lo < 175.0 < hi and hi - lo < 600
    assert type(d).from_dict(d.to_dict()) == d and d.summary_lines()[-1].startswith("at 1000 mm from the axis")
    oz = describe_rig(realise(load_scene("ozawa2023-vertical"), deform=False, assembly=False))
    assert oz.cameras["lower"].rim_radius_px == pytest.approx(1125.0, rel=0.01)
    assert all(c.rim_inside_image for c in oz.cameras.values())
    r = CliRunner().invoke(main, ["scene", "describe", "jud2014-compact"])
    assert r.exit_code == 0 and "every camera sees heights" in r.output


def test_projection_jacobians_match_finite_differences():
    """Implicit-function derivatives of the non-central projection against central differences
    (h = 1e-4 mm / 1e-7 rad; the Newton solve converges to ~1e-12 mm, so the differences are good
    to about 1e-9 relative for points and centre and 2e-6 for the rotation step; bound 1e-5 relative to the largest entry), on the deformed surface
    with an off-axis, distorted camera."""
    from mirrorlab.frames import rotation_from_rotvec
    from mirrorlab.geometry.projection import project_points_jacobian

    rr = realise(load_scene("jud2014-compact"))
    cam = rr.cameras["bottom"]
    mir = rr.mirrors[cam.mirror]
    K = PinholeCamera(cam.intrinsics.width, cam.intrinsics.height, cam.intrinsics.fx, cam.intrinsics.fy,
                      cam.intrinsics.cx, cam.intrinsics.cy, (-0.1, 0.02, 0.001, -0.0005, 0.0))
    T = invert_T(mir.T_world_mirror) @ cam.T_world_cam
    rng = np.random.default_rng(3)
    az = rng.uniform(-np.pi, np.pi, 40)
    X_w = np.stack([700 * np.cos(az), 700 * np.sin(az), rng.uniform(120, 230, 40)], axis=1)
    X = apply_T(invert_T(mir.T_world_mirror), X_w)
    J = project_points_jacobian(mir.surface, K, T, X, mir.r_stereo)
    ok = J.reflection.converged
    assert ok.mean() > 0.9
    for D in (J.d_point, J.d_centre, J.d_rotation):
        assert np.all(np.isfinite(D[ok])) and np.abs(D[ok]).max() > 0

    def px_of(Tm, Xm):
        return project_points(mir.surface, K, Tm, Xm, mir.r_stereo)[0]

    for k in range(3):
        e = np.zeros(3)
        e[k] = 1e-4
        fd = (px_of(T, X + e) - px_of(T, X - e)) / 2e-4
        assert np.nanmax(np.abs(fd[ok] - J.d_point[ok][:, :, k])) < 1e-5 * np.nanmax(np.abs(J.d_point[ok]))
        Tp, Tm = T.copy(), T.copy()
        Tp[:3, 3] += e
        Tm[:3, 3] -= e
        fd = (px_of(Tp, X) - px_of(Tm, X)) / 2e-4
        assert np.nanmax(np.abs(fd[ok] - J.d_centre[ok][:, :, k])) < 1e-5 * np.nanmax(np.abs(J.d_centre[ok]))
        w = np.zeros(3)
        w[k] = 1e-7
        Tp, Tm = T.copy(), T.copy()
        Tp[:3, :3] = T[:3, :3] @ rotation_from_rotvec(w)
        Tm[:3, :3] = T[:3, :3] @ rotation_from_rotvec(-w)
        fd = (px_of(Tp, X) - px_of(Tm, X)) / 2e-7
        assert np.nanmax(np.abs(fd[ok] - J.d_rotation[ok][:, :, k])) < 1e-5 * np.nanmax(np.abs(J.d_rotation[ok]))


def test_the_start_search_in_blocks_gives_the_same_points(monkeypatch):
    """The numpy start search runs in blocks of points (its memory: a height field's sag holds
    n_search x 16 spline terms per point); block boundaries must not change a single bit."""
    from mirrorlab.geometry import projection as pr
    from mirrorlab.scene.realise import realise

    rr = realise(load_scene("jud2014-compact"), scale=0.25)
    m = rr.mirrors["top"]
    rng = np.random.default_rng(3)
    x = np.c_[rng.uniform(-2000, 2000, 500), rng.uniform(-2000, 2000, 500), rng.uniform(-300, 300, 500)]
    c = np.array([0.0, 0.0, 98.0])
    whole = pr.reflection_points(m.surface, c, x, m.r_stereo)
    monkeypatch.setattr(pr, "SEARCH_BLOCK", 37)
    blocks = pr.reflection_points(m.surface, c, x, m.r_stereo)
    assert whole.converged.sum() > 100
    assert np.array_equal(whole.point, blocks.point, equal_nan=True) and np.array_equal(whole.converged, blocks.converged)


def test_named_placements(tmp_path):
    """``[world] placement = "NAME"`` selects a named placement; ``with_placement`` another; the choice
    survives the round trip through scene.json; unknown names are refused naming file and field."""
    import re

    from mirrorlab.errors import InputError
    from mirrorlab.scene.scene import Scene, load_scene

    text = (Path(__file__).resolve().parents[1] / "scenes" / "jud2014-compact.toml").read_text()
    text = text.replace("[[world.leds]]", "[world.placements.far]\ndistance_mm = [1000.0, 1500.0]\n\n[[world.leds]]", 1)
    p = tmp_path / "two.toml"
    p.write_text(text)
    sc = load_scene(p)
    assert sc.world.placement_name == "near-to-far" and len(sc.world.placement.bands) == 3
    ref = sc.with_reference_placement()     # the paper's protocol, as the reports render
    assert ref.world.placement_name == "jud2014" and ref.world.placement.distance_mm == (450.0, 900.0)
    far = sc.with_placement("far")
    assert far.world.placement_name == "far" and far.world.placement.distance_mm == (1000.0, 1500.0)
    back = Scene.from_dict(far.to_dict())
    assert back.world.placement == far.world.placement and back.world.placement_name == "far"
    with pytest.raises(InputError, match=re.escape(str(p)) + ".*world.placements.*far, jud2014, near-to-far"):
        sc.with_placement("near")
    p.write_text(text.replace('placement = "near-to-far"', 'placement = "near"'))
    with pytest.raises(InputError, match=re.escape(str(p)) + ": world.placement"):
        load_scene(p)
    p.write_text(text.replace('reference_placement = "jud2014"', 'reference_placement = "paper"'))
    with pytest.raises(InputError, match="world.reference_placement"):
        load_scene(p)


def test_a_protocol_of_bands_draws_each_prefix_in_its_shares(tmp_path):
    """Frame k of a banded placement is drawn in the band furthest below its share, so any first N
    frames follow the protocol; each band's boards land at its distances and elevations; a scene that
    gains another named protocol keeps the config hash of datasets drawn from the old one."""
    import math

    from mirrorlab.render.dataset import _config, _config_hash
    from mirrorlab.scene.realise import realise
    from mirrorlab.scene.scene import load_scene
    from mirrorlab.scene.world import BoardPlacement, PlacementBand

    pl = BoardPlacement(bands=(PlacementBand((200.0, 300.0), (-10.0, 10.0), 2.0), PlacementBand((500.0, 900.0), (-3.0, 3.0), 1.0)))
    idx = [pl.band_index(k) for k in range(30)]
    for n in range(1, 31):
        assert abs(idx[:n].count(0) - 2 * n / 3) <= 1.0
    sc = load_scene("jud2014-compact")
    rr = realise(sc, deform=False, assembly=False)
    spec = sc.world.board
    for k in range(12):
        f = sc.world.placement.for_frame(k)
        b = sc.world.placement.bands[sc.world.placement.band_index(k)]
        assert f.bands == () and f.distance_mm == b.distance_mm and f.yaw_deg == (b.yaw_deg or sc.world.placement.yaw_deg)
        T = f.draw(spec, f.rng(5, k), rr.T_world_rig)
        c_rig = (np.linalg.inv(rr.T_world_rig) @ np.append(T[:3, :3] @ spec.outline_board().mean(0) + T[:3, 3], 1.0))[:3]
        d = math.hypot(c_rig[0], c_rig[1])
        assert b.distance_mm[0] - 120 < d < b.distance_mm[1] + 120      # the board's centre, give or take its size
    assert sc.world.placement.distance_range_mm() == (200.0, 900.0)
    with pytest.raises(Exception, match="share"):
        PlacementBand((200.0, 300.0), (-1.0, 1.0), 0.0)
    ref = sc.with_reference_placement()
    more = ref.with_placement("jud2014")
    import dataclasses
    fewer = dataclasses.replace(ref, world=dataclasses.replace(ref.world, placements={"jud2014": ref.world.placements["jud2014"]},
                                                               reference_placement=""))
    rr2 = realise(ref, deform=False, assembly=False)
    h = lambda s: _config_hash(_config(s, rr2, 1.0, 1, 0, None, False, False))   # noqa: E731
    assert h(more) == h(fewer)
    assert h(sc) != h(ref)
    # a band's detector noise (the planner's) does not change the images, nor the hash; its distance does
    pl0 = sc.world.placement
    def with_band0(**kw):
        bands = (dataclasses.replace(pl0.bands[0], **kw),) + pl0.bands[1:]
        return dataclasses.replace(sc, world=dataclasses.replace(sc.world, placement=dataclasses.replace(pl0, bands=bands)))
    assert pl0.bands[0].detector_noise_px is not None
    assert h(with_band0(detector_noise_px=None)) == h(with_band0(detector_noise_px=0.5)) == h(sc)
    assert h(with_band0(distance_mm=(210.0, 300.0))) != h(sc)
    with pytest.raises(Exception, match="detector_noise_px"):
        PlacementBand((200.0, 300.0), (-1.0, 1.0), 1.0, detector_noise_px=0.0)
