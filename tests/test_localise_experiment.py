"""The LED localisation experiment on renders (small: a few positions at low resolution, the truth as the
calibration): LED centroids against their ground-truth pixels, triangulation through the truth within the
detector's noise, and a calibration of another scale refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.scene import load_scene
from mirrorlab.scene.realise import realise

pytestmark = pytest.mark.render


def _scene(tmp_path: Path) -> Path:
    text = Path(load_scene("jud2014-compact").source).read_text()
    text = text.replace("[deformation]\nenabled = true", "[deformation]\nenabled = false")
    text = text.replace("[assembly]\nenabled = true", "[assembly]\nenabled = false")
    text = text.replace("[render]\n", "[render]\nmesh_grid = [128, 512]\n")       # a coarser mirror mesh: a quicker test
    p = tmp_path / "compact.toml"
    p.write_text(text)
    return p


def _truth_calib(scene: Path, scale: float, path: Path) -> Path:
    """A CALIB.json holding the rig exactly as rendered (design surfaces, nominal poses): a perfect calibration."""
    from mirrorlab.calibrate.calibration import Calibration

    rr = realise(load_scene(scene), scale=scale)
    Calibration.of_rig(rr.model(), scale=scale, scene=rr.scene.name).save(path)
    return path


def test_leds_on_renders_are_found_at_their_true_pixels_and_triangulate_within_the_noise(tmp_path):
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.experiments import led_experiment
    from mirrorlab.localise.experiment import localise_leds

    sc = _scene(tmp_path)
    cal = _truth_calib(sc, 0.5, tmp_path / "calib.json")
    r = led_experiment(sc, cal, tmp_path / "out", positions=6, scale=0.5, min_separation_deg=40.0)
    d = r.to_dict()
    assert (tmp_path / "out" / "localisation.png").is_file() and r.found_by_both == d["found_by_both"]
    # the experiment is a dataset: its LED windows are layers, its truth and detections are in it
    ds = open_dataset(tmp_path / "out" / "dataset")
    assert ds.scene().world.sequence.experiment == "led-spiral" and len(ds.frames) >= 2
    assert all(v.layered and v.image is None for _f, v in ds.views())
    assert (ds.folder / "detections" / "leds.json").is_file()
    # board-image commands refuse it, naming what it is (not a traceback)
    from mirrorlab.calibrate.dataset import load_dataset

    with pytest.raises(InputError, match="an experiment's dataset \\(led-spiral\\)") as e:
        load_dataset(ds.folder)
    assert e.value.field == "frames.views"
    # measured again from the dataset alone (another calibration would be too): the same document, nothing rendered
    again = localise_leds(ds.folder, cal, tmp_path / "again").to_dict()
    assert {k: v for k, v in again.items() if k != "seconds"} == {k: v for k, v in d.items() if k != "seconds"}
    # an interrupted experiment resumes from its dataset: a frame whose window is lost is rendered again, the same
    # bytes, and the finished ones are kept
    frame = next(f for f in ds.frames if any(v.layers for v in f.views))
    lost = next(x for v in frame.views for x in v.layers)
    (ds.folder / lost.file).unlink()
    led_experiment(sc, cal, tmp_path / "out", positions=6, scale=0.5, min_separation_deg=40.0)
    m = open_dataset(ds.folder).manifest
    views = sum(len(f.views) for f in ds.frames)
    assert m.timing_s["rendered_views"] == len(frame.views) and m.timing_s["skipped_views"] == views - len(frame.views)
    from mirrorlab.dataset.format import sha256

    assert sha256(ds.folder / lost.file) == lost.sha256
    assert d["found_by_both"] >= 4, [r["reasons"] for r in d["rows"]]
    # the centroid against the ground-truth pixel (measured: mean 0.05, p90 0.08 px at half resolution)
    assert d["led_centroid_error_px"]["p90"] < 0.25
    s = d["summary"]
    # through the truth the error is the centroid's: 0.25 px over ~6.8 px/deg (along azimuth, half scale) is
    # 0.0006 rad (measured p90 1e-4 rad)
    assert s["bearing_error_rad"]["p90"] < 0.001
    for r in d["rows"]:
        if r["calibration"] is not None:        # measured up to 0.37 %: 0.08 px of disparity at up to 1.3 m
            assert abs(r["calibration"]["radial_error_pct"]) < 1.5
    # positions no camera sees (behind the robot body or a standoff) are rows with the reason
    assert all(r["reasons"] for r in d["rows"] if r["calibration"] is None)
    # a calibration made at another resolution is refused, naming it
    with pytest.raises(InputError, match="made at scale 0.5.*--scale 0.25"):
        led_experiment(sc, cal, tmp_path / "out2", positions=2, scale=0.25)
    assert not (tmp_path / "out2").exists()           # refused before anything was rendered


def test_laser_dots_through_the_inner_rim_on_renders(tmp_path):
    """A few dots at half resolution, the truth as the calibration: which dots the rim shows, their centroids against
    the true pixels, their floor positions through the truth, and the rim's fit as a value (it may fail on so few
    target dots, with its reason, without stopping the experiment)."""
    from mirrorlab.experiments import laser_experiment

    sc = _scene(tmp_path)
    cal = _truth_calib(sc, 0.5, tmp_path / "calib.json")
    # at the scene's 64 spp, not the experiment's 1024 (a quicker test; centroids about 3x noisier), and the rim fit
    # stopped after 20 evaluations (from so few target dots it is underdetermined and crawls: 300 took a minute)
    d = laser_experiment(sc, cal, tmp_path / "laser", scale=0.5, step_mm=60.0, max_distance_mm=240.0, azimuths=2,
                         target_azimuths=6, spp=64, fit_steps=20).to_dict()
    assert (tmp_path / "laser" / "laser.png").is_file() and (tmp_path / "laser" / "rim.calib.json").is_file()
    rows = d["rows"]
    # the floor right at the 250 mm body is hidden (occluded by the chassis and the bottom mirror); the metrics put
    # the rim's nearest floor 63 mm from the sphere (188 mm from the axis)
    assert all(not r["in_view"] and r["reasons"] for r in rows if r["distance_from_body_mm"] < 50.0)
    assert d["nearest_in_view_mm"] is not None and 50.0 <= d["nearest_in_view_mm"] <= 130.0
    found = [r for r in rows if r["detected"]]
    assert len(found) >= 3, [r["reasons"] for r in rows]
    # the rim view is out of focus and a dot is a speckled disc: measured up to 1.0 px at half resolution
    assert max(r["px_error"] for r in found) < 2.0
    # through the truth the floor error is the centroid's, times the rim's 3-11 mm per px at half resolution
    # (a detected centroid can fall just past the rim's edge: no floor point there, None)
    errs = [r["floor_error_mm"]["truth"] for r in found if r["floor_error_mm"]["truth"] is not None]
    assert len(errs) >= 0.75 * len(found) and np.median(errs) < 5.0, errs
    rim = d["rim_calibration"]
    assert rim.get("failed") or (rim["dots"] >= 4 and rim["steps"] <= 20 + 1), rim
