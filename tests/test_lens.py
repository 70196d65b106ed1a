"""Thin lens: scene fields and their errors, the blur predictor against optics and against renders,
and the corner truth's independence of the lens."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.frames import apply_T, invert_T, make_T
from mirrorlab.geometry.camera import PinholeCamera
from mirrorlab.geometry.lens import ThinLens, blur, pencil
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.surfaces.polynomial import EvenPolynomial

ROOT = Path(__file__).resolve().parents[1]


def _scene_with_lens(name: str, f_number, focus, **world):
    sc = load_scene(name)
    cams = tuple(dataclasses.replace(c, f_number=f_number, focus_distance_mm=focus) for c in sc.rig.cameras)
    sc = dataclasses.replace(sc, rig=dataclasses.replace(sc.rig, cameras=cams))
    return dataclasses.replace(sc, world=dataclasses.replace(sc.world, **world)) if world else sc


@pytest.mark.parametrize("line, field", [
    ("f_number = 0.1", "rig.cameras[0].f_number"),
    ("f_number = -2.0", "rig.cameras[0].f_number"),
    ("f_number = 2.0\nfocus_distance_mm = 3.0", "rig.cameras[0].focus_distance_mm"),   # inside the focal length
    ("focus_distance_mm = 120.0", "rig.cameras[0].focus_distance_mm"),                 # a focus without an aperture
])
def test_bad_lens_fields_name_file_and_field(tmp_path, line, field):
    text = (ROOT / "scenes" / "jud2014-compact.toml").read_text()
    text = re.sub(r"\nf_number = [^\n]*", "", text, count=1).replace("\npixel_um = 2.2\n", f"\npixel_um = 2.2\n{line}\n", 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    with pytest.raises(InputError) as e:
        load_scene(p)
    assert str(p) in str(e.value) and field in str(e.value)


def test_default_focus_is_the_minimax_of_the_band():
    """No focus_distance_mm: the lens focuses where the worst blur over the stereo band is smallest;
    nudging the focus either way must make the worst blur larger."""
    from mirrorlab.geometry.lens import band_points
    from mirrorlab.scene.realise import band_distances_mm, focus_choice

    sc = load_scene("jud2014-compact")
    rr = realise(sc, deform=False, assembly=False)
    cam = rr.cameras["bottom"]
    assert cam.lens is not None and cam.lens.f_number == sc.rig.camera("bottom").f_number
    fc = focus_choice(sc, "bottom")
    assert cam.lens.focus_distance_mm == pytest.approx(fc.focus_distance_mm, abs=0.05)   # rounded to 0.1 mm
    lo, hi = fc.in_focus_range_mm
    assert lo < fc.focus_distance_mm < hi     # between the nearest and farthest virtual image of the band
    m = rr.mirrors[cam.mirror]
    T = rr.T_mirror_cam("bottom")
    up = invert_T(m.T_world_mirror)[:3, :3] @ rr.T_world_rig[:3, 2]
    X = band_points(m.surface, T, m.r_stereo, band_distances_mm(sc),
                    elevation_rad=tuple(np.radians(sc.stereo.panorama_elevation_deg)), up_mirror=up)
    p = pencil(m.surface, cam.intrinsics, T, X, m.r_stereo, cam.lens)
    worst = lambda s: float(np.nanmax(blur(p, cam.intrinsics, s).diameter_px))   # noqa: E731
    assert worst(fc.focus_distance_mm) == pytest.approx(fc.worst_blur_px, rel=1e-9)
    for ds in (-2.0, 2.0):
        assert worst(fc.focus_distance_mm + ds) > fc.worst_blur_px


def test_in_focus_distance_of_a_convex_sphere_is_the_paraxial_virtual_image():
    """A convex spherical mirror of radius R images a point at distance u in front of its vertex at
    1 / (1/u + 2/R) behind it (paraxial mirror equation); a camera at d on the axis must focus at
    d plus that.  The sphere is an even polynomial fitted to the sphere (error < 1e-9 mm near the
    axis), the aperture small (0.3 mm at 100 mm: paraxial to about (0.3/30)^2 = 1e-4)."""
    R = 30.0
    r = np.linspace(0.0, 6.0, 200)
    surf = EvenPolynomial.fit(r, np.sqrt(R * R - r * r) - R, 8, 6.0)
    d = 100.0
    K = PinholeCamera(2000, 2000, 4000.0, 4000.0, 999.5, 999.5)
    T_mirror_cam = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, d])     # on the axis, looking at the vertex
    lens = ThinLens(6.0, 10.0, 120.0)
    for u in (300.0, 1000.0, 5000.0):
        x = np.array([[0.05, 0.0, u]])          # just off the axis (the start search needs an azimuth)
        p = pencil(surf, K, T_mirror_cam, x, (0.0, 6.0), lens, n_rim=16)
        assert p.valid.all()
        expect = d + 1.0 / (1.0 / u + 2.0 / R)
        assert p.in_focus_mm()[0] == pytest.approx(expect, rel=1e-3)
        # at that focus the spot is (nearly) a point; elsewhere the thin-lens blur f * A |1/s - 1/s_f|
        assert blur(p, K, expect).diameter_px[0] < 0.05
        s_f = 150.0
        want = K.fx * 2 * lens.aperture_radius_mm * abs(1.0 / expect - 1.0 / s_f)
        assert blur(p, K, s_f).diameter_px[0] == pytest.approx(want, rel=2e-3)


@pytest.mark.slow
def test_predicted_blur_matches_rendered_led_spots(tmp_path):
    """Render the two LEDs (bright, 1 mm: their pinhole image is a fraction of a pixel) through a
    wide, badly focused lens and compare the light's covariance with the predictor's.  Tolerance:
    10 % of the spot's rms radius, for the spot's change across its own extent, the mesh and the
    1024 stratified samples (measured: 1-3 %)."""
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.dataset import RenderSession
    from mirrorlab.render.truth import led_truth

    sc = _scene_with_lens("jud2014-compact", 2.0, 60.0, boards=False)
    leds = tuple(dataclasses.replace(led, intensity=1e5, radius_mm=1.0) for led in sc.world.leds)
    sc = dataclasses.replace(sc, world=dataclasses.replace(sc.world, leds=leds))
    rr = realise(sc, scale=0.5, deform=False, assembly=False)
    sess = RenderSession(rr, prepare_assets(tmp_path, rr, lambda m: None), 0, boards=False)
    cam = rr.cameras["bottom"]
    m = rr.mirrors[cam.mirror]
    n = 0
    for led in led_truth(rr, sess.renderer, "bottom"):
        if led["px_stereo"] is None:
            continue
        px = np.array(led["px_stereo"])
        x0, y0 = (int(round(v)) - 32 for v in px)
        img = sess.renderer.render("bottom", spp=1024, crop=(x0, y0, 64, 64))[..., 0].astype(float)
        bg = np.median(np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]]))
        w = np.clip(img - bg, 0.0, None)
        w[w < 1e-3 * w.max()] = 0.0
        yy, xx = np.mgrid[0:64, 0:64]
        xx, yy = xx + x0, yy + y0
        mx, my = (w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()
        cxy = (w * (xx - mx) * (yy - my)).sum() / w.sum()
        C = np.array([[(w * (xx - mx) ** 2).sum() / w.sum(), cxy], [cxy, (w * (yy - my) ** 2).sum() / w.sum()]])
        X = apply_T(invert_T(m.T_world_mirror), np.array([led["position_world"]]))
        pred = blur(pencil(m.surface, cam.intrinsics, rr.T_mirror_cam("bottom"), X, m.r_stereo, cam.lens, n_rim=24),
                    cam.intrinsics, cam.lens.focus_distance_mm)
        P = pred.cov_px2[0]
        assert np.trace(P) > 40.0     # a spot of ~25 px: the comparison means something
        assert np.sqrt(np.trace(C)) == pytest.approx(np.sqrt(np.trace(P)), rel=0.10)
        # the spot's orientation: its principal variances agree as well
        assert np.sort(np.linalg.eigvalsh(C)) == pytest.approx(np.sort(np.linalg.eigvalsh(P)), rel=0.2)
        # the chief ray is the truth: the spot's centroid stays on the truth pixel (a symmetric pupil)
        assert np.hypot(mx - px[0], my - px[1]) < 0.1 * np.sqrt(np.trace(P))
        n += 1
    assert n >= 1


@pytest.mark.slow
def test_corner_truth_does_not_depend_on_the_lens(tmp_path):
    """The ground truth is the chief-ray (pupil-centre) projection: the same seed gives the same
    corners with a pinhole and with a thin lens, while the images differ (the lens blurs)."""
    from mirrorlab import dataset
    from mirrorlab.render.dataset import render_dataset

    out = {}
    for tag, (N, focus) in {"pinhole": (None, None), "lens": (2.0, 100.0)}.items():
        sc = _scene_with_lens("jud2014-compact", N, focus)
        render_dataset(sc, tmp_path / tag, pairs=1, scale=0.2, progress=False, maps=False)
        out[tag] = dataset.open(tmp_path / tag)
    a, b = out["pinhole"], out["lens"]
    n = 0
    for (_, va), (_, vb) in zip(a.views(), b.views()):
        ta, tb = a.truth(va), b.truth(vb)
        assert np.array_equal(ta.corners_px, tb.corners_px, equal_nan=True)
        assert np.isfinite(ta.corners_px).any()
        assert va.sha256 != vb.sha256
        n += 1
    assert n == 2
    assert "lens" in b.manifest.rig["cameras"]["bottom"] and "lens" not in a.manifest.rig["cameras"]["bottom"]
