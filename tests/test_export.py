"""``mirrorlab export``: each format written, read back with its own reader, and reprojected.

The single camera is exactly central (a hyperbola with the pinhole at its outer focus, no tilt), so
Mei's unified model (omnidir, Kalibr) can represent it exactly: its fit residual is the fit's own
tolerance.  OCamCalib's order-4 Taylor polynomial only approximates it; its residual is whatever
the export reports, and reading the file back must give that same residual (the file holds what
was fitted).  The rig is the compact rig's nominal design, two cameras looking at each other's
mirror: strongly non-central, so its figures are only checked for consistency."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mirrorlab.calibrate.export import (_grid, camera_rays, export_calibration, mei_project, ocam_world2cam,
                                        read_kalibr, read_ocamcalib, read_omnidir)
from mirrorlab.calibrate.single import _start_state
from mirrorlab.geometry.projection import project_points

W, H, F, ECC, D = 800, 600, 520.0, 1.1, 100.0


@pytest.fixture(scope="module")
def central(tmp_path_factory):
    d = tmp_path_factory.mktemp("central")
    st = _start_state(W, H, F, ECC, D, W / 2 - 3.0, H / 2 + 2.0, 45.0)
    (d / "calib.json").write_text(json.dumps({"schema": "mirrorlab.calibration-single/1", "model": "hyperbola:1", "converged": True,
                                               "state": st.to_dict()}))
    return d, st


def _far_points_in_model(rays, T_cam_model, dist=2000.0):
    Ti = np.linalg.inv(np.asarray(T_cam_model))
    X = rays.origin_mm + dist * rays.direction
    return X @ Ti[:3, :3].T + Ti[:3, 3]


def test_omnidir_export_reads_back_with_opencv_and_reprojects(central):
    """cv2.FileStorage reads the YAML; cv2.omnidir.projectPoints of far points on the calibrated rays (2 m,
    in the file's model frame) lands on their pixels within 0.05 px (the model is exact here; the bound is
    the least-squares fit's tolerance and the 2 m point's residual parallax of a ray's origin)."""
    import cv2

    d, st = central
    rep, = export_calibration(d / "calib.json", "omnidir", d / "omni.yaml")
    assert rep.residual["infinity"].rms_px < 0.02 and rep.noncentrality_mm["rms_mm"] < 1e-6
    K, xi, Dd, size, T = read_omnidir(d / "omni.yaml")
    assert size == (W, H) and np.linalg.det(T[:3, :3]) == pytest.approx(-1.0)
    # the viewpoint of a central hyperbola is its inner focus: 2c in front of the pinhole
    b = D / (1 + np.sqrt(1 + ECC ** 2))
    c = np.hypot(ECC * b, b)
    np.testing.assert_allclose(T[:3, 3], [0, 0, 2 * c], atol=1e-6)
    rays, _ = camera_rays(st, 0, _grid(W, H, 20.0))
    X = _far_points_in_model(rays, T)
    p, _ = cv2.omnidir.projectPoints(X.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, xi, Dd)
    e = np.linalg.norm(p.reshape(-1, 2) - rays.px, axis=1)
    assert np.sqrt(np.mean(e ** 2)) < 0.05 and len(e) > 300


def test_kalibr_camchain_holds_the_same_model(central):
    d, st = central
    om, = export_calibration(d / "calib.json", "omnidir", d / "omni.yaml")
    ka, = export_calibration(d / "calib.json", "kalibr", d / "camchain.yaml")
    cam = read_kalibr(d / "camchain.yaml")["cam0"]
    assert cam["camera_model"] == "omni" and cam["distortion_model"] == "radtan" and cam["resolution"] == [W, H]
    xi, fu, fv, pu, pv = cam["intrinsics"]
    rays, _ = camera_rays(st, 0, _grid(W, H, 20.0))
    X = _far_points_in_model(rays, cam["T_cam_model_mm"])
    e = np.linalg.norm(mei_project(X, fu, fv, pu, pv, 0.0, xi, cam["distortion_coeffs"]) - rays.px, axis=1)
    assert np.sqrt(np.mean(e ** 2)) < 0.05
    assert ka.residual["infinity"].rms_px == pytest.approx(om.residual["infinity"].rms_px, rel=1e-6)


def test_ocamcalib_file_reads_back_to_its_reported_residual(central):
    """The calib_results.txt, read by this module's reader of OCamCalib's layout, gives the residual the
    export reported (the same directions through the same numbers: to 1e-6 relative), which for this
    central hyperbola and a degree-4 Taylor polynomial is under 0.5 px; ss[0] < 0 and ss[1] = 0 as
    OCamCalib's model has them."""
    d, st = central
    rep, = export_calibration(d / "calib.json", "ocamcalib", d / "calib_results.txt")
    m = read_ocamcalib(d / "calib_results.txt")
    assert m.ss[0] < 0 and m.ss[1] == 0.0 and (m.height, m.width) == (H, W)
    assert rep.residual["infinity"].rms_px < 0.5
    step = rep.document["sample_step_px"]
    rays, _ = camera_rays(st, 0, _grid(W, H, step))
    Ti = np.linalg.inv(np.asarray(rep.document["T_cam_model"]))
    e = np.linalg.norm(ocam_world2cam(m, rays.direction @ Ti[:3, :3].T) - rays.px, axis=1)
    assert np.sqrt(np.mean(e ** 2)) == pytest.approx(rep.residual["infinity"].rms_px, rel=1e-6)
    # the centre is where the mirror's axis is seen (the principal point for this untilted camera), (row, col)
    assert abs(m.xc_row - (H / 2 + 2.0)) < 0.5 and abs(m.yc_col - (W / 2 - 3.0)) < 0.5


def test_ray_table_is_the_calibrated_model(central):
    """Each pixel's stored ray, extended 500 mm, projects back through the non-central model onto that
    pixel (to 1e-3 px: the reflection solve's tolerance), and pixels off the mirror are not valid."""
    d, st = central
    rep, = export_calibration(d / "calib.json", "rays", d / "rays.npz")
    z = np.load(d / "rays.npz")
    assert z["origin_mm"].shape == (H, W, 3) and z["valid"].shape == (H, W)
    assert 0.2 < z["valid"].mean() < 1.0 and not z["valid"][0, 0]
    v, u = np.nonzero(z["valid"])
    pick = np.random.default_rng(0).choice(len(u), 200, replace=False)
    u, v = u[pick], v[pick]
    X_cam = z["origin_mm"][v, u].astype(float) + 500.0 * z["direction"][v, u].astype(float)
    T_mc = st.T_mirror_cam(0)
    X_m = X_cam @ T_mc[:3, :3].T + T_mc[:3, 3]
    px, _ = project_points(st.surfaces[0], st.intrinsics[0], T_mc, X_m, st.r_ranges[0])
    # float32 storage: origins to ~1e-5 mm, directions to ~1e-7 -> ~1e-4 mm at 500 mm
    np.testing.assert_allclose(px, np.stack([u, v], 1), atol=1e-3)
    assert rep.n_pixels == int(z["valid"].sum())


@pytest.mark.slow
def test_rig_export_writes_every_camera(tmp_path):
    """A two-camera rig: omnidir writes OUT.CAMERA.yaml per camera; the camchain holds cam0 and cam1 with a
    proper T_cn_cnm1 equal to the model frames' relative pose (in metres)."""
    from mirrorlab.scene.realise import realise
    from mirrorlab.scene.scene import load_scene

    rig = realise(load_scene("jud2014-compact"), deform=False, assembly=False).model(nominal=True)
    (tmp_path / "calib.json").write_text(json.dumps({"schema": "mirrorlab.calibration/1", "model": "truth", "converged": True,
                                                         "state": rig.to_dict()}))
    reps = export_calibration(tmp_path / "calib.json", "omnidir", tmp_path / "o.yaml")
    assert [r.camera for r in reps] == list(rig.camera_names)
    for r in reps:
        assert (tmp_path / f"o.{r.camera}.yaml").exists() and np.isfinite(r.residual["infinity"].rms_px)
    export_calibration(tmp_path / "calib.json", "kalibr", tmp_path / "chain.yaml")
    ch = read_kalibr(tmp_path / "chain.yaml")
    T = np.array(ch["cam1"]["T_cn_cnm1"])
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0, abs=1e-9)
    A0 = rig.T_world_cam(0) @ np.array(ch["cam0"]["T_cam_model_mm"])
    A1 = rig.T_world_cam(1) @ np.array(ch["cam1"]["T_cam_model_mm"])
    ref = np.linalg.inv(A1) @ A0
    ref[:3, 3] /= 1000.0
    np.testing.assert_allclose(T, ref, atol=1e-9)
    # end to end: points on cam1's rays, put in cam0's model frame, taken by T_cn_cnm1 into cam1's model
    # frame and projected with cam1's intrinsics land on their pixels within cam1's own fit residual
    c1 = ch["cam1"]
    K1 = rig.intrinsics[1]
    rays, _ = camera_rays(rig, 1, _grid(K1.width, K1.height, 24.0))
    X_cam1 = rays.origin_mm + 2000.0 * rays.direction
    X_world = X_cam1 @ rig.T_world_cam(1)[:3, :3].T + rig.T_world_cam(1)[:3, 3]
    X_m0 = (np.c_[X_world, np.ones(len(X_world))] @ np.linalg.inv(A0).T)[:, :3] / 1000.0    # metres, cam0 model
    X_m1 = X_m0 @ T[:3, :3].T + T[:3, 3]
    xi, fu, fv, pu, pv = c1["intrinsics"]
    e = np.linalg.norm(mei_project(X_m1, fu, fv, pu, pv, 0.0, xi, c1["distortion_coeffs"]) - rays.px, axis=1)
    fit = json.loads((tmp_path / "chain.fit.json").read_text())["cameras"][1]
    assert np.sqrt(np.mean(e ** 2)) < 2 * fit["whole_mirror_region"]["rms_px"] + 1.0
    assert json.loads((tmp_path / "chain.fit.json").read_text())["cameras"][1]["camera"] == rig.camera_names[1]


