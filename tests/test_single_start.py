"""The single-mirror calibration's start, priors and verdict (calibrate-single).

The synthetic camera is *not* on the start grid: a central hyperbola (a/b = 1.35) with the pinhole at
f = 380 px, its principal point 17 px from the image centre, the camera tilted by 0.3 deg and off the
axis by 0.36 mm, a low-resolution image (640 x 480), and six boards that all sit in one quadrant of
the image (azimuths 15-75 deg: x 370-520 px, y 30-170 px).  The corners are exact plus 0.15 px of
noise per coordinate; the images show the mirror's rim (its edge circle through the pinhole, drawn
4x supersampled) so that the rim finder has something to find.  Before the rim-centred,
same-corner start search, this set ended with f = 512 px and the principal point 90 px from the
truth, "converged" at the noise (measured with the previous start, 2026-12-17)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mirrorlab.calibrate.problem import Observations, ParamPrior, evaluate
from mirrorlab.calibrate.single import _edge_radius_mm, _start_state, calibrate_single
from mirrorlab.calibrate.synthetic import board_grid
from mirrorlab.detect.rim import find_rim
from mirrorlab.frames import rotation_from_rotvec
from mirrorlab.io.images import write_png

W, H = 640, 480
F_TRUE, ECC, D = 380.0, 1.35, 100.0
PP = (W / 2 + 14.0, H / 2 - 9.0)
NOISE = 0.15


def _truth():
    st = _start_state(W, H, F_TRUE, ECC, D, PP[0], PP[1], 1.0)
    s = st.surfaces[0]
    r_edge = _edge_radius_mm(s.a[0], s.b[0], D, 0.9 * H / 2 / F_TRUE)   # the rim at 0.9 of the half-height
    st = _start_state(W, H, F_TRUE, ECC, D, PP[0], PP[1], r_edge)
    T = st.T_ref_cam[0].copy()
    T[:3, :3] = rotation_from_rotvec([0.004, -0.003, 0.0]) @ T[:3, :3]
    T[:3, 3] += [0.3, -0.2, 0.0]
    return replace(st, T_ref_cam=(T,)), r_edge


def _boards(rng, n, board):
    out, c0 = [], board.mean(0)
    for _ in range(n):
        a = rng.uniform(np.radians(15), np.radians(75))
        dist = rng.uniform(350, 700)
        zb = np.array([np.cos(a), np.sin(a), 0.0]) + rng.normal(0, 0.15, 3)
        zb /= np.linalg.norm(zb)
        yb = np.array([0, 0, -1.0])
        yb -= zb * (yb @ zb)
        yb /= np.linalg.norm(yb)
        R = np.stack([np.cross(yb, zb), yb, zb], 1)
        c = np.array([dist * np.cos(a), dist * np.sin(a), 60.0 + rng.uniform(-1, 1) * 0.05 * dist])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, c - R @ c0
        out.append(T)
    return np.array(out)


def _rim_image(st, r_edge):
    import cv2

    s = st.surfaces[0]
    phi = np.linspace(0, 2 * np.pi, 720, endpoint=False)
    z = float(s.sag(np.array([r_edge]), np.array([0.0]))[0])
    P = np.stack([r_edge * np.cos(phi), r_edge * np.sin(phi), np.full_like(phi, z)], 1)
    Tc = np.linalg.inv(st.T_ref_cam[0])
    uv = st.intrinsics[0].project(P @ Tc[:3, :3].T + Tc[:3, 3])
    S = 4
    big = np.full((H * S, W * S), 25, np.uint8)
    cv2.fillPoly(big, [np.round((uv + 0.5) * S - 0.5).astype(np.int32)], 190)
    return cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA), uv


def _paraboloid_truth(p_mm: float = 30.0):
    """The module doc's camera looking at a paraboloid (focal length ``p_mm``): a hyperbola with
    ``a = 3000`` mm and ``b = a^2 / (2 p)``, far beyond the calibration's bounds, i.e. the limit the
    hyperbola model can only run off towards."""
    from mirrorlab.surfaces.hyperbolas import InterpolatedHyperbolas

    st, _ = _truth()
    a = 3000.0
    return replace(st, surfaces=(InterpolatedHyperbolas.uniform(1, a, a * a / (2 * p_mm), 0.0),), r_ranges=((0.0, 60.0),)), 55.0


def make_quadrant_set(d: Path, n_boards: int = 6, seed: int = 5, truth=_truth) -> Path:
    """The set of the module doc in ``d`` (images and a corners file); returns the corners file."""
    st, r_edge = truth()
    board = board_grid(6, 7, 30.0)
    rng = np.random.default_rng(seed)
    T = _boards(rng, 80, board)
    K = len(board)
    fr, co = np.divmod(np.arange(len(T) * K), K)
    ev = evaluate(st, T, Observations(fr, np.zeros_like(fr), co, np.zeros((len(fr), 2)), board,
                                      tuple(map(str, range(len(T))))), None)
    ok = (ev.valid & st.intrinsics[0].in_image(ev.px, 5.0)).reshape(len(T), K)
    whole = np.nonzero(ok.all(1))[0][:n_boards]
    assert len(whole) == n_boards
    px = ev.px.reshape(len(T), K, 2)[whole]
    assert px[..., 0].min() > W / 2 and px[..., 1].max() < H / 2          # one quadrant of the image
    px = px + rng.normal(0, NOISE, px.shape)
    img, _ = _rim_image(st, r_edge)
    names = [f"q{i}.png" for i in range(len(px))]
    for n in names:
        write_png(d / n, img)
    np.savez(d / "corners.npz", image_names=np.array(names), corners_xy=px, board_xy_mm=board[:, :2])
    return d / "corners.npz"


def test_rim_finder_finds_a_drawn_rim_without_a_radius_guess():
    """The rim's image is a near-circle (tilted camera); the fitted centre against the ellipse through the
    drawn edge's vertices, within 0.2 px (the 4x supersampled polygon's vertices are rounded to 1/4 px, and
    the image's edge is blurred by the area downsampling; averaged over 600 rays both are far smaller)."""
    from mirrorlab.detect.rim import fit_ellipse

    st, r_edge = _truth()
    img, uv = _rim_image(st, r_edge)
    fit, why = find_rim(img)
    assert fit is not None, why
    ref = fit_ellipse(uv)
    assert np.hypot(*(np.array(fit.centre) - np.array(ref.centre))) < 0.2
    r_true = np.sqrt(np.prod(ref.axes))
    assert abs(np.sqrt(np.prod(fit.ellipse.axes)) - r_true) < 0.5
    fit, why = find_rim(np.full((H, W), 40, np.uint8))
    assert fit is None and "no rim" in why


