"""Calibration uncertainty against a Monte Carlo of re-solves on a small synthetic problem, and the planner.

The truth is a rig whose mirrors the model represents exactly (the test problem of test_calibrate), so
the only error is the corner noise: the predicted sigmas must match the spread of re-solves with new
noise, measured the way ``mirrorlab score`` measures it (heights after the rigid gauge, triangulation
after one rigid alignment)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from mirrorlab.calibrate.problem import Layout, PosePrior
from mirrorlab.calibrate.solver import SolveOptions, solve
from mirrorlab.calibrate.synthetic import boards_around, synthetic_observations
from mirrorlab.calibrate.uncertainty import (parameter_covariance, reprojection_uncertainty, rig_centre_axis,
                                             surface_uncertainty, triangulation_uncertainty)
from mirrorlab.frames import invert_T
from mirrorlab.geometry.align import kabsch
from mirrorlab.scene.realise import realise
from mirrorlab.scene.scene import load_scene
from mirrorlab.score.score import align_gauge, surface_errors, triangulate_corners

from test_calibrate import _problem

SIGMA = 0.2   # px per coordinate


@pytest.fixture(scope="module")
def rigs():
    sc = load_scene("jud2014-compact")
    return realise(sc), realise(sc, deform=False, assembly=False)


def test_predicted_sigmas_match_a_monte_carlo_of_resolves(rigs):
    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=10)
    prior = PosePrior(truth.T_ref_mirror, truth.T_ref_cam, 0.0042, 0.14)   # centred on the truth: no pull
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    cov = parameter_covariance(truth, Tb, obs, lay, 0.0, prior, sigma_px=SIGMA)
    bands = {m: truth.r_ranges[m] for m in range(2)}
    su = surface_uncertainty(truth, cov, bands)
    c, _ax = rig_centre_axis(truth)
    Tt = boards_around(6, board, np.random.default_rng(77), height_mm=0.0)
    Tt[:, :3, 3] += c
    obs_t = synthetic_observations(truth, Tt, board)
    X_all = (np.einsum("nij,kj->nki", Tt[:, :3, :3], board) + Tt[:, None, :3, 3]).reshape(-1, 3)
    key = obs_t.frame * len(board) + obs_t.corner
    both = np.intersect1d(key[obs_t.camera == 0], key[obs_t.camera == 1])
    assert both.size > 100
    tu = triangulation_uncertainty(truth, cov, X_all[both], sigma_px=SIGMA)
    T_true_ref = {m: invert_T(truth.T_ref_mirror[m]) for m in range(2)}
    samples = {m: np.meshgrid(np.linspace(*bands[m], 24), 2 * np.pi * np.arange(96) / 96, indexing="ij") for m in range(2)}
    g = np.random.default_rng(5)
    H, TR, SIG = [], [], []
    for _ in range(16):
        o = replace(obs, px=obs.px + g.normal(0, SIGMA, obs.px.shape))
        r = solve(truth, Tb, o, lay, SolveOptions(outlier_rounds=0, huber_px=100.0), prior=prior)
        st = r.state
        SIG.append(parameter_covariance(st, r.T_ref_board, o, lay, 0.0, prior).sigma_px)
        G = align_gauge(st, T_true_ref, truth.surfaces, samples)
        se = surface_errors(st, T_true_ref, truth.surfaces, G, bands, n_r=20, n_phi=72)
        H.append([(se[m]["rms_um"], se[m]["piston_um"], se[m]["shape_rms_um"], se[m]["normal_rms_mrad"]) for m in range(2)])
        keys, X = triangulate_corners(st, obs_t, obs_t.px + g.normal(0, SIGMA, obs_t.px.shape))
        assert np.array_equal(keys, both)
        Xt = X_all[both]
        Ta, _ = kabsch(X, Xt)
        TR.append(np.sqrt(np.mean(np.sum((X @ Ta[:3, :3].T + Ta[:3, 3] - Xt) ** 2, 1))))
    H = np.array(H)
    rms = lambda a: np.sqrt(np.mean(np.square(a), axis=0))   # noqa: E731
    # the residual-based noise estimate (degrees-of-freedom corrected): 2 N = 1400 coordinates -> ~2 % scatter
    assert abs(np.mean(SIG) / SIGMA - 1) < 0.03
    # measured (16 re-solves) over predicted (noise part: the prior is centred on the truth).  Measured when
    # written: height 1.04, piston 0.91, shape 1.04, normals 1.04, triangulation 1.00.  Bounds: a RMS over
    # maps of ~2000 correlated samples scatters by ~10 % over 16 runs; the piston is one number per run
    # (chi with 16 degrees of freedom: 18 % sd), so it gets wider bounds
    for m in range(2):
        p = su[m]["noise"]
        assert 0.8 < rms(H[:, m, 0]) / p["height_rms_um"] < 1.25
        assert 0.55 < rms(H[:, m, 1]) / p["piston_sigma_um"] < 1.5
        assert 0.8 < rms(H[:, m, 2]) / p["shape_rms_um"] < 1.25
        assert 0.8 < rms(H[:, m, 3]) / p["normal_rms_mrad"] < 1.25
    assert 0.8 < rms(np.array(TR)) / tu.rms_mm["noise"] < 1.25
    # the test board fit: the calibration's error through each board's own pose plus the new noise
    rp = reprojection_uncertainty(truth, cov, Tt, obs_t, board.mean(0), sigma_px=SIGMA)
    assert rp.rms_px["noise"] > rp.pixel_noise_rms_px > 0.9 * SIGMA * np.sqrt(2) * np.sqrt(1 - 6 / 70)


def test_a_prior_only_adds_information(rigs):
    """The covariance with a pose prior is never larger than without (in any direction)."""
    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=6)
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    c0 = parameter_covariance(truth, Tb, obs, lay, sigma_px=SIGMA)
    c1 = parameter_covariance(truth, Tb, obs, lay, prior=PosePrior(truth.T_ref_mirror, truth.T_ref_cam, 0.004, 0.1),
                              sigma_px=SIGMA)
    assert c0.prior is None and c1.prior is not None
    assert np.linalg.eigvalsh(c0.noise - c1.noise).min() > -1e-12 * np.abs(c0.noise).max()


def test_planner_predicts_in_seconds_and_says_what_the_protocol_gives():
    from mirrorlab.calibrate.plan import PlanSettings, plan_calibration

    r = plan_calibration("jud2014-compact", PlanSettings(boards=8, test_boards=6, model="hyperbola:1", prior="bayes"))
    assert r.seconds < 30
    d = r.to_dict()
    assert d["schema"] == "mirrorlab.plan/1" and d["detector_noise_px"] == pytest.approx(0.062)
    h = r.headline()
    assert d["headline"] == h.to_dict() and d["headline"]["top.height_rms_predicted_um"] == h.mirrors["top"].height_rms_um
    assert 0 < h.test_reprojection_rms_predicted_px < 1.0 and h.triangulation_rms_predicted_mm > 0
    assert all(h.mirrors[n].piston_sigma_um <= h.mirrors[n].height_rms_um * 1.0001 for n in ("top", "bottom"))
    # more boards of the same protocol never predict a worse calibration
    r2 = plan_calibration("jud2014-compact", PlanSettings(boards=24, test_boards=6, model="hyperbola:1", prior="bayes"))
    for n in ("top", "bottom"):
        assert r2.headline().mirrors[n].height_rms_um < h.mirrors[n].height_rms_um
    dr = r.prediction["depth_against_range"]
    assert [row["range_mm"] for row in dr] == sorted(row["range_mm"] for row in dr)
    s = [row["total"]["depth_sigma_mm"] for row in dr if "total" in row]
    assert len(s) >= 4 and s[-1] > s[0]    # depth gets worse with range


def test_bayes_weighted_prior_gives_the_posterior_covariance(rigs):
    """With the prior's solver sigma at tolerance / noise (as calibrate weights it) and the as-built spread
    equal to the tolerance, noise + prior parts add up to sigma^2 A^-1: the Bayesian posterior; weighting
    it as if the corners had 1 px of noise (the old rule) is far from it."""
    from mirrorlab.calibrate.dataset import rig_pose_prior_sigma
    from mirrorlab.calibrate.problem import _prior_rows, evaluate

    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=6)
    tol = load_scene("jud2014-compact").assembly.tolerance
    noise = 0.062
    ps, pb = rig_pose_prior_sigma(tol), rig_pose_prior_sigma(tol, noise)
    assert pb == pytest.approx((ps[0] / noise, ps[1] / noise))
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    prior = PosePrior(truth.T_ref_mirror, truth.T_ref_cam, *pb)
    cov = parameter_covariance(truth, Tb, obs, lay, 0.0, prior, sigma_px=noise, prior_spread=noise)
    # the posterior, written out: (J_o^T J_o / s^2 + J_p^T J_p / s^2 ...) in tolerance units, boards marginalised
    ev = evaluate(truth, Tb, obs, lay)
    Jo = ev.J.toarray()[np.repeat(ev.valid, 2)]
    _r, Jp = _prior_rows(truth, PosePrior(truth.T_ref_mirror, truth.T_ref_cam, *ps), {(b.kind, b.index): b for b in lay.blocks}, lay.n)
    post = np.linalg.inv(Jo.T @ Jo / noise ** 2 + Jp.T @ Jp)[:lay.n_shared, :lay.n_shared]
    total = cov.noise + cov.prior
    assert np.allclose(total, post, rtol=1e-6, atol=1e-9 * np.abs(post).max())
    old = parameter_covariance(truth, Tb, obs, lay, 0.0, PosePrior(truth.T_ref_mirror, truth.T_ref_cam, *ps), sigma_px=noise)
    d = np.sqrt(np.diag(post))
    assert np.max(np.abs(np.sqrt(np.diag(old.noise + old.prior)) / d - 1)) > 0.3


def test_covariance_file_round_trip(rigs, tmp_path):
    """save/load keep every part, the noise's source included."""
    from mirrorlab.calibrate.uncertainty import ParameterCovariance

    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=5)
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    c = parameter_covariance(truth, Tb, obs, lay, prior=PosePrior(truth.T_ref_mirror, truth.T_ref_cam, 0.004, 0.1),
                             sigma_px=SIGMA)
    c.save(tmp_path / "c.npz")
    d = ParameterCovariance.load(tmp_path / "c.npz")
    assert d.sigma_source == c.sigma_source == "given" and d.names == c.names and d.blocks == c.blocks
    assert np.array_equal(d.noise, c.noise) and np.array_equal(d.prior, c.prior) and d.n_eff == c.n_eff


