"""LEDs: sub-pixel centroids of coloured blobs, reflections and ambiguity, triangulation through the truth,
bearing and radial errors, the spiral."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mirrorlab.detect.leds import detect_led
from mirrorlab.localise.leds import bearing_and_radial_error, spiral_positions, triangulate
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise


def _spot(shape, centre, sigma, colour, peak=1.0):
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    g = peak * np.exp(-((xx - centre[0]) ** 2 + (yy - centre[1]) ** 2) / (2 * sigma ** 2))
    return g[..., None] * np.asarray(colour, float)[None, None, :]


def test_the_centroid_of_a_coloured_spot_is_sub_pixel_and_reflections_are_rejected():
    """A Gaussian spot (sigma 1.5 px) on a grey textured background: centroid within 0.05 px of its centre (the
    threshold's truncation of a symmetric spot leaves no bias; the background's grey is not the LED's colour);
    a dim second spot of the same colour (a reflection) is rejected and counted; two of similar brightness are
    ambiguous; no LED: a reason."""
    rng = np.random.default_rng(1)
    bg = np.repeat(rng.uniform(0.2, 0.6, (120, 160))[..., None], 3, axis=2)
    red = (1.0, 0.05, 0.05)
    for c in ((40.3, 60.7), (101.55, 30.2), (80.0, 90.45)):
        img = bg + _spot(bg.shape[:2], c, 1.5, red, 3.0)
        d = detect_led(img, red)
        assert d.found and np.hypot(*(d.px - c)) < 0.05, (c, d)
    img = bg + _spot(bg.shape[:2], (40.3, 60.7), 1.5, red, 3.0) + _spot(bg.shape[:2], (120.0, 20.0), 1.2, red, 0.9)
    d = detect_led(img, red)
    assert d.found and d.others == 1 and np.hypot(*(d.px - (40.3, 60.7))) < 0.05
    img = bg + _spot(bg.shape[:2], (40.3, 60.7), 1.5, red, 3.0) + _spot(bg.shape[:2], (120.0, 20.0), 1.5, red, 2.8)
    assert detect_led(img, red).reason.startswith("2 blobs")
    assert detect_led(bg, red).reason == "no pixel of the LED's colour"
    # a green LED is not found as the red one
    assert not detect_led(bg + _spot(bg.shape[:2], (50, 50), 1.5, (0.05, 1.0, 0.05), 3.0), red).found


def test_leds_triangulated_through_the_truth_land_within_the_pixel_noise():
    """Spiral positions projected exactly through the compact rig's as-built truth and triangulated back: within
    1e-6 mm; with 0.05 px of pixel noise (a centroid's), the bearing error's sd and the radial error follow the
    noise (bearing about 0.05 px / 13.7 px/deg at the horizon, well under 0.005 rad)."""
    from mirrorlab.frames import apply_T, invert_T
    from mirrorlab.geometry.projection import project_points

    sc = load_scene("jud2014-compact")
    rr = realise(sc, deform=False, assembly=True)
    model = rr.model()
    X = spiral_positions(60, r_min_mm=400.0, r_max_mm=1600.0, height_mm=175.0)   # at the rig's height: the band
    px = {}
    for name, c in rr.cameras.items():
        m = rr.mirrors[c.mirror]
        T_mw = invert_T(m.T_world_mirror)
        p, refl = project_points(m.surface, c.intrinsics, T_mw @ c.T_world_cam, apply_T(T_mw, X), m.r_stereo)
        px[name] = p
    ok = np.all(np.isfinite(px["top"]), 1) & np.all(np.isfinite(px["bottom"]), 1)
    assert ok.mean() > 0.9
    Xm, gap = triangulate(model, {k: v[ok] for k, v in px.items()}, cameras=("bottom", "top"))
    assert np.nanmax(np.linalg.norm(Xm - X[ok], axis=1)) < 1e-6 and np.nanmax(gap) < 1e-6
    rng = np.random.default_rng(0)
    noisy = {k: v[ok] + rng.normal(0, 0.05, v[ok].shape) for k, v in px.items()}
    Xn, _ = triangulate(model, noisy, cameras=("bottom", "top"))
    eb, er = bearing_and_radial_error(X[ok], Xn, rr.T_world_rig)
    assert np.std(eb) < 0.005 and np.percentile(np.abs(eb), 90) < 0.01
    assert np.all(np.isfinite(er))


def test_spiral_and_error_conventions():
    X = spiral_positions(5, 200.0, 1600.0, turns=1.0, height_mm=170.0)
    assert np.hypot(X[0, 0], X[0, 1]) == pytest.approx(200.0) and np.hypot(X[-1, 0], X[-1, 1]) == pytest.approx(1600.0)
    T = np.eye(4)
    T[2, 3] = 175.0
    a = np.array([[1000.0, 0.0, 100.0]])
    b = np.array([[1010.0 * math.cos(0.01), 1010.0 * math.sin(0.01), 180.0]])
    eb, er = bearing_and_radial_error(a, b, T)
    assert eb[0] == pytest.approx(0.01) and er[0] == pytest.approx(1.0)
