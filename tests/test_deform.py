"""Manufacturing deformations: reproducibility, requested amplitude and step height, smoothing, files."""

import numpy as np
import pytest

from mirrorlab.deform import (AssemblyErrors, AssemblyTolerance, Deformation, DeformationSpec, GridSpec, PrintSpec,
                              SandingSpec, load_deformation_spec, smoothed_sawtooth)
from mirrorlab.design import load_design
from mirrorlab.errors import DeformationError
from mirrorlab.surfaces import DesignSurface


@pytest.fixture(scope="module")
def jud():
    return load_design("jud2014-bottom")


def _grid(d, n_r=97, n_phi=256):
    p = d.profile
    return np.meshgrid(np.linspace(p.inner_radius, p.outer_radius, n_r), 2 * np.pi * np.arange(n_phi) / n_phi,
                       indexing="ij")


def test_same_seed_same_surface_other_seed_other_surface(jud):
    R, P = _grid(jud)
    a = Deformation(jud, DeformationSpec(seed=7)).deviation(R, P)
    b = Deformation(jud, DeformationSpec(seed=7)).deviation(R, P)
    c = Deformation(jud, DeformationSpec(seed=8)).deviation(R, P)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.05  # mm: a different sanding, not a rounding difference
    # changing one component's settings leaves the other components' random draws alone
    d1 = Deformation(jud, DeformationSpec(seed=7, printing=PrintSpec(layer_height=0.2)))
    np.testing.assert_array_equal(d1.removal(R, P), Deformation(jud, DeformationSpec(seed=7)).removal(R, P))


@pytest.mark.parametrize("amplitude", [0.25, 0.1])
def test_asymmetric_amplitude_is_what_was_asked(jud, amplitude):
    d = Deformation(jud, DeformationSpec(seed=3, sanding=SandingSpec(amplitude=amplitude)))
    # on the reference grid (257 radii x 720 angles) the scaling makes it exact
    p = jud.profile
    R, P = np.meshgrid(np.linspace(p.inner_radius, p.outer_radius, 257), 2 * np.pi * np.arange(720) / 720, indexing="ij")
    rem = d.removal(R, P)
    asym = rem - rem.mean(axis=1, keepdims=True)
    assert np.abs(asym).max() == pytest.approx(amplitude, rel=1e-9)
    # on another grid it is the same field: the peak is within 1 % (finite sampling of the peak)
    R2, P2 = _grid(jud, 191, 1000)
    dz = d.deviation(R2, P2)
    asym2 = dz - dz.mean(axis=1, keepdims=True)
    assert abs(np.abs(asym2).max() - amplitude) < 0.01 * amplitude
    # sanding only removes material
    assert rem.min() >= d.spec.sanding.min_removal - 1e-9


def test_unsanded_print_has_steps_of_the_layer_height(jud):
    h = 0.016
    d = Deformation(jud, DeformationSpec(seed=1, printing=PrintSpec(layer_height=h), sanding=None))
    r = np.linspace(12, 35, 200001)
    z = jud.profile.z(r) + d.steps(r, 0.0)
    # printed heights sit on the layer grid: (z / h + phase) is an integer
    k = z / h + d.layer_phase
    np.testing.assert_allclose(k, np.round(k), atol=1e-9)
    levels = np.unique(np.round(k))
    assert np.all(np.diff(levels) == 1.0)  # consecutive terraces, one layer apart
    jumps = np.abs(np.diff(z))
    np.testing.assert_allclose(jumps[jumps > h / 2], h, atol=1e-12)
    dev = d.steps(r, 0.0)
    assert dev.max() - dev.min() == pytest.approx(h, rel=1e-4)  # peak-to-valley of the staircase


def test_tilted_print_direction_steps_along_that_direction(jud):
    h = 0.2
    u = np.array([0.0, np.sin(0.4), np.cos(0.4)])
    d = Deformation(jud, DeformationSpec(seed=1, printing=PrintSpec(layer_height=h, direction=tuple(u)), sanding=None))
    R, P = _grid(jud, 400, 360)
    s = DesignSurface.of(jud)
    n = s.normal(R, P)
    along_u = d.steps(R, P) * n[..., 2] / (n @ u)  # back from sag change to displacement along u
    w = (s.point(R, P) + along_u[..., None] * u) @ u / h + d.layer_phase
    np.testing.assert_allclose(w, np.round(w), atol=1e-9)  # the printed point lies on a layer boundary
    assert along_u.max() - along_u.min() == pytest.approx(h, rel=1e-2)


