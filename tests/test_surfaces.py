"""Surface models: derivatives against finite differences, normals, parameter views, serialisation.

Finite differences: central, step h = 1e-5 (mm or rad).  Their truncation error
is h^2/6 * f''' ~ 1e-11 and their rounding error eps * |z| / h ~ 1e-10 for
|z| < 40 mm, so agreement to 1e-7 (first) and 1e-5 (second derivatives, one
more division by h) leaves a wide margin while any wrong term fails by orders
of magnitude.
"""

import numpy as np
import pytest

from mirrorlab.design import load_design
from mirrorlab.surfaces import (DesignSurface, EvenPolynomial, HeightField, InterpolatedHyperbolas, PolyFourier,
                                periodic_weights, surface_from_dict, surface_mesh)

H = 1e-5


def _models():
    jud = load_design("jud2014-top")
    vst = load_design("vstone-vs-c450mr")
    g = np.random.default_rng(7)
    r = np.linspace(4, 35, 200)
    poly5 = EvenPolynomial.fit(r, jud.profile.z(r), 5, r_scale=35.0)
    pf = PolyFourier.from_polynomial(poly5, 3, 2).with_params(
        np.concatenate([poly5.params, 0.05 * g.standard_normal(12)]))
    hyp = {n: InterpolatedHyperbolas(tuple(30 + g.normal(0, 0.5, n)), tuple(40 + g.normal(0, 0.5, n)), 10.0)
           for n in (1, 2, 4, 8)}
    R, P = np.meshgrid(np.linspace(3.5, 35.5, 48), 2 * np.pi * np.arange(64) / 64, indexing="ij")
    field = 0.1 * np.sin(2 * P + 0.3) * np.cos(R / 7) + 0.02 * g.standard_normal(R.shape)
    hf = HeightField(field, 3.5, 35.5, base=DesignSurface.of(jud))
    hf_pure = HeightField(field, 3.5, 35.5, base=None)
    return {
        "design-jud": DesignSurface.of(jud), "design-vstone": DesignSurface.of(vst),
        **{f"hyperbola:{n}": m for n, m in hyp.items()},
        "poly:5": poly5, "poly:2": EvenPolynomial((0.1, -1.0, 0.2), 30.0),
        "polyfourier:5,3": pf, "heightfield": hf, "heightfield-pure": hf_pure,
    }


MODELS = _models()


