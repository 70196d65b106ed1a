"""The compiled reflection solve (mirrorlab.geometry.kernels) against the numpy one it compiles.

Tolerances and where they come from:
* reflection points 1e-9 mm: both stop Newton after a step shorter than tol * r_hi = 1e-12 * 35 mm
  = 3.5e-11 mm, and they differ only by rounding (operation order; numba's libm against numpy's
  vectorised sin/cos/arctan2/power); measured at most 1.1e-12 mm (poly:6, whose sag cancels
  terms of ~10 mm), so 1e-9 mm leaves 900x;
* normals 1e-12 and pixels 1e-8 px: the same differences through the slope (1/mm scale) and the
  camera (~100 px/mm here): measured 1.4e-14 and ~1e-10 px;
* the converged masks and the iteration counts are equal: a point decides differently only
  within rounding (~1e-13) of an acceptance bound, which the point sets here do not place
  anything at (the nearest is 1e-6 mm from the range's end);
* panorama maps 1e-3 px: float32 maps, one float32 step at 5472 px is 4.9e-4 px;
* the projection Jacobian: pixels 1e-9 px; pose and point derivatives 1e-10 relative (rounding
  through the same formulas: measured <= 1.1e-13); parameter columns 1e-8 relative: exact for the
  linear models and the height field (measured <= 3e-13); for the hyperbolas the kernel is exact
  and numpy takes a central difference (step 1e-6 a: truncation ~h^2, rounding ~1e-16 |z| / 3e-5 mm;
  measured 1.8e-10 relative).
"""

from __future__ import annotations

import numpy as np
import pytest

from mirrorlab.calibrate.models import initial_surface, parse_model
from mirrorlab.frames import invert_T
from mirrorlab.geometry import kernels
from mirrorlab.geometry.projection import project_points, project_points_jacobian, reflection_points, start_index
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.surfaces.design import DesignSurface
from mirrorlab.surfaces.heightfield import HeightField
from mirrorlab.surfaces.hyperbolas import InterpolatedHyperbolas

pytestmark = pytest.mark.skipif(not kernels.available(), reason="numba not installed")


@pytest.fixture(scope="module")
def rigs():
    return {sc: realise(load_scene(sc)) for sc in ("jud2014-compact", "ozawa2023-vertical")}


def _sensor(rigs, scene):
    rr = rigs[scene]
    cam = rr.cameras["bottom" if scene == "jud2014-compact" else "lower"]
    mir = rr.mirrors[cam.mirror]
    return cam, mir, invert_T(mir.T_world_mirror) @ cam.T_world_cam   # the as-built camera: off-axis


def _perturbed(name, mir, sigma, seed=0):
    p = mir.design.profile
    s = initial_surface(parse_model(name), DesignSurface.of(mir.design), mir.r_stereo, hyperbola=(p.a, p.b, p.r0))
    return s.with_params(s.params + np.random.default_rng(seed).normal(0, sigma, s.n_params))


def _surface(rigs, kind):
    """(surface, scene, r_range) of each kind the kernel encodes."""
    cam, mir, _ = _sensor(rigs, "jud2014-compact")
    pr = mir.design.profile
    full = (pr.aperture_radius, pr.outer_radius)      # through the rim polynomial too
    design = DesignSurface.of(mir.design)
    g = np.random.default_rng(5)
    if kind == "design with rim":
        return design, "jud2014-compact", full
    if kind == "design hyperbola through the axis":
        _, mo, _ = _sensor(rigs, "ozawa2023-vertical")
        return DesignSurface.of(mo.design), "ozawa2023-vertical", mo.r_stereo   # r_stereo starts at r = 0
    if kind in ("hyperbola:4", "poly:6"):
        return _perturbed(kind, mir, 1e-3), "jud2014-compact", mir.r_stereo
    if kind == "polyfourier:4,3":
        return _perturbed(kind, mir, 2e-2), "jud2014-compact", mir.r_stereo
    if kind == "heightfield: ground truth":
        return mir.surface, "jud2014-compact", full
    if kind == "heightfield: spline:8,32":
        s = initial_surface(parse_model("spline:8,32"), design, mir.r_stereo)
        return s.with_params(g.normal(0, 0.02, s.n_params)), "jud2014-compact", mir.r_stereo
    if kind == "heightfield on hyperbolas":
        base = InterpolatedHyperbolas((pr.a, pr.a + 0.3, pr.a - 0.2), (pr.b, pr.b - 0.4, pr.b + 0.1), pr.r0)
        return HeightField(g.normal(0, 0.02, (6, 24)), 10.0, 30.0, base), "jud2014-compact", mir.r_stereo
    if kind == "heightfield without base":
        s = HeightField.sample(lambda r, phi: design.sag(r, phi) + 0.05 * np.sin(3 * phi) * (r / 35.0) ** 2,
                               pr.aperture_radius, pr.outer_radius, 64, 96)
        return s, "jud2014-compact", mir.r_stereo
    if kind == "heightfield, wavy: several images":
        # radial ripples make the path length along the azimuth wavy: several stationary points,
        # the global minimum often at an end of the range, so the start rule decides the image
        s = HeightField.sample(lambda r, phi: design.sag(r, phi) + 0.25 * np.sin(2 * np.pi * r / 3.0),
                               pr.aperture_radius, pr.outer_radius, 160, 16)
        return s, "jud2014-compact", mir.r_stereo
    raise KeyError(kind)