@pytest.mark.parametrize("kappa", [0.0, 0.02, 0.1, 0.2, 0.2499, 0.25, 0.3, 0.6])
def test_smoothed_sawtooth_is_the_gaussian_convolution(kappa):
    x = np.linspace(-1.3, 2.1, 301)
    got = smoothed_sawtooth(x, np.full_like(x, kappa))
    if kappa == 0:
        np.testing.assert_allclose(got, x - np.round(x), atol=1e-15)
        return
    # independent closed form: sum over teeth k of E[(Y - k) 1{k - 1/2 <= Y < k + 1/2}], Y ~ N(x, kappa^2)
    from scipy.stats import norm

    ref = np.zeros_like(x)
    for k in range(-12, 14):
        lo, hi = (k - 0.5 - x) / kappa, (k + 0.5 - x) / kappa
        ref += (x - k) * (norm.cdf(hi) - norm.cdf(lo)) + kappa * (norm.pdf(lo) - norm.pdf(hi))
    np.testing.assert_allclose(got, ref, atol=1e-12)


def test_sanding_smoothing_matches_a_convolution_along_the_surface(jud):
    h = 0.2
    sig = 0.12
    spec = DeformationSpec(seed=2, printing=PrintSpec(layer_height=h, phase=0.3),
                           sanding=SandingSpec(smoothing=sig, smoothing_variation=0.0, amplitude=0.0,
                                               radial_variation=0.0))
    d = Deformation(jud, spec)
    p = jud.profile
    r = np.linspace(14, 30, 160001)
    raw = d.steps(r, 0.0, smoothed=False)
    z, dz, _ = p.derivs(r)
    s_arc = np.concatenate([[0], np.cumsum(np.hypot(np.diff(r), np.diff(z)))])  # arc length along the profile
    n_z = 1 / np.sqrt(1 + dz**2)
    disp = raw * n_z  # displacement along z -> along the layer normal u = z: same; keep sag units
    mid = (r > 18) & (r < 26)
    idx = np.nonzero(mid)[0][::400]
    ref = np.array([np.sum(raw * np.exp(-(s_arc - s_arc[i]) ** 2 / (2 * sig**2))) /
                    np.sum(np.exp(-(s_arc - s_arc[i]) ** 2 / (2 * sig**2))) for i in idx])
    got = d.steps(r[idx], 0.0)
    assert disp.shape == raw.shape
    # the local-linear model (constant step period over +-3 sigma) holds to a few % of the layer height
    assert np.abs(got - ref).max() < 0.01 * h  # measured 0.0014 h
    assert np.abs(got).max() < 0.5 * np.abs(raw).max()  # and sanding did round the steps


def test_default_objet_steps_are_sanded_away_and_grid_warnings(jud):
    d = Deformation(jud, DeformationSpec(seed=1))
    r = np.linspace(12, 35, 5001)  # away from the flat vertex ring at r0 = 10 mm
    assert np.abs(d.steps(r, 0.3)).max() < 1e-5  # below 0.01 um: 16 um layers under 0.3 mm sanding
    fdm = Deformation(jud, DeformationSpec(seed=1, printing=PrintSpec(layer_height=0.2), sanding=None,
                                           grid=GridSpec(64, 64)))
    (msg,) = fdm.resolution_warnings()
    assert "misses the analytic deformation" in msg and "grid.n_r" in msg


def test_ground_truth_heightfield_carries_the_deformation(jud, tmp_path):
    from mirrorlab.io.exr import read_heightfield_exr, write_heightfield_exr

    d = Deformation(jud, DeformationSpec(seed=5, grid=GridSpec(192, 512)))
    hf = d.ground_truth()
    R, P = np.meshgrid(hf.radii, hf.angles, indexing="ij")
    np.testing.assert_allclose(hf.deviation_derivatives(R, P).z, d.deviation(R, P), atol=1e-12)
    g = np.random.default_rng(0)
    p = jud.profile
    r, phi = g.uniform(p.inner_radius, p.outer_radius, 5000), g.uniform(0, 2 * np.pi, 5000)
    # between samples the height field follows the analytic deformation (the bicubic interpolation error
    # of this 192 x 512 grid, largest at the flat vertex ring r0 where 16 um terraces survive sanding):
    # measured 0.39 um max and 0.02 um RMS at these points; bounds 3x (1.2 um, 0.1 um)
    err = np.abs(hf.sag(r, phi) - (p.z(r) + d.deviation(r, phi)))
    assert err.max() < 1.2e-3 and np.sqrt(np.mean(err**2)) < 1e-4
    # the grid's own estimate of that error (0.42 um: the largest error at its cell centres on 16 angles)
    # is of the same size: the error at these random points is 0.92 of it; bound 3x
    ie = d.interpolation_error(hf)
    assert err.max() <= 3.0 * ie["max_mm"] and abs(ie["at_r_mm"] - p.r0) < 1.0
    assert d.resolution_warnings(hf) == []
    assert d.resolution_warnings(hf, limit_mm=1e-4)  # and the check does fire when asked for 0.1 um
    f = write_heightfield_exr(tmp_path / "gt.exr", hf, {"seed": "5"})
    back = read_heightfield_exr(f)
    # float32 storage of a +-0.5 mm field: rounding below 1e-7 mm
    assert np.abs(back.values - hf.values).max() < 1e-7
    assert np.abs(back.sag(r, phi) - hf.sag(r, phi)).max() < 1e-7
    d2 = Deformation.from_dict(d.to_dict())
    np.testing.assert_array_equal(d2.deviation(r, phi), d.deviation(r, phi))


