"""Ray geometry on the central hyperboloid: the focal property, via the generic surface code."""

import numpy as np

from mirrorlab.design import load_design
from mirrorlab.geometry import closest_distance_to_point, intersect_surface, reflect
from mirrorlab.surfaces import DesignSurface, HeightField


def test_focal_property_of_the_central_hyperboloid():
    d = load_design("vstone-vs-c450mr")
    p = d.profile
    s = DesignSurface.of(d)
    f_in = np.array([0.0, 0.0, p.b - p.c])   # inner focus, behind the vertex
    f_out = np.array([0.0, 0.0, p.b + p.c])  # outer focus: the camera's pinhole
    g = np.random.default_rng(1)
    n = 5000
    el = g.uniform(-0.6, 1.2, n)
    az = g.uniform(-np.pi, np.pi, n)
    dist = g.uniform(300.0, 10000.0, n)
    world = f_in + dist[:, None] * np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
    d_in = (f_in - world) / dist[:, None]
    hit = intersect_surface(s, world, d_in)
    r = np.hypot(hit.point[:, 0], hit.point[:, 1])
    front = np.sum(d_in * hit.normal, -1) < 0  # arriving on the reflective side, not through the body
    on_mirror = hit.converged & (r <= p.outer_radius) & front
    assert on_mirror.sum() > 1000
    out = reflect(d_in, hit.normal)
    miss = closest_distance_to_point(hit.point[on_mirror], out[on_mirror], f_out)
    assert miss.max() < 1e-9, miss.max()  # the requirement: through the other focus to 1e-9 mm
    # and the reflected ray really heads for the camera side (+z), not away from it
    assert np.all(out[on_mirror, 2] > 0)


def test_intersection_converges_on_a_deformed_surface():
    d = load_design("jud2014-top")
    base = DesignSurface.of(d)
    R, P = np.meshgrid(np.linspace(4, 35, 64), 2 * np.pi * np.arange(128) / 128, indexing="ij")
    hf = HeightField(0.2 * np.sin(3 * P) * (R / 35) ** 2, 4, 35, base)
    g = np.random.default_rng(2)
    target = np.stack([g.uniform(-24, 24, 2000), g.uniform(-24, 24, 2000)], -1)
    target = target[np.hypot(*target.T) > 5]
    pin = np.array([0.0, 0.0, d.viewpoint_z])
    aim = np.concatenate([target, np.zeros((len(target), 1))], -1) - pin
    hit = intersect_surface(hf, np.broadcast_to(pin, aim.shape), aim)
    assert hit.converged.all()
    assert np.abs(hit.residual).max() < 1e-11
    np.testing.assert_allclose(hit.point[:, 2], hf.sag_xy(hit.point[:, 0], hit.point[:, 1]), atol=1e-11)