def test_rendered_validation_ratios_and_rows_from_score_documents():
    """The rendered check's arithmetic on rows whose ratios are known: a piston counts by its size, a seed
    without a figure is left out of that figure (and counted), a failed seed out of all."""
    from mirrorlab.reports.uncertainty_rendered import rendered_ratios, seed_row

    def score(test, tri, piston, sigma):
        return {"model": "hyperbola:1", "test_reprojection_rms_px": test, "test_reprojection_rms_predicted_px": 0.2,
                "triangulation_rms_mm": tri, "triangulation_rms_predicted_mm": 2.0,
                "mirrors": {"upper": {"piston_um": piston, "piston_predicted_um": sigma, "height_rms_um": abs(piston),
                                      "height_rms_predicted_um": sigma, "shape_rms_um": 1.0, "shape_rms_predicted_um": 2.0,
                                      "normal_rms_mrad": None, "normal_rms_predicted_mrad": 0.5}}}

    rows = [seed_row(score(0.2, 2.0, -30.0, 10.0), 1, {"converged": True, "train_reprojection_rms_px": 0.19}),
            seed_row(score(0.4, 6.0, 10.0, 10.0), 2), {"seed": 3, "failed": "calibration: iteration limit"}]
    assert rows[0]["train_px"] == 0.19 and rows[1]["mirrors"]["upper"]["piston_um"] == 10.0
    r = rendered_ratios(rows)
    assert r["test reprojection (px)"]["ratio_rms"] == pytest.approx(np.sqrt((1 + 4) / 2))
    assert r["triangulation (mm)"]["ratios"] == pytest.approx([1.0, 3.0])
    assert r["upper: piston (um)"]["ratios"] == pytest.approx([3.0, 1.0])          # |-30| / 10
    assert r["upper: shape rms (um)"]["bias"] == 0.0                                 # over-predicted: no bias
    assert r["triangulation (mm)"]["bias"] == pytest.approx(np.sqrt((4 + 36) / 2 - 4))
    assert r["upper: normals (mrad)"] == {"n": 0, "missing": 2}


