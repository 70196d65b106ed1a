"""The mirror's rim in an image (mirrorlab.detect.rim) and the nominal geometry centred on it.

Tolerances and where they come from:
* exact points on an ellipse: the linear fit is exact up to rounding, 1e-6 px;
* synthetic disk and ellipse images (box-filtered from an 8 x 8 supersampled indicator, Gaussian
  blur 1.5 px, noise 0.01 against a 0.5 step, a textured inside): the edge points scatter by about
  0.06 px rms over ~700 rays, so the centre's statistical error is ~0.005 px; 0.03 px leaves room
  for the small bias of the box filter and is still far below a half-pixel convention slip (0.5 px);
  the semi-axes to 0.1 px (the blur moves the gradient peak of a curved edge inwards by about
  sigma^2 / (2 R) = 0.01 px), the orientation to 0.01 rad (a 10 % eccentric ellipse);
* the rendered frame (quarter resolution, f/8 thin lens at 1 sample per pixel): the edge points
  scatter by ~1 px rms (defocus sampled once per pixel, the reflected scene's contrast changing
  along the rim) and the centre came out 0.10-0.22 px from the as-built rim's image in the
  quarter-resolution frames looked at while writing it (0.03-0.29 px at full resolution); 0.5 px,
  while the nominal centre is 1.8 and 4.4 px off, so a detector that returned its guess fails.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from mirrorlab.detect.rim import detect_rim, fit_ellipse, fit_ellipse_robust
from mirrorlab.errors import InputError
from mirrorlab.stereo import PanoramaSpec, expand, from_scene
from mirrorlab.stereo.geometry import CENTRED, rim_centre_px, with_image_centres

OZ = "ozawa2023-vertical"


def ellipse_image(W: int, H: int, centre, axes, angle: float, inside: float, outside: float, ss: int = 8) -> np.ndarray:
    """Area-weighted indicator of an ellipse (OpenCV pixel centres at integers), ``ss`` x ``ss`` supersampled."""
    ys, xs = np.mgrid[0:H * ss, 0:W * ss]
    x = (xs + 0.5) / ss - 0.5 - centre[0]
    y = (ys + 0.5) / ss - 0.5 - centre[1]
    c, s = math.cos(angle), math.sin(angle)
    u, v = x * c + y * s, -x * s + y * c
    m = (u / axes[0]) ** 2 + (v / axes[1]) ** 2 <= 1.0
    return np.where(m, inside, outside).astype(np.float32).reshape(H, ss, W, ss).mean(axis=(1, 3))


def synthetic(centre, axes, angle, seed=0):
    import cv2

    rng = np.random.default_rng(seed)
    img = ellipse_image(420, 380, centre, axes, angle, 0.8, 0.3)
    tex = cv2.GaussianBlur(rng.uniform(0.0, 1.0, img.shape).astype(np.float32), (0, 0), 3.0)
    img = np.where(img > 0.999, 0.65 + 0.6 * (tex - 0.5), img)       # textured inside, uniform border outside
    return cv2.GaussianBlur(img, (0, 0), 1.5) + rng.normal(0.0, 0.01, img.shape).astype(np.float32)


def test_fit_exact_points_and_outliers():
    t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    a, b, ang, c = 40.0, 25.0, 0.3, (12.5, -7.25)
    p = np.stack([a * np.cos(t), b * np.sin(t)], -1) @ np.array([[math.cos(ang), math.sin(ang)], [-math.sin(ang), math.cos(ang)]]) + c
    e = fit_ellipse(p)
    assert np.allclose(e.centre, c, atol=1e-6) and np.allclose(e.axes, (a, b), atol=1e-6)
    assert abs(e.angle_rad - ang) < 1e-6 and e.rms_px < 1e-6
    bad = p.copy()
    bad[::10] += 15.0                     # 5 gross outliers
    assert np.hypot(*np.subtract(fit_ellipse(bad).centre, c)) > 0.1
    er, keep = fit_ellipse_robust(bad)
    assert np.allclose(er.centre, c, atol=1e-6) and keep.sum() == 45
    with pytest.raises(InputError, match="at least 5"):
        fit_ellipse(p[:4])
    with pytest.raises(InputError, match="line"):
        fit_ellipse(np.stack([t, 2 * t + 1], -1))
    u = np.linspace(-1.5, 1.5, 20)
    with pytest.raises(InputError, match="not lie on an ellipse"):
        fit_ellipse(np.stack([np.cosh(u), np.sinh(u)], -1))   # a hyperbola


@pytest.mark.parametrize("centre,axes,angle,guess", [((200.3, 180.7), (120.0, 120.0), 0.0, (205.0, 178.0)),
                                                     ((210.6, 175.2), (130.0, 117.0), 0.4, (206.0, 179.0))])
def test_detects_a_synthetic_rim(centre, axes, angle, guess):
    img = synthetic(centre, axes, angle)
    f = detect_rim(img, guess, (100.0, 150.0))
    assert np.hypot(*np.subtract(f.centre, centre)) < 0.03, f
    assert np.allclose(f.ellipse.axes, axes, atol=0.1), f
    if axes[0] != axes[1]:
        assert abs(f.ellipse.angle_rad - angle) < 0.01
    assert f.n_edges > 600
    # a colour 8-bit image of the same
    rgb = np.repeat(np.clip(img * 255, 0, 255).astype(np.uint8)[..., None], 3, -1)
    assert np.hypot(*np.subtract(detect_rim(rgb, guess, (100.0, 150.0)).centre, centre)) < 0.05


def test_no_rim_is_an_error():
    flat = np.full((300, 300), 0.4, np.float32)
    with pytest.raises(InputError, match="found the rim"):
        detect_rim(flat, (150.0, 150.0), (60.0, 100.0))
    with pytest.raises(InputError, match="search radii"):
        detect_rim(flat, (150.0, 150.0), (100.0, 60.0))


def test_centred_geometry_shifts_the_central_expansion():
    """The closed-form expansion about a moved image centre is the nominal one moved by the same pixels."""
    g = from_scene(OZ, "nominal", scale=0.25)
    cams = list(g.sensors)
    shift = {cams[0]: (1.75, -0.5), cams[1]: (-2.25, 3.0)}
    s0 = {c: g.sensor(c).intrinsics for c in cams}
    gc = with_image_centres(g, {c: (s0[c].cx + dx, s0[c].cy + dy) for c, (dx, dy) in shift.items()})
    assert gc.source == CENTRED
    spec = PanoramaSpec(256, None, (-50.0, 3.0))
    for c in cams:
        s = g.sensor(c)
        centre, _, axis = rim_centre_px(s.surface, s.intrinsics, s.T_mirror_cam, 22.5)
        assert np.allclose(centre, (s0[c].cx, s0[c].cy), atol=1e-6) and np.allclose(axis, centre, atol=1e-6)
        e0, e1 = expand(g, c, spec), expand(gc, c, spec)
        assert e1.method == "central"
        both = e0.valid & e1.valid
        assert both.mean() > 0.5
        assert np.abs(e1.map_x[both] - e0.map_x[both] - shift[c][0]).max() < 1e-3
        assert np.abs(e1.map_y[both] - e0.map_y[both] - shift[c][1]).max() < 1e-3
    with pytest.raises(InputError, match="no image centre"):
        with_image_centres(g, {cams[0]: (0.0, 0.0)})
    with pytest.raises(InputError, match="nominal"):
        with_image_centres(from_scene(OZ, "truth", scale=0.25), shift)


@pytest.mark.render
def test_detects_the_rim_in_a_render(tmp_path):
    """Quarter-resolution render of the Ozawa rig (its default assembly errors): the detected centre
    lands on the as-built rim's image, not on the nominal centre."""
    from mirrorlab.frames import apply_T, invert_T
    from mirrorlab.io.ply import read_ply
    from mirrorlab.render.assets import prepare_assets
    from mirrorlab.render.mitsuba_adapter import Renderer
    from mirrorlab.render.scene_dict import build_scene_dict
    from mirrorlab.scene.realise import realise
    from mirrorlab.scene.scene import load_scene
    from mirrorlab.surfaces.design import DesignSurface

    sc = load_scene(OZ)
    rr = realise(sc, scale=0.25)
    assets = prepare_assets(tmp_path, rr, lambda m: None)
    bodies = {n: read_ply(assets[f"mirror_body.{n}"]) for n in rr.mirrors}
    ren = Renderer(build_scene_dict(rr, assets, sc.render, None, None, bodies=bodies), prefer=sc.render.variant)
    for cam, c in rr.cameras.items():
        m = rr.mirrors[c.mirror]
        R = m.design.profile.outer_radius
        T_nom = invert_T(m.T_world_mirror_nominal) @ c.T_world_cam_nominal
        guess, r_rim, _ = rim_centre_px(DesignSurface.of(m.design), c.intrinsics, T_nom, R)
        fl = c.intrinsics.project(apply_T(invert_T(T_nom), np.array([[m.design.body.flange_radius, 0.0,
                                                                        m.design.body.flange_top_z]])))[0]
        q = 0.5 * (np.hypot(*(fl - guess)) - r_rim)
        true_c, true_r, _ = rim_centre_px(m.surface, c.intrinsics, rr.T_mirror_cam(cam), R)
        img = ren.render(cam, spp=1, seed=3)
        f = detect_rim(img, guess, (r_rim - q, r_rim + q))
        err = np.hypot(*np.subtract(f.centre, true_c))
        assert err < 0.5, (cam, f.centre, true_c)
        assert np.hypot(*np.subtract(guess, true_c)) > 3 * err      # the assembly errors moved the rim; found
        assert abs(math.sqrt(f.ellipse.axes[0] * f.ellipse.axes[1]) - true_r) < 1.0
