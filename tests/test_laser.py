"""The laser-dot experiment's geometry (no rendering): the inner rim's reflection solve against the forward ray cast,
and the rim calibration from a floor target with known noise against the truth."""

from __future__ import annotations

import numpy as np
import pytest

from mirrorlab.frames import apply_T, invert_T
from mirrorlab.geometry.projection import project_points
from mirrorlab.localise.laser import _ring, fit_rim, floor_camera, floor_points, rim_frame
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise


@pytest.fixture(scope="module")
def rig():
    rr = realise(load_scene("jud2014-compact"), scale=1.0)       # deformed, assembled: the as-built rig
    cam = floor_camera(rr.model(), {n: m.design for n, m in rr.mirrors.items()})
    return rr, cam


def _pixels(rr, cam, P):
    c = rr.cameras[cam]
    m = rr.mirrors[c.mirror]
    X = np.column_stack([P[:, 2], P[:, 3], P[:, 4]])
    px, refl = project_points(m.surface, c.intrinsics, rr.T_mirror_cam(cam), apply_T(invert_T(m.T_world_mirror), X),
                              m.r_rim, rim=True)
    return X, px, refl


def test_the_rim_solve_finds_floor_points_across_the_axis_and_the_forward_cast_returns_them(rig):
    rr, cam = rig
    assert cam == "bottom"                          # the bottom camera sees the floor through the top mirror's rim
    m = rr.mirrors[rr.cameras[cam].mirror]
    X, px, refl = _pixels(rr, cam, _ring(np.arange(60.0, 240.0, 20.0), 8, 125.0, rr.T_world_rig[:3, 3], 10.0, 2.0))
    # the default search (along the point's own azimuth) finds none of these: the rim throws its rays across the axis
    from mirrorlab.geometry.projection import reflection_points

    c_m = rr.T_mirror_cam(cam)[:3, 3]
    x_m = apply_T(invert_T(m.T_world_mirror), X)
    assert not reflection_points(m.surface, np.broadcast_to(c_m, x_m.shape), x_m, m.r_rim).converged.any()
    assert refl.converged.mean() > 0.9, refl.converged
    r = np.hypot(refl.point[refl.converged, 0], refl.point[refl.converged, 1])
    assert np.all((r >= m.r_rim[0]) & (r <= m.r_rim[1]))
    phi_p = np.arctan2(refl.point[:, 1], refl.point[:, 0])
    phi_x = np.arctan2(x_m[:, 1], x_m[:, 0])
    assert np.all(np.cos(phi_p - phi_x)[refl.converged] < -0.9)        # the far side of the axis
    # the forward cast through the same surface puts the pixels back on their floor points (the two routes agree to
    # the solve's tolerance: 1e-10 in direction over ~300 mm)
    F = floor_points(m.surface, rr.cameras[cam].intrinsics, rr.T_mirror_cam(cam), m.T_world_mirror, px[refl.converged],
                     2.0, m.r_rim)
    assert np.max(np.linalg.norm(F - X[refl.converged, :2], axis=1)) < 1e-4


def test_the_rim_calibration_from_a_noisy_floor_target_places_held_out_dots_within_the_target(rig):
    rr, cam = rig
    c = rr.cameras[cam]
    m = rr.mirrors[c.mirror]
    ctr = rr.T_world_rig[:3, 3]
    rng = np.random.default_rng(3)
    Xt, pt, _ = _pixels(rr, cam, _ring(np.arange(15.0, 300.0, 30.0), 24, 125.0, ctr, 0.0, 2.0))
    pt = pt + 0.1 * rng.standard_normal(pt.shape)               # the centroid noise of a sharp dot
    Xs, ps, _ = _pixels(rr, cam, _ring(np.arange(0.0, 301.0, 15.0), 6, 125.0, ctr, 15.0, 2.0))
    model = rr.model()
    surf, rec = fit_rim(model, cam, m.design, pt, Xt[:, :2], 2.0)
    # the design's symmetric rim is 10-30 mm off on this printed mirror; the fitted one is not
    assert rec["design_rim_rms_mm"] > 10.0
    T_rc, T_wr = rim_frame(rr.T_mirror_cam(cam), m.T_world_mirror, rec["offset_xy_mm"])
    assert np.hypot(*rec["offset_xy_mm"]) < 0.5          # the truth's mirror frame is the rim's own
    F = floor_points(surf, c.intrinsics, T_rc, T_wr, ps, 2.0, tuple(rec["r_range_mm"]))
    e = np.linalg.norm(F - Xs[:, :2], axis=1)
    seen = np.all(np.isfinite(ps), 1)
    assert np.isfinite(e[seen]).mean() > 0.95
    # held-out dots (between the target rings): measured median 0.41, p90 1.14, max 2.41 mm; the target is 3 mm
    assert np.nanmedian(e) < 1.0 and np.nanmax(e) < 3.0, (np.nanmedian(e), np.nanmax(e))
