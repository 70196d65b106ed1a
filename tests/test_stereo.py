"""Panoramic expansion, vertical-disparity matching and distance.

Tolerances and where they come from:
* closed-form geometry (Ozawa's formula, the central expansion against the reflection solve, the
  disparity/distance round trip) is exact: 1e-6 relative / 1e-3 px (float32 maps hold ~2e-4 px
  at 4000 px);
* the model expansion of a point at the cylinder radius is exact up to the bilinear reading of
  the float32 map between pixel centres: 0.05 px (map curvature over one panorama pixel);
* SGBM on a synthetic pair with a known shift: median within 0.1 px (1/16 px sub-pixel steps);
* the small rendered experiment (quarter resolution, 1024 px wide panorama, f_v 163 px): one
  pixel of disparity is 2.5 % at 1 m and 5 % at 2 m; the median over the target recovers the
  distance to <= 3 %.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.frames import apply_T, invert_T
from mirrorlab.geometry.projection import project_points
from mirrorlab.stereo import PanoramaSpec, expand, from_scene
from mirrorlab.stereo.depth import (MatcherSettings, distance_from_disparity, disparity_from_distance, match_vertical,
                                    triangulate_disparity)
from mirrorlab.stereo.panorama import central_reflection_points, ozawa_image_point

OZ = "ozawa2023-vertical"


@pytest.fixture(scope="module")
def nominal():
    return from_scene(OZ, "nominal", scale=0.25)


@pytest.fixture(scope="module")
def truth():
    return from_scene(OZ, "truth", scale=0.25)


def test_spec_round_trip_and_bad_input():
    s = PanoramaSpec(720, None, (-40.0, 10.0))
    assert s.height == round(720 / (2 * math.pi) * (math.tan(math.radians(10)) - math.tan(math.radians(-40))))
    d = s.directions()
    uv = s.pixel_of(d)
    v, u = np.mgrid[0:s.height, 0:s.width]
    assert np.max(np.abs(uv[..., 0] - u)) < 1e-9 and np.max(np.abs(uv[..., 1] - v)) < 1e-9
    assert PanoramaSpec.from_dict(s.to_dict()) == s
    with pytest.raises(InputError, match="elevation"):
        PanoramaSpec(512, None, (10.0, -5.0))
    with pytest.raises(InputError, match="width"):
        PanoramaSpec(4)


def test_closed_form_matches_ozawa_formula():
    """The closed-form reflection point, imaged by a pinhole at the outer focus, is Ozawa's equation
    (their image x axis is flipped against a camera whose x is the mirror's x)."""
    a, b, f = 29.0, 40.0, 5000.0
    c = math.hypot(a, b)
    rng = np.random.default_rng(3)
    phi = rng.uniform(-math.pi, math.pi, 200)
    # directions from the inner focus that meet the sheet: v_z / |v| > -b / c (the asymptote)
    v = np.stack([np.cos(phi), np.sin(phi), rng.uniform(-1.2, 1.2, 200)], -1) * rng.uniform(0.5, 3.0, (200, 1))
    P, ok = central_reflection_points(v, a, b)
    assert ok.all()
    # on the hyperboloid, and on the ray from the inner focus
    assert np.allclose((P[:, 2] - b) ** 2 / b**2 - (P[:, 0] ** 2 + P[:, 1] ** 2) / a**2, 1.0, atol=1e-9)
    w = P - [0, 0, b - c]
    assert np.allclose(np.cross(w, v), 0.0, atol=1e-9)
    pc = (P - [0, 0, b + c]) @ np.diag([1.0, -1.0, -1.0])
    u_px, v_px = f * pc[:, 0] / pc[:, 2], f * pc[:, 1] / pc[:, 2]
    xo, yo = ozawa_image_point(v[:, 0], v[:, 1], -v[:, 2], a, b, f)
    assert np.allclose(u_px, -xo, rtol=1e-9, atol=1e-9) and np.allclose(v_px, yo, rtol=1e-9, atol=1e-9)


def test_central_expansion_equals_reflection_solve(nominal):
    spec = PanoramaSpec(256, None, (-50.0, 3.0))
    for cam in nominal.sensors:
        ec = expand(nominal, cam, spec, "central")
        em = expand(nominal, cam, spec, "model", radius_mm=2000.0)
        both = ec.valid & em.valid
        assert both.mean() > 0.95 and (ec.valid != em.valid).mean() < 0.01
        assert np.max(np.abs(ec.map_x - em.map_x)[both]) < 1e-3
        assert np.max(np.abs(ec.map_y - em.map_y)[both]) < 1e-3
        # one mapping for the whole cylinder: no seam at the wrap-around or between quadrants (the step
        # from the last column to the first is the same as between any two neighbouring columns)
        step = np.hypot(np.diff(ec.map_x, axis=1), np.diff(ec.map_y, axis=1))
        wrap = np.hypot(ec.map_x[:, 0] - ec.map_x[:, -1], ec.map_y[:, 0] - ec.map_y[:, -1])
        assert np.allclose(wrap, step.mean(axis=1), rtol=0.02)
        assert (step.max(axis=1) / step.min(axis=1)).max() < 1.02


def _bilinear_bound(map_x: np.ndarray, map_y: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Per panorama point ``uv`` ``(N, 2)``: the bilinear interpolation error bound of the maps,
    ``(|d2/du2| + |d2/dv2|) / 8`` (second differences, largest over the 4 x 4 pixels around the cell),
    both maps together (px)."""
    def curv(m):
        m = m.astype(float)
        c = np.full(m.shape, np.nan)
        c[1:-1, 1:-1] = np.abs(m[1:-1, 2:] - 2 * m[1:-1, 1:-1] + m[1:-1, :-2]) + np.abs(m[2:, 1:-1] - 2 * m[1:-1, 1:-1] + m[:-2, 1:-1])
        return c
    c = np.hypot(curv(map_x), curv(map_y)) / 8.0
    ui, vi = np.floor(uv[:, 0]).astype(int), np.floor(uv[:, 1]).astype(int)
    return np.nanmax(np.stack([c[vi + dv, ui + du] for dv in (-1, 0, 1, 2) for du in (-1, 0, 1, 2)]), axis=0)


def test_model_expansion_lands_where_the_mirror_images_the_point(truth):
    """A world point on the virtual cylinder, imaged through the as-built (deformed, mis-assembled)
    mirror by the reflection solve, is where the model panorama samples the image."""
    import cv2

    spec = PanoramaSpec(512, None, (-50.0, 3.0))
    R = 1500.0
    for cam in truth.sensors:
        s = truth.sensor(cam)
        e = expand(truth, cam, spec, "model", radius_mm=R)
        vp = s.T_rig_pano[:3, 3]
        az = np.radians(np.linspace(-170, 170, 9))
        el_t = np.tan(np.radians(np.linspace(-45, 0, 5)))
        A, T = np.meshgrid(az, el_t)
        X = vp + R * np.stack([np.cos(A), np.sin(A), T], -1).reshape(-1, 3)
        px, _ = project_points(s.surface, s.intrinsics, s.T_mirror_cam, apply_T(invert_T(s.T_rig_mirror), X), s.r_range)
        uv = spec.pixel_of(X - vp).astype(np.float32)
        mx = cv2.remap(e.map_x, uv[None, :, 0], uv[None, :, 1], cv2.INTER_LINEAR)[0]
        my = cv2.remap(e.map_y, uv[None, :, 0], uv[None, :, 1], cv2.INTER_LINEAR)[0]
        ok = np.isfinite(px[:, 0])
        assert ok.sum() >= 40
        err = np.hypot(mx - px[:, 0], my - px[:, 1])[ok]
        # up to the bilinear interpolation of the map between panorama pixels: at most h^2/8 |f''| per
        # axis (h = 1 px), f'' from the map's own second differences around the sample's cell, plus
        # 1e-3 px for float32 maps; a rougher mirror (the deformation) curves the map more
        bound = _bilinear_bound(e.map_x, e.map_y, uv[ok]) + 1e-3
        assert np.all(err <= bound), (err.max(), (err / bound).max())
        assert err.max() < 0.2, err.max()     # and it stays a small fraction of a pixel
        # the stored ray of that pixel passes through the point (exact, at any distance)
        vi, ui = np.rint(uv[ok, 1]).astype(int), np.rint(uv[ok, 0]).astype(int)
        o, d = e.ray_origin[vi, ui], e.ray_direction[vi, ui]
        Xp = vp + R * spec.directions()[vi, ui]
        miss = np.linalg.norm(np.cross(Xp - o, d), axis=1)
        assert miss.max() < 0.05   # mm at 1.5 m (float32 rays)


def test_disparity_distance_round_trip(nominal):
    spec = PanoramaSpec(1024, None, (-50.0, 3.0))
    Y = np.array([500.0, 1000.0, 2500.0, 5000.0, 10000.0])
    B = nominal.baseline_mm
    assert abs(B - 246.0) < 1e-9
    assert np.allclose(distance_from_disparity(disparity_from_distance(Y, spec.f_v, B), spec.f_v, B), Y, rtol=1e-12)
    # geometry: the rows of a point seen from the two viewpoints differ by B f_v / Y; the rays meet there
    up, lo = nominal.upper_lower()
    eu, el = expand(nominal, up, spec, "central"), expand(nominal, lo, spec, "central", extra_top=32)
    vu, vl = nominal.sensor(up).T_rig_pano[:3, 3], nominal.sensor(lo).T_rig_pano[:3, 3]
    az = np.radians(20.0)
    X = np.stack([Y * math.cos(az), Y * math.sin(az), np.full_like(Y, -300.0)], -1)
    pu, pl = spec.pixel_of(X - vu), spec.pixel_of(X - vl)
    d = pu[:, 1] - pl[:, 1]
    assert np.allclose(d, B * spec.f_v / Y, rtol=1e-9)
    assert np.allclose(pu[:, 0], pl[:, 0], atol=1e-9)
    # triangulating through the stored rays at integer pixels of the upper panorama: the point at
    # distance Y on the upper pixel's ray, its (fractional) row in the lower panorama -> disparity
    rows, cols = np.rint(pu[:, 1]).astype(int), np.rint(pu[:, 0]).astype(int)
    disp = np.full((spec.height, spec.width), np.nan)
    for k, (r, c) in enumerate(zip(rows, cols)):
        Xk = vu + Y[k] * np.array([math.cos(spec.azimuth(c)), math.sin(spec.azimuth(c)), spec.tan_elevation(r)])
        disp[r, c] = r - spec.pixel_of(Xk - vl)[1]
    tri = triangulate_disparity(eu, el, disp, rows, cols)
    assert np.allclose(tri["distance"], Y, rtol=1e-5)
    assert np.allclose(distance_from_disparity(disp[rows, cols], spec.f_v, B), Y, rtol=1e-9)


def test_sgbm_recovers_a_known_vertical_shift():
    import cv2

    rng = np.random.default_rng(0)
    H, W, D, shift = 120, 400, 32, 11
    tex = cv2.GaussianBlur((rng.random((H + D, W)) * 255).astype(np.uint8), (3, 3), 0)
    upper = tex[D:]                      # upper row v shows what the lower shows at row v - shift
    lower_ext = np.zeros((H + D, W), np.uint8)
    lower_ext[:H + D - shift] = tex[shift:]   # lower_ext row D + v - shift = tex row D + v
    d = match_vertical(upper, lower_ext, MatcherSettings(num_disparities=D, block_size=5))
    good = np.isfinite(d[10:-10, 10:-10])
    assert good.mean() > 0.9
    assert abs(np.median(d[10:-10, 10:-10][good]) - shift) < 0.1
    with pytest.raises(InputError, match="expected"):
        match_vertical(upper, lower_ext[:-1], MatcherSettings(num_disparities=D))


def test_bad_inputs_rejected(tmp_path, nominal):
    from mirrorlab.io.images import write_png
    from mirrorlab.stereo.run import depth_frame, panorama_file

    spec = PanoramaSpec(256, None, (-50.0, 3.0))
    up, lo = nominal.upper_lower()
    K = nominal.sensor(up).intrinsics
    a = tmp_path / "a.png"
    b = tmp_path / "b.png"
    write_png(a, np.zeros((K.height, K.width), np.uint8))
    write_png(b, np.zeros((K.height + 2, K.width), np.uint8))
    with pytest.raises(InputError, match="differ in size"):
        depth_frame([str(a), str(b)], tmp_path / "o", nominal, spec)
    # the compact rig's geometry on an Ozawa-sized image: refused, naming the rig
    compact = from_scene("jud2014-compact", "nominal", scale=0.25)
    with pytest.raises(InputError, match="wrong rig"):
        panorama_file(a, tmp_path / "p.png", compact, "bottom", spec)
    with pytest.raises(InputError, match="not a central"):
        expand(compact, "bottom", spec, "central")
    with pytest.raises(InputError, match="not in rig"):
        panorama_file(a, tmp_path / "p.png", nominal, "left", spec)
    assert not (tmp_path / "o").exists() and not (tmp_path / "p.png").exists()


def test_calibration_of_the_wrong_rig_rejected(tmp_path):
    from mirrorlab.calibrate.setup import state_from_rig
    from mirrorlab.scene.realise import realise
    from mirrorlab.scene.scene import load_scene
    from mirrorlab.serialize import write_json_atomic
    from mirrorlab.stereo.geometry import from_calibration
    from mirrorlab.surfaces.design import DesignSurface

    rn = realise(load_scene("jud2014-compact"), deform=False, assembly=False)
    st = state_from_rig(rn, surfaces={n: DesignSurface.of(m.design) for n, m in rn.mirrors.items()}, nominal=True)
    p = tmp_path / "compact.calib.json"
    write_json_atomic(p, {"schema": "x", "state": st.to_dict()})
    with pytest.raises(InputError, match="unsupported schema 'x'"):          # not a calibration this mirrorlab writes
        from_calibration(p, "jud2014-compact")
    write_json_atomic(p, {"schema": "mirrorlab.calibration/1", "model": "cad", "converged": True, "state": st.to_dict()})
    with pytest.raises(InputError, match="not of rig 'ozawa2023-vertical'"):
        from_calibration(p, OZ)
    g = from_calibration(p, "jud2014-compact")
    assert g.source == "calibration" and set(g.sensors) == {"top", "bottom"}
    # the calibrated (here: CAD) geometry's baseline is the nominal one
    assert abs(g.baseline_mm - from_scene("jud2014-compact").baseline_mm) < 1e-6
    write_json_atomic(tmp_path / "bad.json", {"schema": "mirrorlab.calibration/1", "reason": "diverged"})
    with pytest.raises(InputError, match="no calibrated model \\(diverged\\)"):
        from_calibration(tmp_path / "bad.json", "jud2014-compact")


@pytest.mark.render
@pytest.mark.slow
def test_small_rendered_distance_experiment(tmp_path):
    """Quarter resolution, 2 distances x 2 repeats: the as-built model measures within 3 %."""
    from mirrorlab.experiments import distance_experiment

    doc = distance_experiment(OZ, tmp_path, distances_m=(1.0, 2.0), repeats=2, scale=0.25,
                              geometries=("nominal", "nominal-centred", "truth"),
                              spec=PanoramaSpec(1024, None, (-50.0, 3.0)), progress=False)
    assert doc.relative_error_pct["truth"]["1"] == doc.to_dict()["results"]["truth"]["1"]["relative_error_pct"]
    doc = doc.to_dict()
    res = doc["results"]
    assert set(res) == {"nominal", "nominal-centred", "truth"}
    # the image centres found in a frame, with the as-built rim's beside them (tests/test_rim.py: 0.5 px)
    g = doc["geometries"]["nominal-centred"]
    assert g["source"] == "nominal-centred" and g["expansion"] == "central"
    assert set(g["image_centre"]) == {"upper", "lower"}
    for cam, c in g["image_centre"].items():
        assert np.hypot(*c["detected_minus_true_px"]) < 0.5, (cam, c)
        assert np.hypot(*c["detected_minus_nominal_px"]) > 1.0, (cam, c)     # the assembly errors moved it
        assert (tmp_path / "examples" / f"centre_frame.{cam}.png").exists()
    assert "Image centres of `nominal-centred`" in (tmp_path / "table.md").read_text()
    # centring removes most of the nominal expansion's error at 1 m (geometry alone: nominal -11.3 %,
    # centred +0.6 %, scripts/ozawa_nominal_sensitivity.py); 3 % as for the truth
    assert res["nominal"]["1"]["relative_error_pct"] > 5.0
    assert res["nominal-centred"]["1"]["relative_error_pct"] < 3.0, res["nominal-centred"]["1"]
    for k in ("1", "2"):
        s = res["truth"][k]
        assert s["n"] == 2, s
        assert s["relative_error_pct"] < 3.0, s
        assert all(abs(r["jitter"]["distance_mm"]) <= 10.0 for r in s["repeats"])
    saved = json.loads((tmp_path / "distance.json").read_text())
    assert saved["results"]["truth"]["1"]["measured_m"] == res["truth"]["1"]["measured_m"]
    table = (tmp_path / "table.md").read_text()
    assert "Ozawa" in table and "| 1.00 | 1.00 |" in table
    assert (tmp_path / "distance.png").stat().st_size > 10_000
    assert (tmp_path / "examples" / "1m" / "depth.truth.png").exists()
    # a frame of the experiment's dataset is read through the dataset (synthesised from its layers) by depth too
    from mirrorlab.stereo.run import default_spec, depth_frame, resolve_geometry

    g = resolve_geometry(None, "truth", near=tmp_path / "dataset" / "frames" / "0000")
    d = depth_frame([str(tmp_path / "dataset" / "frames" / "0000")], tmp_path / "depth", g, default_spec(g, 512))
    assert d.valid_fraction > 0.5 and d.quality is None          # no renderer's depth maps in an experiment's frame


def test_cli_panorama_and_bad_rig(tmp_path):
    """``mirrorlab panorama`` on a plain image with a scene as the rig; the wrong rig is refused
    with exit status 2 and a message naming the image and the option."""
    from click.testing import CliRunner

    from mirrorlab.cli import main
    from mirrorlab.io.images import read_png, write_png

    g = from_scene(OZ, "nominal")
    K = g.sensor("upper").intrinsics
    rng = np.random.default_rng(1)
    img = tmp_path / "upper.png"
    write_png(img, (rng.random((K.height, K.width)) * 255).astype(np.uint8))
    r = CliRunner().invoke(main, ["panorama", str(img), "--rig", OZ, "--camera", "upper", "--out", str(tmp_path / "p.png"),
                                  "--width", "512"])
    assert r.exit_code == 0, r.output
    pano = read_png(tmp_path / "p.png")
    assert pano.shape == (PanoramaSpec(512, None, (-50.0, 3.0)).height, 512)
    assert pano.std() > 10          # the noise image was sampled everywhere (the band lies on the mirror)
    r = CliRunner().invoke(main, ["panorama", str(img), "--rig", "jud2014-compact", "--camera", "bottom",
                                  "--out", str(tmp_path / "q.png")])
    assert r.exit_code == 2 and "wrong rig" in r.output and "upper.png" in r.output and "--rig" in r.output
    assert not (tmp_path / "q.png").exists()


def test_region_refinement_recovers_a_fractional_shift():
    """Direct alignment of a planar region: a sub-pixel shift that SGM quantises to 1/16 px (and
    biases towards integers) is recovered to 0.02 px (measured 0.0007 px); the gain difference is
    estimated to 0.07 (measured 0.015-0.021: the gain is fitted with the offset 8 over a blurred
    texture, bound 3x) and does not disturb the shift."""
    import cv2

    from mirrorlab.stereo.depth import refine_region

    rng = np.random.default_rng(5)
    H, W, D = 150, 300, 32
    base = cv2.GaussianBlur((rng.random((H + D + 8, W)) * 255).astype(np.float32), (0, 0), 1.5)
    for shift in (7.3, 12.55):
        rows = np.arange(H)[:, None] + D + 0.0
        upper = cv2.remap(base, np.tile(np.arange(W, dtype=np.float32), (H, 1)), rows.astype(np.float32) + np.zeros((1, W), np.float32),
                          cv2.INTER_CUBIC)
        lower_rows = np.arange(H + D)[:, None] + shift          # lower_ext row D + v - shift shows base row D + v
        lower = cv2.remap(base, np.tile(np.arange(W, dtype=np.float32), (H + D, 1)),
                          lower_rows.astype(np.float32) + np.zeros((1, W), np.float32), cv2.INTER_CUBIC)
        up8 = np.clip(upper, 0, 255).astype(np.uint8)
        lo8 = np.clip(0.9 * lower + 8, 0, 255).astype(np.uint8)
        d = match_vertical(up8, lo8, MatcherSettings(num_disparities=D, block_size=5))
        mask = np.zeros((H, W), bool)
        mask[40:110, 60:240] = True
        r = refine_region(up8, lo8, D, mask, d, (150.0, 75.0))
        assert r is not None and abs(r["d0_px"] - shift) < 0.02, (shift, r, np.nanmedian(d[mask]))
        assert abs(r["gain"] - 1 / 0.9) < 0.07 and r["d0_se_px"] < 0.01


def test_stereo_band_from_the_geometry(nominal):
    """The nominal Ozawa sensor's top elevation is the rim's, seen from the inner focus:
    atan((b - c - z_rim) / r_rim) with z_rim = b - (b/a) sqrt(r^2 + a^2) (mirror frame, z down in the rig)."""
    from mirrorlab.stereo.geometry import elevation_band, stereo_band

    a, b, r = 29.0, 40.0, 22.5
    c = math.hypot(a, b)
    z_rim = b - b / a * math.sqrt(r * r + a * a)
    top = math.degrees(math.atan2((b - c) - z_rim, r))
    for cam in nominal.sensors:
        lo, hi = elevation_band(nominal, cam)
        assert abs(hi - top) < 0.02 and lo < -80.0
    lo, hi = stereo_band(nominal, margin_deg=0.3)
    assert abs(hi - (top - 0.3)) < 0.02
    # the compact rig: two opposing mirrors overlap in a narrow band around the horizon
    c_lo, c_hi = stereo_band(from_scene("jud2014-compact", "nominal", scale=0.25))
    assert -12.0 < c_lo < -5.0 and 5.0 < c_hi < 12.0


def test_compiled_triangulation_equals_numpy(truth):
    from mirrorlab.stereo import kernels

    if not kernels.available():
        pytest.skip("numba not installed")
    spec = PanoramaSpec(256, None, (-50.0, 3.0))
    up, lo = truth.upper_lower()
    eu, el = expand(truth, up, spec, "model"), expand(truth, lo, spec, "model", extra_top=16)
    rng = np.random.default_rng(2)
    disp = rng.uniform(0.5, 15.0, (spec.height, spec.width))
    disp[rng.random(disp.shape) < 0.1] = np.nan
    ref = triangulate_disparity(eu, el, disp)["distance"]
    fast = kernels.triangulated_distance(eu, el, disp)
    assert np.array_equal(np.isfinite(ref), np.isfinite(fast)) and np.isfinite(fast).mean() > 0.6
    ok = np.isfinite(ref)
    assert np.max(np.abs(fast[ok] - ref[ok]) / ref[ok]) < 1e-9


def test_distance_experiment_refuses_a_calibration_of_another_scale(tmp_path):
    """A CALIB.json made at another scale than the experiment's renders (another --scale) is refused before
    anything is rendered, naming the option, the file and both scales."""
    from mirrorlab.calibrate.calibration import Calibration
    from mirrorlab.errors import InputError
    from mirrorlab.experiments import distance_experiment

    full = from_scene(OZ, "nominal")                         # stands for a full-resolution calibration
    p = Calibration.of_rig(full.model, scale=1.0, scene="ozawa2023-vertical").save(tmp_path / "calib-full.json").path
    with pytest.raises(InputError, match="made at scale 1, the experiment is asked for --scale 0.25") as e:
        distance_experiment(OZ, tmp_path / "out", geometries=("nominal", str(p)), scale=0.25, progress=False)
    assert e.value.field == "data.scale" and "calib-full.json" in str(e.value)
    assert not (tmp_path / "out").exists()