def _points(n=400, seed=3):
    g = np.random.default_rng(seed)
    r = g.uniform(5.0, 34.0, n)
    # keep the FD stencil off the rim junction (a curvature jump by design)
    r = np.where(np.abs(r - 8.0) < 0.01, r + 0.05, r)
    return r, g.uniform(-np.pi, np.pi, n)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_polar_derivatives_match_finite_differences(name):
    s = MODELS[name]
    r, phi = _points()
    d = s.derivatives(r, phi, order=2)
    fr = lambda dr: s.derivatives(r + dr, phi, order=1)  # noqa: E731
    fp = lambda dp: s.derivatives(r, phi + dp, order=1)  # noqa: E731
    np.testing.assert_allclose(d.z_r, (fr(H).z - fr(-H).z) / (2 * H), atol=1e-7)
    np.testing.assert_allclose(d.z_phi, (fp(H).z - fp(-H).z) / (2 * H), atol=1e-7)
    np.testing.assert_allclose(d.z_rr, (fr(H).z_r - fr(-H).z_r) / (2 * H), atol=1e-5)
    np.testing.assert_allclose(d.z_rphi, (fp(H).z_r - fp(-H).z_r) / (2 * H), atol=1e-5)
    np.testing.assert_allclose(d.z_phiphi, (fp(H).z_phi - fp(-H).z_phi) / (2 * H), atol=1e-5)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_cartesian_derivatives_and_normals(name):
    s = MODELS[name]
    r, phi = _points(seed=5)
    x, y = r * np.cos(phi), r * np.sin(phi)
    z, zx, zy, zxx, zxy, zyy = s.derivatives_xy(x, y, order=2)
    fx = lambda dx: s.derivatives_xy(x + dx, y, order=1)  # noqa: E731
    fy = lambda dy: s.derivatives_xy(x, y + dy, order=1)  # noqa: E731
    np.testing.assert_allclose(zx, (fx(H)[0] - fx(-H)[0]) / (2 * H), atol=1e-7)
    np.testing.assert_allclose(zy, (fy(H)[0] - fy(-H)[0]) / (2 * H), atol=1e-7)
    np.testing.assert_allclose(zxx, (fx(H)[1] - fx(-H)[1]) / (2 * H), atol=1e-5)
    np.testing.assert_allclose(zxy, (fy(H)[1] - fy(-H)[1]) / (2 * H), atol=1e-5)
    np.testing.assert_allclose(zyy, (fy(H)[2] - fy(-H)[2]) / (2 * H), atol=1e-5)
    n = s.normal(r, phi)
    np.testing.assert_allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-14)
    assert np.all(n[..., 2] > 0)  # reflective side faces +z
    # normal is orthogonal to both surface tangents (from finite differences of points)
    tr = (s.point(r + H, phi) - s.point(r - H, phi)) / (2 * H)
    tp = (s.point(r, phi + H) - s.point(r, phi - H)) / (2 * H)
    assert np.abs(np.sum(n * tr, -1)).max() < 1e-7
    assert np.abs(np.sum(n * tp, -1)).max() < 1e-6
    np.testing.assert_allclose(s.normal_xy(x, y), n, atol=1e-12)
    np.testing.assert_allclose(s.gradient(r, phi)[..., 0], s.derivatives(r, phi).z_r)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_parameter_view_and_serialisation_round_trip(name):
    s = MODELS[name]
    p = s.params
    assert p.shape == (s.n_params,) == (len(s.param_names),)
    s2 = s.with_params(p)
    r, phi = _points(50)
    np.testing.assert_array_equal(s2.sag(r, phi), s.sag(r, phi))
    s3 = surface_from_dict(s.to_dict())
    np.testing.assert_array_equal(s3.sag(r, phi), s.sag(r, phi))
    assert s3.kind == s.kind
    # changing the parameters changes the surface (the view is live, not decorative)
    s4 = s.with_params(p + 1e-3 * (1 + np.abs(p)))
    assert np.abs(s4.sag(r, phi) - s.sag(r, phi)).max() > 1e-6


def test_interpolated_hyperbolas_pass_through_their_samples_and_n1_is_eq1():
    jud = load_design("jud2014-top").profile
    m = MODELS["hyperbola:4"]
    r = np.linspace(10, 35, 30)
    for k in range(4):
        phik = 2 * np.pi * k / 4
        single = InterpolatedHyperbolas((m.a[k],), (m.b[k],), m.r0)
        np.testing.assert_allclose(m.sag(r, phik), single.sag(r, 0.3), atol=1e-12)
    one = InterpolatedHyperbolas.uniform(1, jud.a, jud.b, jud.r0)
    np.testing.assert_allclose(one.sag(r, 1.0), jud.hyperbola_derivs(r)[0], atol=1e-12)
    # weights: partition of unity, cardinal at the samples, periodic
    for n in (1, 2, 3, 4, 8):
        phi = np.linspace(-7, 7, 41)
        np.testing.assert_allclose(periodic_weights(phi, n).sum(-1), 1.0, atol=1e-12)
        np.testing.assert_allclose(periodic_weights(2 * np.pi * np.arange(n) / n, n), np.eye(n), atol=1e-12)
        np.testing.assert_allclose(periodic_weights(phi, n), periodic_weights(phi + 2 * np.pi, n), atol=1e-12)


def test_even_polynomial_is_eq2_and_fits_the_design():
    c = (0.3, -0.02, 1e-4, -2e-7)
    p = EvenPolynomial(c, r_scale=1.0)
    r = np.linspace(0, 30, 7)
    np.testing.assert_allclose(p.sag(r, 0), c[0] * r + c[1] * r**2 + c[2] * r**4 + c[3] * r**6, rtol=1e-13, atol=1e-13)
    # A central hyperboloid is an even function of r: k = 6 fits it to < 0.01 um (measured 0.001 um).
    vst = load_design("vstone-vs-c450mr").profile
    rr = np.linspace(0, 22.5, 400)
    assert np.abs(EvenPolynomial.fit(rr, vst.z(rr), 6, 22.5).sag(rr, 0) - vst.z(rr)).max() < 1e-5
    # The radially offset profile (r0 = 10 mm) is not: the fit error falls with k but stays above
    # a micrometre even at k = 10 (measured 447, 137, 45, 15, 5.3 um for k = 2..10), which is one
    # reason for Jud et al.'s poor polynomial results (Table 1b).
    jud = load_design("jud2014-top").profile
    rr = np.linspace(8, 35, 400)
    errs = [np.abs(EvenPolynomial.fit(rr, jud.z(rr), k, 35.0).sag(rr, 0) - jud.z(rr)).max() for k in (2, 4, 6, 8, 10)]
    assert all(a > b for a, b in zip(errs, errs[1:]))
    assert errs[-1] > 1e-3