KINDS = ["design with rim", "design hyperbola through the axis", "hyperbola:4", "poly:6", "polyfourier:4,3",
         "heightfield: ground truth", "heightfield: spline:8,32", "heightfield on hyperbolas", "heightfield without base",
         "heightfield, wavy: several images"]


def _points(surface, c, r_range, n=160, seed=1):
    """World points (mirror frame) imaged from inside the range, from just inside and just outside
    its ends (the rim), and points with no image in it (all around, behind, on the axis)."""
    g = np.random.default_rng(seed)
    lo, hi = r_range

    def along_reflections(r):
        phi = g.uniform(0, 2 * np.pi, len(r))
        P = surface.point(r, phi)
        d = P - c
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        nrm = surface.normal(r, phi)
        out = d - 2 * np.sum(d * nrm, 1, keepdims=True) * nrm
        return P + g.uniform(200, 2000, (len(r), 1)) * out

    inside = along_reflections(g.uniform(lo + 0.05 * (hi - lo), hi - 0.05 * (hi - lo), n))
    ends = [hi + d for d in (-1e-3, -1e-6, 1e-6, 1e-3, 0.5)] + ([lo + d for d in (-0.5, -1e-3, 1e-6, 1e-3)] if lo > 0 else [])
    rim = along_reflections(np.repeat(ends, 12))
    u = g.normal(size=(n // 2, 3))
    around = 1000 * u / np.linalg.norm(u, axis=1, keepdims=True)
    axis = np.array([[0.0, 0.0, z] for z in (-500.0, -50.0, 300.0, 1500.0)])
    return np.concatenate([inside, rim, around, axis])


def _assert_same(a, b):
    assert np.array_equal(a.converged, b.converged)
    assert a.iterations == b.iterations
    ok = a.converged
    assert np.abs(a.point[ok] - b.point[ok]).max() < 1e-9          # mm
    assert np.abs(a.normal[ok] - b.normal[ok]).max() < 1e-12
    assert np.abs(a.gradient[ok] - b.gradient[ok]).max() < 1e-9


@pytest.mark.parametrize("kind", KINDS)
def test_compiled_reflection_solve_equals_numpy(rigs, kind):
    """Cold (radius search), warm, and warm starts that fail and fall back to the search."""
    s, scene, r_range = _surface(rigs, kind)
    assert kernels.supports(s)
    _, _, T = _sensor(rigs, scene)
    c = T[:3, 3]
    X = _points(s, c, r_range)
    a = reflection_points(s, c, X, r_range)
    b = reflection_points(s, c, X, r_range, compiled=True)
    _assert_same(a, b)
    assert a.converged.sum() >= 150 and (~a.converged).sum() >= 15   # both kinds of point are there
    # a narrower search than the accepted range (as the calibration's cold starts use)
    sr = (r_range[0] + 0.1 * (r_range[1] - r_range[0]), r_range[1])
    _assert_same(reflection_points(s, c, X, r_range, search_range=sr, n_search=40),
                 reflection_points(s, c, X, r_range, search_range=sr, n_search=40, compiled=True))
    # warm starts: near the solution; far outside the range; NaN (the last two fall back to the search)
    g = np.random.default_rng(3)
    st = np.where(a.converged[:, None], a.point[:, :2], 0.5 * (r_range[0] + r_range[1])) + g.normal(0, 0.01, (len(X), 2))
    st[::5] = 3 * r_range[1]
    st[1::7] = np.nan
    with np.errstate(invalid="ignore"):     # the numpy height field casts the NaN start's cell index
        _assert_same(reflection_points(s, c, X, r_range, start_xy=st),
                     reflection_points(s, c, X, r_range, start_xy=st, compiled=True))


@pytest.mark.parametrize("kind", ["hyperbola:4", "poly:6", "heightfield: ground truth"])
def test_compiled_projection_equals_numpy(rigs, kind):
    """project_points(compiled=True): the same pixels, NaN on the same points."""
    s, scene, r_range = _surface(rigs, kind)
    cam, _, T = _sensor(rigs, scene)
    X = _points(s, T[:3, 3], r_range, n=300)
    a, ra = project_points(s, cam.intrinsics, T, X, r_range)
    b, rb = project_points(s, cam.intrinsics, T, X, r_range, compiled=True)
    assert np.array_equal(np.isnan(a), np.isnan(b)) and ra.converged.sum() > 250
    ok = ra.converged
    assert np.abs(a[ok] - b[ok]).max() < 1e-8   # px


def test_start_rule_compiled_equals_numpy():
    """The start pick on path-length profiles made to hit every branch of the rule: interior minima
    (several, equal ones, plateaus), minima only at the ends, monotone, constant, NaN, short."""
    g = np.random.default_rng(0)
    rows = [g.normal(size=96), np.round(g.normal(size=96), 0), np.linspace(0, 1, 96), np.linspace(1, 0, 96),
            np.ones(96), np.r_[3.0, 2.0, 2.0, 2.0, 5.0, 1.0, 1.0, 4.0] * np.ones(1),
            np.cos(np.linspace(0, 6 * np.pi, 96)), np.abs(np.linspace(-1, 1, 96))]
    L = np.full((len(rows), 96), np.nan)
    for i, r in enumerate(rows):
        L[i, :len(r)] = r
    L = np.concatenate([L[:, :96], np.where(g.random((8, 96)) < 0.05, np.nan, g.normal(size=(8, 96)))])
    L[-1, 0] = np.nan
    for n in (96, 8, 3, 2, 1):
        assert np.array_equal(kernels.start_index(L[:, :n]), start_index(L[:, :n])), n


def test_compiled_panorama_expansion_equals_numpy():
    """The model expansion's compiled solve (its default) makes the numpy maps and rays."""
    from mirrorlab.stereo import PanoramaSpec, from_scene
    from mirrorlab.stereo.panorama import model_expansion

    geom = from_scene("ozawa2023-vertical", "truth", scale=0.25)
    spec = PanoramaSpec(256, None, (-50.0, 3.0))
    s = geom.sensor(geom.upper_lower()[1])
    e = [model_expansion(spec, s, compiled=comp) for comp in (False, True)]
    assert np.array_equal(e[0].valid, e[1].valid) and e[0].valid.mean() > 0.8
    v = e[0].valid
    for k in ("map_x", "map_y"):
        assert np.abs(getattr(e[0], k)[v] - getattr(e[1], k)[v]).max() < 1e-3
    assert np.abs(e[0].ray_direction[v] - e[1].ray_direction[v]).max() < 1e-6   # float32 unit vectors


def test_unsupported_surfaces_and_missing_numba_fall_back_to_numpy(rigs, monkeypatch):
    """compiled=True is the numpy result itself (bit for bit) where the kernel does not apply."""
    s, scene, r_range = _surface(rigs, "heightfield: spline:8,32")
    _, _, T = _sensor(rigs, scene)
    X = _points(s, T[:3, 3], r_range, n=40)
    nested = HeightField(np.zeros((4, 8)), 8.0, 35.0, s)             # a height field on a height field

    class Tweaked(DesignSurface):                                       # a subclass may change derivatives
        pass

    tweaked = Tweaked(s.base.profile)
    for surf in (nested, tweaked):
        assert not kernels.supports(surf)
        with pytest.raises(TypeError):
            kernels.encode_surface(surf)
        a = reflection_points(surf, T[:3, 3], X, r_range)
        b = reflection_points(surf, T[:3, 3], X, r_range, compiled=True)
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a[:4], b[:4]))
    monkeypatch.setattr(kernels, "_nb", None)
    assert not kernels.available() and not kernels.supports(s)
    a = reflection_points(s, T[:3, 3], X, r_range)
    b = reflection_points(s, T[:3, 3], X, r_range, compiled=True)
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a[:4], b[:4]))