REAL = __import__("pathlib").Path(__file__).resolve().parents[2] / "shared" / "data" / "real"


@pytest.mark.skipif(not (REAL / "ocamcalib_VMRImage").exists(), reason="needs ../shared/data/real beside the checkout")
def test_ocamcalib_export_agrees_with_ocamcalibs_own_calibration(tmp_path):
    """On VMRImage with the toolbox's corners, the exported calib_results.txt maps the 420 corners to
    directions within 20 mrad rms of OCamCalib's published model, after the best rotation between the two
    frames (measured 7.9 mrad: two calibrations of the same corners differ where board poses absorb it); the
    same comparison with the reference's centre row and column swapped gives about 490 mrad, so the bound
    tells a right reading of the format from a wrong one."""
    from mirrorlab.calibrate.single import calibrate_single
    from mirrorlab.reports.calibration import _export_against_ocamcalib

    d = REAL / "ocamcalib_VMRImage"
    r = calibrate_single(d, (6, 7), 30.0, "hyperbola:1", tmp_path / "c.json", corners=d / "corners_ocam_subpixel.npz")
    assert r.converged, r.reason
    x = _export_against_ocamcalib(d, tmp_path / "c.json", tmp_path / "calib_results.txt")
    assert x.angle_rms_mrad < 20.0 and x.swapped_angle_rms_mrad > 200.0, x