def test_a_noise_per_board_enters_as_the_sandwich_of_an_unweighted_solve(rigs):
    """A constant per-observation noise is the scalar one; noisier boards add their share, exactly
    A^-1 J^T diag(s^2) J A^-1 (the solve weights every corner alike); and the planner takes a band's
    measured noise for the boards drawn in it."""
    from mirrorlab.calibrate.plan import PlanSettings, band_noise, plan_calibration
    from mirrorlab.calibrate.problem import evaluate

    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=6)
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    one = parameter_covariance(truth, Tb, obs, lay, 0.0, None, sigma_px=0.1)
    same = parameter_covariance(truth, Tb, obs, lay, 0.0, None, obs_sigma_px=np.full(obs.n, 0.1))
    # (1e-6: the two products round differently through an ill-conditioned normal matrix)
    assert np.allclose(same.noise, one.noise, rtol=1e-6, atol=1e-9 * np.abs(one.noise).max()) and same.sigma_px == pytest.approx(0.1)
    s = np.where(obs.frame < 3, 0.3, 0.1)
    het = parameter_covariance(truth, Tb, obs, lay, 0.0, None, obs_sigma_px=s)
    ev = evaluate(truth, Tb, obs, lay)
    keep = np.repeat(ev.valid, 2)
    J = ev.J.toarray()[keep]
    Ai = np.linalg.inv(J.T @ J)[:, :lay.n_shared]
    want = Ai.T @ (J.T * np.repeat(s ** 2, 2)[keep]) @ J @ Ai
    assert np.allclose(het.noise, want, rtol=1e-6, atol=1e-9 * np.abs(want).max())
    assert np.all(np.diag(het.noise) > np.diag(one.noise))
    with pytest.raises(ValueError, match="observations"):
        parameter_covariance(truth, Tb, obs, lay, 0.0, None, obs_sigma_px=s[:-1])

    sc = load_scene("jud2014-compact")            # near-to-far: a measured noise per band
    pl = sc.world.placement
    f = band_noise(pl, 9, 0.062)
    assert f is not None and [f[k] for k in range(3)] == [pl.bands[pl.band_index(k)].detector_noise_px for k in range(3)]
    assert band_noise(sc.with_placement("jud2014").world.placement, 9, 0.062) is None
    p = plan_calibration("jud2014-compact", PlanSettings(boards=6, test_boards=3, model="hyperbola:1"))
    q = plan_calibration("jud2014-compact", PlanSettings(boards=6, test_boards=3, model="hyperbola:1", noise_px=0.062))
    assert p.prediction["detector_noise"]["per_band"] and not q.prediction["detector_noise"]["per_band"]
    assert p.prediction["test_reprojection"]["noise"]["rms_px"] > q.prediction["test_reprojection"]["noise"]["rms_px"]