@pytest.mark.parametrize("kind", ["hyperbola:4", "poly:6", "polyfourier:4,3", "heightfield: spline:8,32",
                                  "heightfield on hyperbolas"])
def test_compiled_projection_jacobian_equals_numpy(rigs, kind):
    """kernels.projection_jacobian (what the solver and the score evaluate) against the numpy Jacobian,
    with lens distortion, cold and warm; the sparse columns of a spline are its 16 coefficients."""
    from dataclasses import replace

    from mirrorlab.calibrate.models import surface_param_derivatives

    s, scene, r_range = _surface(rigs, kind)
    cam, _, T = _sensor(rigs, scene)
    K = replace(cam.intrinsics, dist=(0.01, -0.002, 1e-4, -2e-4, 3e-4))
    X = _points(s, T[:3, 3], r_range, n=200)
    a = project_points_jacobian(s, K, T, X, r_range, param_derivatives=lambda x, y: surface_param_derivatives(s, x, y))
    b = kernels.projection_jacobian(s, K, T, X, r_range)
    ok = a.reflection.converged
    assert np.array_equal(ok, b.reflection.converged) and ok.sum() > 150 and (~ok).sum() > 10
    assert np.all(np.isnan(b.px[~ok])) and np.all(np.isnan(b.d_params[~ok]))
    assert np.abs(a.px[ok] - b.px[ok]).max() < 1e-9
    for name, rel in (("d_point", 1e-10), ("d_centre", 1e-10), ("d_rotation", 1e-10), ("d_params", 1e-8)):
        A, B = getattr(a, name)[ok], getattr(b, name)[ok]
        assert np.abs(A - B).max() <= rel * np.abs(A).max(), name
    sp = kernels.projection_jacobian_sparse(s, K, T, X, r_range, start_xy=a.reflection.point[:, :2])
    assert sp.param_index.shape[1] == (16 if isinstance(s, HeightField) else s.n_params)
    assert sp.coefficient_space == isinstance(s, HeightField)
    assert np.abs(sp.px[ok] - a.px[ok]).max() < 1e-9       # warm-started: the same solution