def test_export_of_a_real_style_calibration_uses_the_corners_band_and_the_rim(tmp_path):
    """A calibration with a rim, a tilted camera and its corners (the quadrant set of test_single_start):
    the fit is over the corners' radii inside the rim, its residual against the non-central model is small
    there (the truth is central but the calibrated camera is tilted and decentred: under 0.3 px, measured
    0.03-0.1 px), and an implausible calibration is refused unless accepted."""
    from test_single_start import make_quadrant_set

    from mirrorlab.calibrate.single import calibrate_single
    from mirrorlab.errors import InputError

    corners = make_quadrant_set(tmp_path)
    r = calibrate_single(tmp_path, (6, 7), 30.0, "hyperbola:1", tmp_path / "c.json", corners=corners)
    assert r.converged
    rep, = export_calibration(tmp_path / "c.json", "omnidir", tmp_path / "o.yaml")
    assert "inside the rim" in rep.document["fitted_over"] and "corners' radii" in rep.document["fitted_over"]
    assert rep.residual["infinity"].rms_px < 0.3
    assert rep.n_pixels < rep.document["whole_mirror_region"]["n_pixels"]
    doc = json.loads((tmp_path / "c.json").read_text())
    doc["converged"] = False
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(InputError, match="accept-unconverged"):
        export_calibration(tmp_path / "bad.json", "omnidir", tmp_path / "bad.yaml")
    assert export_calibration(tmp_path / "bad.json", "omnidir", tmp_path / "bad.yaml", accept_unconverged=True)


def test_omnidir_peer_on_a_central_camera_fits_to_the_noise():
    """cv2.omnidir.calibrate on the corners of a central hyperbolic camera (Mei's model is exact for it) with
    0.2 px of noise per coordinate: every corner used and an RMS at the noise (0.28 px per point; bound
    0.35 for the fit's own misfit of ten parameters on 420 corners)."""
    from test_single import NOISE_PX, W as W1, H as H1, _synthetic_corners

    from mirrorlab.calibrate.peer import omnidir_peer
    from mirrorlab.calibrate.problem import Observations

    px, bxy = _synthetic_corners()
    n, k = px.shape[:2]
    fr = np.repeat(np.arange(n), k)
    obs = Observations(fr, np.zeros_like(fr), np.tile(np.arange(k), n), px.reshape(-1, 2),
                       np.column_stack([bxy, np.zeros(k)]), tuple(map(str, range(n))))
    p = omnidir_peer(obs, (W1, H1))
    assert p.ok, p.reason
    assert p.n_points == p.n_points_given == n * k and p.n_images == n
    assert np.sqrt(2) * NOISE_PX * 0.8 < p.rms_px < 0.35
