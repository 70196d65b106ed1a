"""Calibration: model names, projection round trips and derivatives on every model, recovery of a
known perturbation from noise-free corners, failures as clear errors, and a real single-mirror camera."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.calibrate.models import initial_surface, parse_model, surface_param_derivatives
from mirrorlab.calibrate.problem import Layout, apply_step, evaluate
from mirrorlab.calibrate.run import calibrate_observations, model_state
from mirrorlab.calibrate.setup import state_from_rig
from mirrorlab.calibrate.synthetic import board_grid, boards_around, synthetic_observations
from mirrorlab.errors import InputError
from mirrorlab.frames import apply_T, invert_T
from mirrorlab.geometry.projection import backproject, project_points, project_points_jacobian
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.surfaces.design import DesignSurface

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"
MODELS = ["hyperbola:1", "hyperbola:4", "poly:6", "polyfourier:4,3", "spline:6,16"]


@pytest.fixture(scope="module")
def rigs():
    sc = load_scene("jud2014-compact")
    return realise(sc), realise(sc, deform=False, assembly=False)


def _hyp(rn, names):
    return {m: (rn.mirrors[n].design.profile.a, rn.mirrors[n].design.profile.b, rn.mirrors[n].design.profile.r0)
            for m, n in enumerate(names)}


def _model_surface(name, rt, seed=0):
    cam = rt.cameras["bottom"]
    mir = rt.mirrors[cam.mirror]
    p = mir.design.profile
    s = initial_surface(parse_model(name), DesignSurface.of(mir.design), mir.r_stereo, hyperbola=(p.a, p.b, p.r0))
    g = np.random.default_rng(seed)
    return s.with_params(s.params + g.normal(0, 1e-3, s.n_params)), cam, mir


def _points(mir, n=60, seed=1):
    g = np.random.default_rng(seed)
    az = g.uniform(0, 2 * np.pi, n)
    Xw = np.stack([900 * np.cos(az), 900 * np.sin(az), 175 + g.uniform(-40, 40, n)], -1)
    return apply_T(invert_T(mir.T_world_mirror), Xw)


def test_model_names_parse_and_bad_names_are_clear_errors():
    assert parse_model("hyperbola:4").args == (4,)
    assert parse_model("polyfourier:4,3").name == "polyfourier:4,3"
    assert parse_model(" spline : 8 , 32 ").args == (8, 32)
    for bad in ("hyperbola", "hyperbolas:4", "poly:4,2", "spline:8", "poly:0", "fourier:3"):
        with pytest.raises(InputError) as e:
            parse_model(bad)
        assert "--model" in str(e.value)


@pytest.mark.parametrize("name", MODELS)
def test_projection_round_trip_on_every_model(rigs, name):
    """Forward (reflection point by Newton) then backward (pixel -> reflected ray) hits the point."""
    rt, _ = rigs
    s, cam, mir = _model_surface(name, rt)
    T = invert_T(mir.T_world_mirror) @ cam.T_world_cam  # off-axis: the as-built camera
    X = _points(mir)
    px, refl = project_points(s, cam.intrinsics, T, X, mir.r_stereo)
    ok = refl.converged
    assert ok.sum() > 50
    bp = backproject(s, cam.intrinsics, T, px[ok])
    v = X[ok] - bp.origin
    miss = np.linalg.norm(v - np.sum(v * bp.direction, 1)[:, None] * bp.direction, axis=1)
    assert miss.max() < 1e-6  # mm at ~0.9 m: the reflection solve converges to ~1e-12


@pytest.mark.parametrize("name", MODELS)
def test_pixel_derivatives_with_respect_to_surface_parameters_match_finite_differences(rigs, name):
    rt, _ = rigs
    s, cam, mir = _model_surface(name, rt)
    T = invert_T(mir.T_world_mirror) @ cam.T_world_cam
    X = _points(mir, 30)
    J = project_points_jacobian(s, cam.intrinsics, T, X, mir.r_stereo,
                                param_derivatives=lambda x, y: surface_param_derivatives(s, x, y))
    ok = np.isfinite(J.px[:, 0])
    p = s.params
    worst = 0.0
    for k in range(s.n_params):
        h = 1e-6
        q = p.copy()
        q[k] += h
        a, _ = project_points(s.with_params(q), cam.intrinsics, T, X, mir.r_stereo)
        q[k] -= 2 * h
        b, _ = project_points(s.with_params(q), cam.intrinsics, T, X, mir.r_stereo)
        fd = (a - b) / (2 * h)
        scale = max(1.0, np.abs(fd[ok]).max())
        worst = max(worst, np.abs(fd[ok] - J.d_params[ok, :, k]).max() / scale)
    # central differences with h = 1e-6 carry ~1e-7 of rounding here (measured 4e-7 .. 1e-5 relative)
    assert worst < 1e-4


def _problem(rigs, model="hyperbola:2", n_boards=8, seed=3):
    rt, rn = rigs
    nominal = state_from_rig(rn, surfaces={n: DesignSurface.of(m.design) for n, m in rn.mirrors.items()})
    hyp = _hyp(rn, nominal.mirror_names)
    truth = model_state(state_from_rig(rt, nominal=False), parse_model(model), hyperbolas=hyp,
                        refs={m: DesignSurface.of(rn.mirrors[n].design) for m, n in enumerate(nominal.mirror_names)})
    g = np.random.default_rng(seed)
    truth = replace(truth, surfaces=tuple(s.with_params(s.params * (1 + g.normal(0, 2e-3, s.n_params)))
                                          for s in truth.surfaces))
    board = board_grid(7, 5, 20.0)
    T_ref_world = invert_T(rt.mirrors[nominal.mirror_names[0]].T_world_mirror)
    Tw = boards_around(n_boards, board, g, height_mm=175.0)
    Tb = np.einsum("ij,njk->nik", T_ref_world, Tw)
    obs = synthetic_observations(truth, Tb, board)
    return nominal, hyp, truth, Tb, obs, board


def test_problem_jacobian_matches_finite_differences_for_every_block(rigs):
    nominal, hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:2")
    st = replace(truth, intrinsics=truth.intrinsics)
    lay = Layout.build(st, obs.n_frames, intrinsics={0: ("fx", "cx", "k1"), 1: ("fy", "cy")}, board_centre=board.mean(0))
    Tb2 = Tb.copy()
    Tb2[:, :3, 3] += 1.0   # away from the exact solution
    ev = evaluate(st, Tb2, obs, lay)
    J = ev.J.toarray()
    v = np.repeat(ev.valid, 2)
    kinds = {}
    for b in lay.blocks:
        if b.kind == "board" and b.index > 1:
            continue
        for i in range(b.size):
            k = b.start + i
            h = 1e-6
            d = np.zeros(lay.n)
            d[k] = h
            r1 = evaluate(*apply_step(st, Tb2, lay, d), obs, None).residual
            r2 = evaluate(*apply_step(st, Tb2, lay, -d), obs, None).residual
            fd = (r1 - r2) / (2 * h)
            err = np.abs(fd[v] - J[v, k]).max() / max(1.0, np.abs(fd[v]).max())
            kinds[b.kind] = max(kinds.get(b.kind, 0.0), err)
    assert set(kinds) == {"surface", "mirror_pose", "camera_pose", "intrinsics", "board"}
    assert max(kinds.values()) < 1e-5, kinds


@pytest.mark.parametrize("model", ["hyperbola:1", "hyperbola:4"])
def test_recovers_a_known_perturbation_from_noise_free_corners(rigs, model):
    """Truth: mirrors of the model (perturbed parameters), the as-built rig poses; start: the CAD design.
    (poly:K and hyperbola:2 also fit, but crawl along near-degenerate valleys -- monomials over a narrow
    band; a cos(phi) shape change against a mirror tilt -- and stop at ~1e-3 px within 100 iterations.)"""
    nominal, hyp, truth, Tb, obs, board = _problem(rigs, model, n_boards=10)
    res = calibrate_observations(nominal, obs, (7, 5), model, hyperbolas=hyp)
    assert res.converged, res.reason
    # noise-free data end at the rounding floor, not on a stopping test that rounding noise decides
    assert "rounding floor" in res.reason, res.reason
    if model == "hyperbola:4":   # a weak-roll model: the rolls held, then freed (see solve_model)
        assert [s.stage for s in res.stages] == ["boards", "hyperbola:1", "hyperbola:4 (rolls held)", "hyperbola:4"]
        assert res.result.iterations == sum(s.iterations for s in res.stages[2:])
    r = res.result
    assert r.rms_px < 1e-7 and not r.rejected
    for s_fit, s_true in zip(r.state.surfaces, truth.surfaces):
        assert np.abs(s_fit.params - s_true.params).max() < 1e-5   # mm (a, b of each hyperbola)
    # symmetric mirrors leave rotations about their axes open (the gauge the layout removes by holding
    # camera 0's roll and mirror 1's roll at the start): compare after turning the truth about the axis
    Rz = np.eye(4)
    if model == "hyperbola:1":
        from mirrorlab.frames import rotation_from_rotvec, rotvec_from_rotation

        w = rotvec_from_rotation(r.state.T_ref_cam[0][:3, :3] @ truth.T_ref_cam[0][:3, :3].T)
        Rz[:3, :3] = rotation_from_rotvec(np.array([0.0, 0.0, w[2]]))
    for T_fit, T_true in zip(r.state.T_ref_cam, truth.T_ref_cam):
        T_true = Rz @ T_true
        assert np.abs(T_fit[:3, 3] - T_true[:3, 3]).max() < 1e-5   # mm
        assert np.abs(T_fit[:3, :3] - T_true[:3, :3]).max() < 1e-7
    for T_fit, T_true in zip(r.state.T_ref_mirror, truth.T_ref_mirror):
        T_true = Rz @ T_true
        assert np.abs(T_fit[:3, 3] - T_true[:3, 3]).max() < 1e-5   # mm
        assert np.abs(T_fit[:3, 2] - T_true[:3, 2]).max() < 1e-7   # the axis (the roll about it is the gauge)


@pytest.mark.parametrize("model, freedom", [("hyperbola:1", "gauge"), ("poly:6", "gauge"), ("hyperbola:3", "gauge"),
                                            ("polyfourier:4,3", "gauge"), ("hyperbola:4", "weak"), ("spline:6,16", "free")])
def test_mirror_rolls_are_held_where_the_model_cannot_see_them(rigs, model, freedom):
    """A mirror's rotation about its axis is a gauge where the model's shapes are closed under it
    (symmetric, polyfourier, odd-N hyperbolas), weak for even N (only the Nyquist term sees it):
    the layout holds gauge rolls always and weak ones when asked (mirror 1's w_z, and camera 0's
    w_z for mirror 0, the reference), and says so in its gauge list."""
    from mirrorlab.calibrate.models import roll_freedom

    _rt, rn = rigs
    nominal = state_from_rig(rn, surfaces={n: DesignSurface.of(m.design) for n, m in rn.mirrors.items()})
    st = model_state(nominal, parse_model(model), hyperbolas=_hyp(rn, nominal.mirror_names))
    assert all(roll_freedom(s) == freedom for s in st.surfaces)
    for hold in (False, True):
        lay = Layout.build(st, 2, hold_weak_rolls=hold)
        masks = {(b.kind, b.index): b.mask for b in lay.blocks}
        held = freedom == "gauge" or (hold and freedom == "weak")
        assert (2 not in masks[("mirror_pose", 1)]) == held and (2 not in masks[("camera_pose", 0)]) == held
        assert 2 in masks[("camera_pose", 1)]          # only camera 0 carries the rig's turn about mirror 0
        assert sum("about its axis" in g or "about the axis" in g for g in lay.gauge) == (2 if held else 0)


def test_bad_calibration_inputs_are_clear_errors(rigs):
    nominal, hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=4)
    empty = obs.subset(np.zeros(obs.n, bool))
    with pytest.raises(InputError, match="no corners"):
        calibrate_observations(nominal, empty, (7, 5), "hyperbola:1", hyperbolas=hyp)
    two = obs.subset(obs.frame < 2)
    with pytest.raises(InputError, match="at least 3"):
        calibrate_observations(nominal, two, (7, 5), "hyperbola:1", hyperbolas=hyp)
    px = obs.px.copy()
    px[3] = np.nan
    with pytest.raises(InputError, match="NaN"):
        calibrate_observations(nominal, replace(obs, px=px), (7, 5), "hyperbola:1", hyperbolas=hyp)
    with pytest.raises(InputError, match="unknown model"):
        calibrate_observations(nominal, obs, (7, 5), "ellipse:2", hyperbolas=hyp)


def test_calibrate_cli_names_the_folder_without_a_manifest(tmp_path):
    from click.testing import CliRunner

    from mirrorlab.cli import main

    r = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--model", "hyperbola:1", "--out", str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "no manifest.json" in r.output and str(tmp_path) in r.output
    (tmp_path / "manifest.json").write_text('{"schema": "mirrorlab.dataset/2", "frames": []}')
    r = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--model", "hyperbola:1", "--out", str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "settings: missing field" in r.output   # the reader names the field
    (tmp_path / "manifest.json").write_text('{"schema": "mirrorlab.dataset/2", "frames": [], '
                                            '"settings": {"scale": 1, "spp": 1, "seed": 0}}')
    r = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--model", "hyperbola:1", "--out", str(tmp_path / "c.json")])
    assert r.exit_code == 2 and "no frames" in r.output


@pytest.mark.skipif(not (REAL / "ocamcalib_VMRImage").exists(), reason="needs ../shared/data/real beside the checkout")
def test_real_single_mirror_camera_beats_the_toolbox_reference(tmp_path):
    """OCamCalib VMRImage set with the toolbox's own sub-pixel corners: OCamCalib reached 0.386 px,
    Urban's bundle adjustment 0.347 px (per-point RMS, 420 corners); the bar here is 0.35 px over all corners."""
    from mirrorlab.calibrate.single import calibrate_single

    d = REAL / "ocamcalib_VMRImage"
    r = calibrate_single(d, (6, 7), 30.0, "poly:4", tmp_path / "c.json", corners=d / "corners_ocam_subpixel.npz")
    assert r.ok and r.n_points_all >= r.n_points and r.to_dict()["rms_all_px"] == r.rms_all_px
    doc = r.to_dict()
    assert doc["converged"], doc["reason"]
    assert doc["n_points_all"] == 420 and len(doc["images_used"]) == 10
    assert doc["rms_all_px"] <= 0.35
    assert (tmp_path / "c.residuals.png").stat().st_size > 10000