def test_heightfield_interpolates_samples_and_smooth_fields():
    hf = MODELS["heightfield-pure"]
    R, P = np.meshgrid(hf.radii, hf.angles, indexing="ij")
    np.testing.assert_allclose(hf.sag(R, P), hf.values, atol=1e-12)
    # a smooth field sampled on the grid is reproduced between samples to O(h^4):
    # here h_r = 0.1 mm, h_phi = 2 pi / 256, |4th derivatives| <= 1e-3 (r) and 16 (phi) in mm
    r0, r1, nr, nphi = 4.0, 36.0, 321, 256
    f = lambda r, p: 0.2 * np.cos(r / 5.0) * np.sin(2 * p + 0.4) + 0.05 * (r / 36.0) ** 2  # noqa: E731
    field = HeightField.sample(f, r0, r1, nr, nphi)
    g = np.random.default_rng(0)
    r, p = g.uniform(r0, r1, 20000), g.uniform(0, 2 * np.pi, 20000)
    err = np.abs(field.sag(r, p) - f(r, p)).max()
    bound = 5 / 384 * (0.1**4 * 0.2 / 5**4 + (2 * np.pi / nphi) ** 4 * 0.2 * 16)
    assert err < 2 * bound, (err, bound)
    # including right at the radial ends (end conditions estimated, not forced flat)
    re = np.array([r0, r0 + 0.05, r1 - 0.05, r1])
    assert np.abs(field.sag(re, 0.7) - f(re, 0.7)).max() < 2 * bound
    # outside the grid the deviation continues linearly (C1): same slope just inside and just outside
    e = field.derivatives(np.array([r0, r1]), 0.7)
    np.testing.assert_allclose(field.sag(np.array([r0 - 3.0, r1 + 2.0]), 0.7), e.z + np.array([-3.0, 2.0]) * e.z_r,
                               atol=1e-12)
    inner = field.derivatives(np.array([r0 + 1e-9, r1 - 1e-9]), 0.7)
    outer = field.derivatives(np.array([r0 - 1e-9, r1 + 1e-9]), 0.7)
    np.testing.assert_allclose(inner.z_r, outer.z_r, atol=1e-7)
    np.testing.assert_allclose(inner.z_phi, outer.z_phi, atol=1e-7)


def test_mesh_has_analytic_normals_and_consistent_winding():
    s = MODELS["heightfield"]
    m = surface_mesh(s, 4.0, 35.0, 24, 64)
    assert m.vertices.shape == (24 * 64, 3) and m.faces.shape == (2 * 23 * 64, 3)
    np.testing.assert_allclose(m.normals, s.normal(m.uv[:, 0], m.uv[:, 1]), atol=0)
    v = m.vertices[m.faces]
    fn = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    vn = m.normals[m.faces].mean(axis=1)
    assert np.all(np.sum(fn * vn, -1) > 0)  # triangles wind with the analytic normals
    c = surface_mesh(MODELS["design-vstone"], 0.0, 22.5, 16, 32)
    assert c.vertices.shape == (1 + 15 * 32, 3)
    np.testing.assert_allclose(c.normals[0], [0, 0, 1], atol=1e-12)
    v = c.vertices[c.faces]
    assert np.all(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])[:, 2] > 0)


def test_periodic_series_equals_the_weights_form():
    from mirrorlab.surfaces.hyperbolas import periodic_series

    g = np.random.default_rng(4)
    phi = g.uniform(-4, 4, 300)
    for n in (1, 2, 3, 4, 5, 8):
        f = g.normal(size=n)
        got = periodic_series(f, phi, 2)
        for deriv in range(3):
            np.testing.assert_allclose(got[deriv], periodic_weights(phi, n, deriv) @ f, atol=1e-12)