def test_assembly_prior_covariance_is_the_spread_of_drawn_rigs(rigs):
    """The prior's residual over rigs drawn from the assembly model: a second mirror's tilt relative to the
    first is the difference of two independent tilts (variance 2 tol^2), and a full covariance enters
    the prior part exactly as its diagonal does when it is diagonal."""
    from mirrorlab.calibrate.dataset import rig_pose_prior_sigma
    from mirrorlab.calibrate.setup import start_state
    from mirrorlab.calibrate.uncertainty import assembly_prior_covariance

    rt, _rn = rigs
    tol = rt.scene.assembly.tolerance
    ps = rig_pose_prior_sigma(tol)
    nominal = start_state(rt.model(nominal=True))
    prior = PosePrior(nominal.T_ref_mirror, nominal.T_ref_cam, *ps)
    S = assembly_prior_covariance(rt, nominal, prior, n=400)
    R = 6 * (len(nominal.T_ref_mirror) - 1 + len(nominal.T_ref_cam))
    assert S.shape == (R, R) and np.allclose(S, S.T) and np.all(np.linalg.eigvalsh(S) > -1e-12)
    # rows 0, 1: the second mirror's tilt about x and y (rad / sigma_rad); 400 draws: 7 % standard error
    want = 2 * tol.mirror_tilt ** 2 / ps[0] ** 2
    assert S[0, 0] == pytest.approx(want, rel=0.25) and S[1, 1] == pytest.approx(want, rel=0.25)

    _nominal, _hyp, truth, Tb, obs, board = _problem(rigs, "hyperbola:1", n_boards=6)
    lay = Layout.build(truth, obs.n_frames, board_centre=board.mean(0))
    pr = PosePrior(truth.T_ref_mirror, truth.T_ref_cam, *ps)
    s = np.sqrt(np.diag(S))
    a = parameter_covariance(truth, Tb, obs, lay, 0.0, pr, sigma_px=0.1, prior_spread=s)
    b = parameter_covariance(truth, Tb, obs, lay, 0.0, pr, sigma_px=0.1, prior_spread=np.diag(s ** 2))
    assert np.allclose(a.prior, b.prior, rtol=1e-9, atol=1e-12 * np.abs(a.prior).max())
    c = parameter_covariance(truth, Tb, obs, lay, 0.0, pr, sigma_px=0.1, prior_spread=S)
    assert not np.allclose(c.prior, a.prior)          # the correlations count
    with pytest.raises(ValueError, match="rows"):
        parameter_covariance(truth, Tb, obs, lay, 0.0, pr, sigma_px=0.1, prior_spread=S[:-1, :-1])
