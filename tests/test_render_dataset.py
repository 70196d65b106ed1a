"""Rendered datasets at small scale: the contract, ground truth against the rendered corners,
depth/region maps, determinism, resuming, refusing to overwrite.  Renders take a few seconds each
(llvm variant); the whole module stays within about two minutes on 2 cores."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.errors import InputError
from mirrorlab.serialize import read_json

DATA = Path(__file__).parent / "data"
TINY = DATA / "tiny-vertical.toml"

pytestmark = pytest.mark.render


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from mirrorlab.render.dataset import render_dataset

    out = tmp_path_factory.mktemp("tiny")
    man = render_dataset(TINY, out, progress=False).to_dict()
    return out, man


@pytest.fixture(scope="module")
def compact(tmp_path_factory):
    """Both seed rigs render: the compact rig at 1/4 resolution, deformation and assembly errors on."""
    from mirrorlab.render.dataset import render_dataset

    out = tmp_path_factory.mktemp("compact")
    man = render_dataset("jud2014-compact", out, pairs=1, scale=0.25, spp=4, progress=False).to_dict()
    return out, man


@pytest.fixture(scope="module")
def ozawa(tmp_path_factory):
    """The Ozawa rig at 1/10 resolution (547x365), deformation and assembly errors on."""
    from mirrorlab.render.dataset import render_dataset

    out = tmp_path_factory.mktemp("ozawa")
    man = render_dataset("ozawa2023-vertical", out, pairs=1, scale=0.1, progress=False).to_dict()
    return out, man


def _sha(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


def test_dataset_contract(tiny, compact, ozawa):
    from mirrorlab.io.images import read_view_exr

    for out, man in (tiny, compact, ozawa):
        assert man["schema"] == "mirrorlab.dataset/3" and man["status"] == "complete"
        for key in ("rig", "scene", "settings", "variant", "versions", "redo", "ground_truth_surfaces"):
            assert key in man
        assert man["rig"]["mirrors"] and all(m["deformation"]["seed"] is not None for m in man["rig"]["mirrors"].values())
        assert (out / "scene.json").is_file() and (out / "deformation.toml").is_file()
        for surf in man["ground_truth_surfaces"].values():
            assert (out / surf).is_file()
        cams = set(man["rig"]["cameras"])
        for f in man["frames"]:
            assert {v["camera"] for v in f["views"]} == cams
            for v in f["views"]:
                img = out / v["image"]
                assert img.is_file() and (out / v["exr"]).is_file()
                gt = read_json(out / v["gt"])
                cols, rows = gt["board_pattern"]
                assert len(gt["corners_px"]) == cols * rows == len(gt["corners_world"])
                assert gt["square_mm"] == man["board"]["square_mm"]
                assert np.asarray(gt["T_world_board"]).shape == (4, 4)
                vis = [c for c in gt["corners_px"] if c is not None]
                assert len(vis) == v["n_visible"] > 0
                ch = read_view_exr(out / v["exr"])
                assert {"rgb", "depth", "mask"} <= set(ch) and ch["rgb"].shape[-1] == 3
                K = gt["intrinsics"]
                assert ch["depth"].shape == (K["height"], K["width"])
                codes = set(np.unique(ch["mask"]).astype(int))
                assert 1 in codes and codes <= {0, 1, 2, 3, 4}


#: bounds of cornerSubPix started at the ground truth on the tiny scene's 800x600 renders: its error
#: grows as the squares shrink (window floor(square / 3): 5x5 px on the 8 px squares the distorted
#: lens leaves in the upper view).  Measured over 12 sensor-noise realisations of these renders:
#: mean <= 0.068 / max <= 0.31 px (undistorted), mean <= 0.105 / max <= 0.62 px (distorted); the
#: bounds are 3x those.  A wrong pixel convention (0.5 px on every corner), a flipped frame or a
#: distortion of the wrong sign (about 4 px at the image corners) still fails them.
SUBPIX_BOUNDS = {"plain": (0.21, 1.0), "distorted": (0.32, 1.9)}
#: findChessboardCornersSB on a 3x upscaled crop (no start from the truth) where it finds the board:
#: measured mean <= 0.031 / max <= 0.073 px in both cases; 0.15 / 0.6 leaves 5x / 8x
SB_BOUNDS = (0.15, 0.6)


def test_ground_truth_corners_match_the_rendered_image(tiny):
    """cornerSubPix on the rendered 800x600 image agrees with the exact projection (bounds: see
    SUBPIX_BOUNDS; the detector's own floor on clean renders is about 0.06 px, sensor noise and 8 to
    20 px squares add to it).  A wrong pixel convention (0.5 px), a flipped frame or mesh without
    analytic normals fails this.
    """
    from mirrorlab.render.check import check_dataset

    out, _ = tiny
    r = check_dataset(out).to_dict()
    o = r["overall"]
    mean_b, max_b = SUBPIX_BOUNDS["plain"]
    assert o["n"] >= 30
    assert o["mean_px"] <= mean_b and o["max_px"] <= max_b, o
    # the independent detection (findChessboardCornersSB, no start from the ground truth) agrees to
    # the same bounds where it finds the board (at 800x600 it misses one of the two 5x4 boards)
    b = r["sb"]
    assert b["views_found"] >= 1 and b["mean_px"] <= SB_BOUNDS[0] and b["max_px"] <= SB_BOUNDS[1], b
    assert (out / "check.json").is_file()


def test_depth_map_points_land_on_the_board(tiny):
    """Pixels that see the board: reflection point + depth * reflected direction lies on the board plane."""
    from mirrorlab.frames import apply_T, invert_T
    from mirrorlab.geometry.projection import backproject
    from mirrorlab.io.images import read_view_exr
    from mirrorlab.render.truth import REGION_CODES
    from mirrorlab.scene import load_scene
    from mirrorlab.scene.realise import realise

    out, man = tiny
    rr = realise(load_scene(out / "scene.json"))
    v = man["frames"][0]["views"][0]
    gt = read_json(out / v["gt"])
    ch = read_view_exr(out / v["exr"])
    px = np.array([c for c in gt["corners_px"] if c is not None])
    c0 = px.mean(axis=0)  # the middle of the visible corners is on the board
    uv = np.rint(c0 + np.array([[dx, dy] for dx in (-2, 0, 2) for dy in (-2, 0, 2)])).astype(int)
    assert np.all(ch["mask"][uv[:, 1], uv[:, 0]] == REGION_CODES["stereo"])
    cam = rr.cameras[v["camera"]]
    mir = rr.mirrors[cam.mirror]
    T_mc = invert_T(mir.T_world_mirror) @ cam.T_world_cam
    bp = backproject(mir.surface, cam.intrinsics, T_mc, uv.astype(float))
    X_m = bp.origin + ch["depth"][uv[:, 1], uv[:, 0]][:, None] * bp.direction
    X_board = apply_T(invert_T(np.array(gt["T_world_board"]) @ np.eye(4)), apply_T(mir.T_world_mirror, X_m))
    # the reflected-ray depth comes from the render mesh; 1 mm covers mesh and float32 error at ~0.5 m
    assert np.max(np.abs(X_board[:, 2])) < 1.0


def test_rerun_skips_checked_views_and_redoes_damaged_ones(tiny, tmp_path):
    from mirrorlab.render.dataset import render_dataset

    src, man = tiny
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    again = render_dataset(out / "scene.json", out, pairs=1, progress=False).to_dict()
    assert again["timing_s"]["rendered_views"] == 0 and again["timing_s"]["skipped_views"] == 2
    # damage one image: only that view is rendered again, bit-identical (same seeds)
    v = man["frames"][0]["views"][1]
    good = _sha(out / v["image"])
    (out / v["image"]).write_bytes(b"broken")
    third = render_dataset(out / "scene.json", out, pairs=1, progress=False).to_dict()
    assert third["timing_s"]["rendered_views"] == 1
    assert _sha(out / v["image"]) == good
    assert not list(out.rglob("*.tmp*"))


def test_other_settings_never_overwrite(tiny, tmp_path):
    from mirrorlab.render.dataset import render_dataset

    src, _ = tiny
    out = tmp_path / "copy"
    shutil.copytree(src, out)
    before = {p: _sha(p) for p in out.rglob("*") if p.is_file()}
    with pytest.raises(InputError, match="other settings"):
        render_dataset(out / "scene.json", out, pairs=1, spp=16, progress=False)
    assert {p: _sha(p) for p in out.rglob("*") if p.is_file()} == before


def test_interrupted_run_keeps_finished_views(tmp_path, monkeypatch):
    """A crash in the second view leaves the first one complete in the manifest, nothing half-written."""
    import mirrorlab.render.truth as truth
    from mirrorlab.dataset import View
    from mirrorlab.render.dataset import render_dataset

    calls = {"n": 0}
    real = truth.view_maps

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt("simulated interruption")
        return real(*a, **k)

    monkeypatch.setattr(truth, "view_maps", flaky)
    out = tmp_path / "ds"
    with pytest.raises(KeyboardInterrupt):
        render_dataset(TINY, out, scale=0.5, spp=4, progress=False)
    man = read_json(out / "manifest.json")
    assert man["status"] == "running"
    views = man["frames"][0]["views"]
    assert len(views) == 1 and View.from_dict(views[0]).complete(out)
    assert not list(out.rglob("*.tmp*"))
    monkeypatch.setattr(truth, "view_maps", real)
    done = render_dataset(TINY, out, scale=0.5, spp=4, progress=False).to_dict()
    assert done["timing_s"]["rendered_views"] == 1 and done["timing_s"]["skipped_views"] == 1


def test_no_board_pose_is_refused_with_a_reason(tmp_path):
    from mirrorlab.render.dataset import RigError, render_dataset

    text = TINY.read_text().replace("elevation_deg = [-40.0, -30.0]", "elevation_deg = [60.0, 70.0]")
    text = text.replace("min_square_px = 5.0", "min_square_px = 5.0\nmax_tries = 5")
    p = tmp_path / "up.toml"
    p.write_text(text)
    with pytest.raises(RigError, match=r"no board pose visible in all cameras after 5 tries") as e:
        render_dataset(p, tmp_path / "ds", scale=0.25, spp=1, progress=False)
    assert "world.placement" in str(e.value)
    man = read_json(tmp_path / "ds" / "manifest.json")
    assert man["status"] == "failed" and "after 5 tries" in man["failure"]["reason"]


def test_cli_check_and_bad_scene(tiny, tmp_path):
    from click.testing import CliRunner

    from mirrorlab.cli import main

    out, _ = tiny
    r = CliRunner().invoke(main, ["render", "--check", str(out)])
    assert r.exit_code == 0 and "PASS" in r.output
    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.read_text().replace("[world.board]", "[world.board]\nsquares = 3"))
    r = CliRunner().invoke(main, ["render", "--scene", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "world.board.squares: unknown field" in r.output and str(bad) in r.output
    assert not (tmp_path / "o").exists()


def test_lens_distortion_is_rendered_where_the_model_says(tmp_path):
    """With radial-tangential distortion the render is resampled from a wider ideal pinhole; the
    corners still land on the distorted ground truth (bounds: SUBPIX_BOUNDS, SB_BOUNDS)."""
    from mirrorlab.render.check import check_dataset
    from mirrorlab.render.dataset import render_dataset

    text = TINY.read_text().replace('lens_front_mm = 2.0\nlens_length_mm = 25.0',
                                    'lens_front_mm = 2.0\nlens_length_mm = 25.0\ndist = [-0.08, 0.01, 0.0005, -0.0003, 0.0]')
    assert text.count("dist = ") == 2
    p = tmp_path / "dist.toml"
    p.write_text(text)
    man = render_dataset(p, tmp_path / "ds", progress=False).to_dict()
    gt = read_json(tmp_path / "ds" / man["frames"][0]["views"][0]["gt"])
    assert gt["intrinsics"]["dist"][0] == -0.08
    r = check_dataset(tmp_path / "ds").to_dict()
    o, b = r["overall"], r["sb"]
    mean_b, max_b = SUBPIX_BOUNDS["distorted"]
    assert o["n"] >= 30 and o["mean_px"] <= mean_b and o["max_px"] <= max_b, o
    assert b["views_found"] >= 1 and b["mean_px"] <= SB_BOUNDS[0] and b["max_px"] <= SB_BOUNDS[1], b


def test_board_behind_a_wall_is_refused(tmp_path):
    """Board poses beyond the room's walls are never used; when every draw is outside, the dataset
    is refused and the reason says so (the room is 4 m wide, boards asked for at 2.5 m)."""
    from mirrorlab.render.dataset import RigError, render_dataset

    text = TINY.read_text().replace("distance_mm = [450.0, 550.0]", "distance_mm = [2500.0, 2600.0]")
    text = text.replace("min_square_px = 5.0", "min_square_px = 5.0\nmax_tries = 4")
    p = tmp_path / "far.toml"
    p.write_text(text)
    with pytest.raises(RigError, match=r"board outside the room \(4x\)"):
        render_dataset(p, tmp_path / "ds", scale=0.25, spp=1, progress=False)


def test_led_ground_truth_matches_the_rendered_blob(tiny):
    """The red LED's image centroid (red excess, linear EXR) lies within 0.3 px of the projected
    LED centre (an 8 mm sphere at about 0.6 m: its blob is a few pixels wide and round to well
    under 0.1 px at this size)."""
    from mirrorlab.io.images import read_view_exr

    out, man = tiny
    seen = 0
    for v in man["frames"][0]["views"]:
        gt = read_json(out / v["gt"])
        led = next(x for x in gt["leds"] if x["name"] == "red")
        if led["px_stereo"] is None:
            continue
        seen += 1
        rgb = read_view_exr(out / v["exr"])["rgb"]
        u, w = np.rint(led["px_stereo"]).astype(int)
        win = rgb[w - 12:w + 13, u - 12:u + 13]
        red = np.clip(win[..., 0] - 0.5 * (win[..., 1] + win[..., 2]) - 0.05, 0, None)
        yy, xx = np.mgrid[w - 12:w + 13, u - 12:u + 13]
        c = np.array([np.sum(red * xx), np.sum(red * yy)]) / red.sum()
        assert np.linalg.norm(c - led["px_stereo"]) < 0.3, (c, led)
    assert seen == 2


def test_world_without_board_renders_depth_only_views(tmp_path):
    """``boards = false``: no board is drawn or rendered; views still get images, maps and LED truth."""
    from mirrorlab.io.images import read_view_exr
    from mirrorlab.render.dataset import render_dataset

    text = TINY.read_text().replace("[world.room]", "[world]\nboards = false\n\n[world.room]")
    p = tmp_path / "noboard.toml"
    p.write_text(text)
    man = render_dataset(p, tmp_path / "ds", scale=0.25, progress=False).to_dict()
    f = man["frames"][0]
    assert f["T_world_board"] is None and len(f["views"]) == 2
    gt = read_json(tmp_path / "ds" / f["views"][0]["gt"])
    assert gt["corners_px"] == [] and gt["board_pattern"] is None and gt["leds"][0]["name"] == "red"
    assert np.isfinite(read_view_exr(tmp_path / "ds" / f["views"][0]["exr"])["depth"]).any()


#: how well 10 pinhole views of the 5 x 4 board determine the intrinsics (OpenCV's standard
#: deviations, measured 1.26-1.69 px for fx, fy and 1.74-2.33 px for cx, cy): bounds 3x those, so
#: that views which pin the camera down less cannot widen the 5-sd tolerance below unnoticed
SD_BOUND_PX = {"fx": 5.1, "fy": 5.1, "cx": 7.0, "cy": 7.0}
#: and a hard cap on the error itself: 3x the largest measured over 8 noise realisations and both
#: detectors (3.7 px on fy, 1.8 px on cx)
ABS_BOUND_PX = {"fx": 11.0, "fy": 11.0, "cx": 5.5, "cy": 5.5}


@pytest.mark.slow
def test_pinhole_calibration_images_recover_the_intrinsics(tmp_path):
    """Pinhole images of a rig camera alone (for pre-calibrating intrinsics, as Jud et al. did):
    OpenCV finds every board where the ground truth says (over 8 sensor-noise realisations of these
    renders: mean 0.035-0.036 px, max 0.106-0.117 px; bounds 3x: 0.11 and 0.36 px), and
    calibrateCamera on those detections recovers the camera (10 views of an 800x600 camera with
    distortion, a 5 x 4 corner board): RMS < 0.1 px, and fx, fy, cx, cy within 5 of their own
    standard deviations.  Those come from the calibration's Jacobian with the residual RMS as
    corner noise (OpenCV's stdDeviationsIntrinsics; about 1.3-1.7 px for fx and 1.7-2.3 px for cx
    with these views: 20 corners per view leave fx loosely tied).  The corner errors are not
    independent noise (the detector's sub-0.03 px shifts are shared by a board's corners), so the
    error is not a draw of that Gaussian: over 8 sensor-noise realisations of these renders it was
    0.1-0.7 sd (findChessboardCornersSB) and 1.3-2.2 sd (mirrorlab's detector) for fx and fy, at
    most 1.05 sd for cx and cy (the test's own noise image: 1.6 sd at most); 5 sd leaves 2.2x over
    the worst realisation, 3x over the test's.  (A fixed 0.2 % on fx was 1.5 sd: it failed on CPUs
    whose renders gave another noise image, before the sensor noise became stable.)"""
    import cv2
    from click.testing import CliRunner

    from mirrorlab.cli import main
    from mirrorlab.io.images import read_png

    text = TINY.read_text().replace('lens_front_mm = 2.0\nlens_length_mm = 25.0',
                                    'lens_front_mm = 2.0\nlens_length_mm = 25.0\ndist = [-0.08, 0.01, 0.0005, -0.0003, 0.0]')
    p = tmp_path / "pin.toml"
    p.write_text(text)
    out = tmp_path / "pin"
    r = CliRunner().invoke(main, ["render", "--scene", str(p), "--pinhole", "lower", "--views", "10", "--out", str(out)])
    assert r.exit_code == 0, r.output
    man = read_json(out / "manifest.json")
    assert man["kind"] == "pinhole" and len(man["frames"]) == 10
    obj, img_pts, errs = [], [], []
    for f in man["frames"]:
        gt = read_json(out / f["views"][0]["gt"])
        cols, rows = gt["board_pattern"]
        g = read_png(out / f["views"][0]["image"], grey=True)
        ok, c = cv2.findChessboardCornersSB(g, (cols, rows), flags=cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        assert ok
        c = c.reshape(-1, 2)
        px = np.array(gt["corners_px"])
        if np.linalg.norm(c[0] - px[0]) > np.linalg.norm(c[0] - px[-1]):
            c = c[::-1]  # the detector may number the corners from the other end
        errs.append(np.linalg.norm(c - px, axis=1))
        j, i = np.meshgrid(np.arange(cols), np.arange(rows))
        obj.append(np.stack([j.ravel(), i.ravel(), 0 * j.ravel()], 1).astype(np.float32) * gt["square_mm"])
        img_pts.append(c.astype(np.float32))
    e = np.concatenate(errs)
    assert e.mean() <= 0.11 and e.max() <= 0.36, (e.mean(), e.max())
    K0 = man["intrinsics"]
    rms, Kc, _dist, _, _, sd, _, _ = cv2.calibrateCameraExtended(obj, img_pts, (K0["width"], K0["height"]), None, None,
                                                                 flags=cv2.CALIB_FIX_K3)
    assert rms < 0.1
    got = {"fx": Kc[0, 0], "fy": Kc[1, 1], "cx": Kc[0, 2], "cy": Kc[1, 2]}
    for k, s in zip(("fx", "fy", "cx", "cy"), np.ravel(sd)[:4]):
        assert 0 < s < SD_BOUND_PX[k], (k, s)
        assert abs(got[k] - K0[k]) <= min(5 * s, ABS_BOUND_PX[k]), (k, got[k], K0[k], s)
    # the calibration's pre-calibration (mirrorlab calibrate --intrinsics DIR) does the same from the folder
    from mirrorlab.calibrate.intrinsics import calibrate_pinhole_dataset

    cam, K, rep = calibrate_pinhole_dataset(out)
    assert cam == "lower" and rep["rms_px"] < 0.1 and len(rep["images_used"]) == 10
    for k in ("fx", "fy", "cx", "cy"):
        assert 0 < rep["sd"][k] < SD_BOUND_PX[k], rep["sd"]
        assert abs(getattr(K, k) - K0[k]) <= min(5 * rep["sd"][k], ABS_BOUND_PX[k]), (k, getattr(K, k), K0[k], rep["sd"])


@pytest.mark.slow
def test_scalar_fallback_renders_the_same_dataset(tmp_path):
    """The scalar_rgb fallback (no LLVM) renders the same scene: same ground truth, the same region
    mask in at least 99.9 % of pixels, and an image within a few grey levels (Monte Carlo and
    float differences) at 1/4 scale.  Runs in a subprocess: a process holds one variant."""
    import subprocess
    import sys

    import os

    code = ("from mirrorlab.render.dataset import render_dataset; import sys; "
            "render_dataset(sys.argv[1], sys.argv[2], scale=0.25, progress=False, variant=sys.argv[3])")
    base = {k: v for k, v in os.environ.items() if k != "MIRRORLAB_VARIANT"}
    for variant, out, env in (("scalar", tmp_path / "s", {**base, "MIRRORLAB_VARIANT": "scalar_rgb"}),
                              ("llvm", tmp_path / "l", base)):
        p = subprocess.run([sys.executable, "-c", code, str(TINY), str(out), variant], env=env,
                           capture_output=True, text=True)
        assert p.returncode == 0, p.stderr[-2000:]
    from mirrorlab.io.images import read_png, read_view_exr

    ms, ml = read_json(tmp_path / "s" / "manifest.json"), read_json(tmp_path / "l" / "manifest.json")
    assert ms["variant"]["variant"] == "scalar_rgb" and ml["variant"]["variant"].startswith("llvm")
    for vs, vl in zip(ms["frames"][0]["views"], ml["frames"][0]["views"]):
        gs, gl = read_json(tmp_path / "s" / vs["gt"]), read_json(tmp_path / "l" / vl["gt"])
        assert gs["corners_px"] == gl["corners_px"]
        es, el = read_view_exr(tmp_path / "s" / vs["exr"]), read_view_exr(tmp_path / "l" / vl["exr"])
        assert np.mean(es["mask"] == el["mask"]) > 0.999
        a = read_png(tmp_path / "s" / vs["image"]).astype(float)
        b = read_png(tmp_path / "l" / vl["image"]).astype(float)
        assert np.median(np.abs(a - b)) <= 3.0


def test_a_dataset_rendered_in_shards_and_merged_equals_one_rendered_whole(tmp_path):
    """Frames 0 and 1 of the tiny rig rendered as two shards (as a sweep's workers render them) and merged: the
    same views, byte for byte (SHA-256), as the two frames rendered in one go; the merged folder is one dataset
    (read by open, its rerun renders nothing); a shard made with other settings is refused."""
    from mirrorlab.dataset import open as open_dataset
    from mirrorlab.dataset.writer import merge_shards
    from mirrorlab.render.dataset import render_dataset

    kw = dict(pairs=2, scale=0.2, spp=1, progress=False)
    whole = render_dataset(TINY, tmp_path / "whole", **kw)
    s0 = render_dataset(TINY, tmp_path / "s0", frames=[0], **kw)
    s1 = render_dataset(TINY, tmp_path / "s1", frames=[1], **kw)
    assert s0.status == s1.status == "shard" and [f.index for f in s1.frames] == [1]
    # a shard made with other settings (its config hash) is refused, and nothing is written or removed
    import json

    shutil.copytree(tmp_path / "s1", tmp_path / "s1x")
    mp = tmp_path / "s1x" / "manifest.json"
    mp.write_text(json.dumps({**json.loads(mp.read_text()), "config_hash": "0000000000000000"}))
    with pytest.raises(InputError, match="config_hash"):
        merge_shards(tmp_path / "bad", [tmp_path / "s0", tmp_path / "s1x"])
    assert not (tmp_path / "bad").exists() and (tmp_path / "s0" / "manifest.json").is_file()
    merged = merge_shards(tmp_path / "merged", [tmp_path / "s0", tmp_path / "s1"])
    assert merged.status == "complete" and [f.index for f in merged.frames] == [0, 1]
    assert not (tmp_path / "s0").exists() and not (tmp_path / "s1").exists()
    for fw, fm in zip(whole.frames, merged.frames):
        for vw in fw.views:
            assert fm.view(vw.camera).sha256 == vw.sha256
        np.testing.assert_array_equal(fw.T_world_board, fm.T_world_board)
    ds = open_dataset(tmp_path / "merged")
    assert len(ds.manifest.frames) == 2
    again = render_dataset(TINY, tmp_path / "merged", **kw)
    assert again.timing_s["rendered_views"] == 0 and again.status == "complete"