def test_spec_files_and_their_errors(tmp_path):
    ok = tmp_path / "s.toml"
    ok.write_text("[printing]\nlayer_height = 0.1\n[sanding]\nenabled = false\n")
    spec = load_deformation_spec(ok, seed=4)
    assert spec.printing.layer_height == 0.1 and spec.sanding is None and spec.seed == 4
    spec = load_deformation_spec(ok, seed=4, **{"printing.layer_height": 0.05, "sanding.amplitude": 0.1})
    assert spec.printing.layer_height == 0.05 and spec.sanding is None
    bad = tmp_path / "bad.toml"
    bad.write_text("[sanding]\namplitude = -0.2\n")
    with pytest.raises(DeformationError) as ei:
        load_deformation_spec(bad, seed=1)
    assert str(ei.value).startswith(f"{bad}: sanding.amplitude: ")
    bad.write_text("[printing]\nlayer_hieght = 0.1\n")
    with pytest.raises(DeformationError) as ei:
        load_deformation_spec(bad, seed=1)
    assert ei.value.field == "printing.layer_hieght" and "unknown field" in str(ei.value)
    for f in ("objet-sanded", "fdm-lightly-sanded"):
        from mirrorlab.design import cad_dir

        load_deformation_spec(cad_dir() / "deformations" / f"{f}.toml", seed=1)
    # the written-out default equals the built-in default but for the sanding values fitted to Jud et al.
    # Table 1 (mirrorlab.reports.jud_fit; the file says so)
    from dataclasses import replace

    fitted = ("amplitude", "radial_variation", "corner_harmonic", "spectral_slope", "radial_modes")
    f = load_deformation_spec(cad_dir() / "deformations" / "objet-sanded.toml", seed=1)
    d = DeformationSpec(seed=1)
    assert replace(f, sanding=replace(f.sanding, **{k: getattr(d.sanding, k) for k in fitted}), coat=d.coat) == d
    assert all(getattr(f.sanding, k) != getattr(d.sanding, k) for k in fitted)
    # and its coat's roughness, chosen so that its boards stay detectable (the file's provenance says why)
    assert f.coat == replace(d.coat, roughness=0.001) and "coat.roughness" in f.provenance


def test_assembly_errors_are_seeded_per_part():
    tol = AssemblyTolerance()
    a = AssemblyErrors.sample(tol, 11, mirrors=["top", "bottom"], cameras=["top", "bottom"])
    b = AssemblyErrors.sample(tol, 11, mirrors=["bottom"], cameras=["bottom", "top"])
    assert a.parts["mirror:bottom"] == b.parts["mirror:bottom"]  # independent of which other parts exist
    assert a.parts["camera:top"] == b.parts["camera:top"]
    c = AssemblyErrors.sample(tol, 12, mirrors=["bottom"])
    assert c.parts["mirror:bottom"] != a.parts["mirror:bottom"]
    T = a.T_nominal_actual("mirror:top")
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(a.T_nominal_actual("camera:nonexistent"), np.eye(4))
    assert AssemblyErrors.from_dict(a.to_dict()) == a
    # the draws have the stated spread: 400 mirrors, sample std of decentre within 15 % of 0.1 mm
    many = AssemblyErrors.sample(tol, 3, mirrors=[f"m{i}" for i in range(400)])
    dx = np.array([pe.translation[0] for pe in many.parts.values()])
    assert abs(dx.std() - tol.mirror_decentre) < 0.15 * tol.mirror_decentre
    with pytest.raises(DeformationError, match="assembly.mirror_tilt"):
        AssemblyTolerance(mirror_tilt=-1.0)


def test_two_mirrors_made_with_one_seed_are_different_prints():
    top, bottom = load_design("jud2014-top"), load_design("jud2014-bottom")
    assert top.profile == bottom.profile  # same shape, different parts
    R, P = _grid(top)
    a = Deformation(top, DeformationSpec(seed=1)).deviation(R, P)
    b = Deformation(bottom, DeformationSpec(seed=1)).deviation(R, P)
    assert np.abs(a - b).max() > 0.05


def test_spec_save_and_load_round_trip(tmp_path):
    spec = DeformationSpec(seed=9, printing=PrintSpec(layer_height=0.1, phase=0.25), sanding=None, grid=GridSpec(64, 128))
    assert load_deformation_spec(spec.save(tmp_path / "s.toml"), seed=9) == spec
    default = DeformationSpec(seed=3)
    assert load_deformation_spec(default.save(tmp_path / "d.toml"), seed=3) == default