def test_quadrant_set_start_finds_the_focal_length_and_centre(tmp_path):
    """The start (rim centre, focal-length candidates from its radius, every candidate scored on the same
    corners, the best few solved in full and the focal length refined) ends near the true f and principal
    point.  The bounds: f within 15 % (with six boards in one quadrant the RMS changes by under 1 % over
    f 300-420 px, measured: f and the mirror's shape trade), the principal point within the prior's sigma
    (measured 9 px; the previous start: 90 px), the RMS at the noise (0.15 px per
    coordinate is 0.21 px per point; 0.25 leaves room for the fit's own misfit) and a plausible verdict."""
    corners = make_quadrant_set(tmp_path)
    r = calibrate_single(tmp_path, (6, 7), 30.0, "hyperbola:1", tmp_path / "c.json", corners=corners)
    doc = json.loads((tmp_path / "c.json").read_text())
    assert r.converged and doc["plausibility"]["plausible"], doc["plausibility"]
    assert doc["rim"] is not None and doc["start_search"]["centre_from"] == "rim"
    f = doc["held_fixed"]["focal_px"]
    assert abs(f / F_TRUE - 1) < 0.15, f
    K = doc["state"]["cameras"][0]["intrinsics"]
    # six boards in one quadrant barely fix the principal point against the camera's tilt: the prior holds it
    # near the rim centre (2.7 px from the truth here) within its sigma (f tan 2 deg, about 12 px)
    assert np.hypot(K["cx"] - PP[0], K["cy"] - PP[1]) < doc["priors"]["sigma_pp_px"], (K["cx"], K["cy"])
    assert r.rms_all_px < 0.25
    # the grid was searched (a skipped candidate says why), the chosen start is recorded, and its full solve
    # ends below its board-only score on the same corners
    cands = doc["start_search"]["candidates"]
    scored = [c for c in cands if "score_px" in c]
    assert len(scored) >= 20 and all("skipped" in c for c in cands if "score_px" not in c)
    chosen = [c for c in cands if c.get("chosen")]
    assert len(chosen) == 1 and chosen[0]["hyperbola1_score_px"] < chosen[0]["score_px"]
    assert doc["priors"]["gaussian"] and doc["priors"]["bounds"] and doc["priors"]["why"]