def test_normal_matrix_sparse_and_dense_paths_agree(monkeypatch):
    """J^T W J by the sparse product (shared columns below SPARSE_NORMAL_DENSITY) and by the dense BLAS path
    (each forced by the threshold) equal numpy's J^T W J to rounding, for a sparse J of low and of high
    shared-column density."""
    import scipy.sparse as sp

    from mirrorlab.calibrate import solver as S

    g = np.random.default_rng(5)
    rows, ns, nb = 600, 400, 60
    for density in (0.02, 0.5):
        Js = sp.random(rows, ns, density=density, random_state=7, format="csr")
        Jb = sp.random(rows, nb, density=0.05, random_state=8, format="csr")
        J = sp.hstack([Js, Jb]).tocsr()
        W = g.uniform(0.1, 1.0, rows)
        want = J.toarray().T @ (J.toarray() * W[:, None])
        for threshold in (0.0, 1.0):          # 0: always dense; 1: always sparse
            monkeypatch.setattr(S, "SPARSE_NORMAL_DENSITY", threshold)
            got = S._normal_matrix(J, W, ns)
            assert got.shape == (ns + nb, ns + nb)
            assert np.allclose(got, want, rtol=1e-12, atol=1e-12 * np.abs(want).max()), (density, threshold)


def test_smoothness_rows_equal_the_dense_second_differences():
    """The cached sparse smoothness matrix is the dense construction it replaced: second differences
    along r, periodic along phi (duplicates summed where n_phi <= 2), and weight / 100 on the diagonal."""
    from mirrorlab.calibrate.models import _regularisation_matrix

    def dense(n_r, n_phi, w):
        P = n_r * n_phi
        idx = np.arange(P).reshape(n_r, n_phi)
        rows = []
        for i in range(1, n_r - 1):
            for j in range(n_phi):
                a = np.zeros(P)
                a[idx[i - 1, j]] += 1
                a[idx[i, j]] -= 2
                a[idx[i + 1, j]] += 1
                rows.append(a)
        for i in range(n_r):
            for j in range(n_phi):
                a = np.zeros(P)
                a[idx[i, j - 1]] += 1
                a[idx[i, j]] -= 2
                a[idx[i, (j + 1) % n_phi]] += 1
                rows.append(a)
        return np.vstack([np.array(rows).reshape(-1, P) * w, np.eye(P) * (w / 100.0)])

    for shape in ((8, 64), (8, 16), (5, 7), (3, 2), (3, 1), (2, 3), (1, 5)):
        A = _regularisation_matrix(shape, 2.0)
        assert np.array_equal(A.toarray(), dense(*shape, 2.0)), shape
    with pytest.raises(ValueError):
        A.data[0] = 0.0                   # shared by every caller: read-only
