"""The EKF that tracks a satellite robot from wheel odometry and position fixes (Jud et al. Sect. 5): consistent
on a synthetic trajectory with known noise, inconsistent when told the wrong noise, and the issue's targets."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from mirrorlab.localise.ekf import OdometryNoise, fix_covariance, wrap_angle
from mirrorlab.localise.track import TrackSettings, consistency, polar_fix_model, simulate_tracking

# the fixes the localisation targets ask for: 0.005 rad of bearing, 1 % of the range
FIXES = polar_fix_model(0.005, 0.01)


def test_fix_covariance_and_angle_wrapping_closed_forms():
    R = fix_covariance(np.array([1000.0, 0.0]), np.zeros(2), 0.005, 10.0)
    np.testing.assert_allclose(R, np.diag([100.0, 25.0]), atol=1e-9)
    R = fix_covariance(np.array([0.0, 2000.0]), np.zeros(2), 0.005, 10.0)   # at 90 deg: the axes swap
    np.testing.assert_allclose(R, np.diag([100.0, 100.0]), atol=1e-9)
    assert wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert wrap_angle(-math.pi) == pytest.approx(math.pi)


def test_the_filter_is_consistent_for_the_noise_it_is_told():
    """10 runs of the same drive with different noise: the average NEES across runs lies within its 95 % bounds (for
    10 runs) at about 95 % of the fixes (0.85 allows for the heading's start and the EKF's linearisation), and its mean
    is the state's 3 degrees of freedom.  Told a tenth of the odometry's true noise, the same check fails."""
    runs = [simulate_tracking(FIXES, seed=s) for s in range(10)]
    c = consistency(runs)
    assert c["fraction_inside"] >= 0.85 and 2.4 <= c["anees_mean"] <= 3.6, c
    wrong = dataclasses.replace(TrackSettings(), filter_odometry=OdometryNoise(0.002, 0.1))
    c_wrong = consistency([simulate_tracking(FIXES, wrong, seed=s) for s in range(10)])
    assert c_wrong["anees_mean"] > 2 * c_wrong["bounds_95"][1] and c_wrong["fraction_inside"] < 0.5, c_wrong


def test_tracking_meets_the_heading_and_position_targets():
    """The issue's targets: heading RMSE <= 5 deg after the first 2 s of motion; filtered position RMSE at least
    2x below the raw fixes' at 1-1.6 m (the default loop runs at 1.2-1.5 m from the camera robot)."""
    s = simulate_tracking(FIXES, seed=7).summary()
    assert s["start_s"] == pytest.approx(2.0)
    assert s["heading_rmse_deg"] <= 5.0
    assert s["position_rmse_band_mm"] * 2 <= s["raw_fix_rmse_band_mm"]


def test_corner_support_flags_the_sectors_without_corners():
    from mirrorlab.calibrate.support import corner_support
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    model = realise(load_scene("jud2014-compact"), scale=0.25).model()
    from mirrorlab.calibrate.support import axis_pixel

    ctr = axis_pixel(model, "top")
    az = np.radians(np.r_[np.arange(0, 90, 1.0), np.arange(120, 360, 1.0)])      # corners everywhere but 90-120 deg
    corners = np.stack([ctr[0] + 150 * np.cos(az), ctr[1] + 150 * np.sin(az)], 1)
    probe_az = np.radians([45.0, 95.0, 105.0, 118.0, 200.0])
    probe = np.stack([ctr[0] + 150 * np.cos(probe_az), ctr[1] + 150 * np.sin(probe_az)], 1)
    ok = corner_support(corners, model, "top", probe, max_gap_deg=3.0)
    assert ok.tolist() == [True, False, False, True, True]
    # outside the corners' radii (5 % margin) is unsupported too; so is a NaN pixel
    assert not corner_support(corners, model, "top", np.array([[ctr[0] + 170.0, ctr[1]], [np.nan, np.nan]])).any()
    assert corner_support(None, model, "top", probe) is None


def test_tracking_through_a_perfect_calibration_meets_the_targets_and_refuses_another_scale(tmp_path):
    import dataclasses

    from mirrorlab.calibrate.calibration import Calibration
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.errors import InputError
    from mirrorlab.localise.experiment import led_spiral_scene
    from mirrorlab.localise.tracking import track_experiment
    from mirrorlab.render.dataset import render_dataset

    # the truth the fixes are projected through: a rendered dataset's (two LED positions: the rig is what matters)
    sc = led_spiral_scene("jud2014-compact", positions=2)
    sc = dataclasses.replace(sc, render=dataclasses.replace(sc.render, mesh_grid=(64, 256)))
    render_dataset(sc, tmp_path / "ds", scale=0.5, progress=False)
    ds = open_dataset(tmp_path / "ds")
    cal = Calibration.of_rig(ds.as_built_rig(), scale=0.5, scene=ds.scene_name).save(tmp_path / "calib.json")
    d = track_experiment(ds.folder, cal.path, tmp_path / "out", runs=3).to_dict()
    assert (tmp_path / "out" / "track.png").is_file()
    assert d["targets"]["heading_rmse_deg"]["met"] and d["targets"]["position_gain_in_band"]["met"], d["mean_over_runs"]
    # the fixes through the truth carry only the centroid noise, white: the filter is near consistent (3 runs: loose)
    assert 1.0 < d["consistency"]["anees_mean"] < 8.0, d["consistency"]
    full = Calibration.of_rig(ds.as_built_rig(), scale=1.0, scene=ds.scene_name).save(tmp_path / "full.json")
    with pytest.raises(InputError, match="made at scale 1, the dataset was rendered at scale 0.5"):
        track_experiment(ds.folder, full.path, tmp_path / "out2", runs=2)