def test_implausible_result_is_not_converged_and_exits_3(tmp_path):
    """A verdict check that fails (here the RMS limit set below the noise) makes ``converged`` false with
    the problem named, CALIB.json is still written, the command exits 3, and 0 with --accept-unconverged."""
    from mirrorlab.cli import main

    corners = make_quadrant_set(tmp_path, n_boards=4)
    out = tmp_path / "c.json"
    args = ["calibrate-single", str(tmp_path), "--pattern", "6x7", "--square-mm", "30", "--corners", str(corners),
            "--model", "poly:4", "--out", str(out), "--max-rms-px", "0.05"]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 3, res.output
    doc = json.loads(out.read_text())
    assert doc["solver_converged"] and not doc["converged"]
    assert not doc["plausibility"]["plausible"] and not doc["plausibility"]["checks"]["rms_kept_px"]["ok"]
    assert "IMPLAUSIBLE" in res.output and "far above" in res.output
    res = CliRunner().invoke(main, args + ["--accept-unconverged"])
    assert res.exit_code == 0, res.output


def test_param_prior_rows_and_jacobian():
    """Gaussian rows ``(x - mean) / sigma``; bound rows zero inside and ``(x - bound) / scale`` outside; the
    Jacobian columns against central differences of the rows over the layout's increments."""
    from mirrorlab.calibrate.problem import Layout, _param_prior_rows, apply_step

    st, _ = _truth()
    s = st.surfaces[0]
    a = float(s.a[0])
    pri = ParamPrior((("intrinsics", 0, 2, 300.0, 10.0),), (("surface", 0, 0, 0.5 * a, 0.9 * a, 0.01),
                                                            ("surface", 0, 1, 1.0, 1000.0, 0.1)))
    lay = Layout.build(st, 0, intrinsics={0: ("cx", "cy")}, boards=False)
    blocks = {(b.kind, b.index): b for b in lay.blocks}
    r, J = _param_prior_rows(st, pri, blocks, lay.n)
    assert r[0] == pytest.approx((PP[0] - 300.0) / 10.0)
    assert r[1] == pytest.approx((a - 0.9 * a) / 0.01)     # a is above its upper bound
    assert r[2] == 0.0                                       # b inside its bounds: no pull
    h = 1e-6
    for k in range(lay.n):
        d = np.zeros(lay.n)
        d[k] = h
        sp, _ = apply_step(st, np.zeros((0, 4, 4)), lay, d)
        sm, _ = apply_step(st, np.zeros((0, 4, 4)), lay, -d)
        num = (_param_prior_rows(sp, pri, blocks, None)[0] - _param_prior_rows(sm, pri, blocks, None)[0]) / (2 * h)
        np.testing.assert_allclose(J[:, k], num, atol=1e-4)
    assert len(pri.at_bounds(st)) == 1 and pri.at_bounds(st)[0].startswith("surface 0 a0")   # beyond is at it too
    inside = ParamPrior((), (("surface", 0, 0, 0.5 * a, a, 0.01),))
    assert inside.at_bounds(st) and "at its bound" in inside.at_bounds(st)[0]
    assert not ParamPrior((), (("surface", 0, 0, 0.5 * a, 2 * a, 0.01),)).at_bounds(st)


def test_a_model_that_cannot_represent_the_mirror_is_not_reported_converged(tmp_path):
    """The same camera and boards, the mirror a paraboloid (module doc of ``_paraboloid_truth``): hyperbola:1
    runs along its valley towards the paraboloid limit (measured: the iteration limit with a and b still
    growing) and is reported not converged with the verdict saying so, while poly:4, which can represent
    the mirror, converges at the noise (0.21 px per point) and is plausible."""
    corners = make_quadrant_set(tmp_path, truth=_paraboloid_truth)
    r = calibrate_single(tmp_path, (6, 7), 30.0, "hyperbola:1", tmp_path / "h.json", corners=corners)
    doc = json.loads((tmp_path / "h.json").read_text())
    assert not r.converged and not doc["plausibility"]["plausible"]
    assert not (doc["plausibility"]["checks"]["solver_converged"]["ok"]
                and doc["plausibility"]["checks"]["parameters_at_bounds"]["ok"])
    r = calibrate_single(tmp_path, (6, 7), 30.0, "poly:4", tmp_path / "p.json", corners=corners)
    assert r.converged and r.rms_all_px < 0.25
