"""Single-mirror calibration (``calibrate-single``): image formats, and every detected corner accounted for.

The synthetic camera is the calibration's own start model made the truth: a central hyperbola
(a/b = 1) with the pinhole (f = 0.8 W) at its outer focus 100 mm from the vertex, boards 0.5-0.8 m
around it, corners projected exactly and given 0.2 px of noise per coordinate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mirrorlab.calibrate.single import NO_REFLECTION, OUTLIER, calibrate_single
from mirrorlab.errors import InputError
from mirrorlab.io.images import IMAGE_EXTENSIONS, is_image_file, read_image, write_png, write_view_exr

W, H = 1024, 768
PATTERN = (6, 7)
NOISE_PX = 0.2


def _synthetic_corners(n: int = 10, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """``(n, 42, 2)`` noisy corner pixels of ``n`` whole boards and the ``(42, 2)`` board coordinates (mm)."""
    from mirrorlab.calibrate.problem import Observations, evaluate
    from mirrorlab.calibrate.single import _start_state
    from mirrorlab.calibrate.synthetic import board_grid, boards_around

    truth = _start_state(W, H, 0.8 * W, 1.0, 100.0, (W - 1) / 2, (H - 1) / 2, 45.0)
    board = board_grid(*PATTERN, 30.0)
    rng = np.random.default_rng(seed)
    T = boards_around(60, board, rng, distance_mm=(500.0, 800.0), height_mm=-17.0, elevation_frac=0.05)
    K = len(board)
    fr, co = np.divmod(np.arange(len(T) * K), K)
    ev = evaluate(truth, T, Observations(fr, np.zeros_like(fr), co, np.zeros((len(fr), 2)), board,
                                         tuple(map(str, range(len(T))))), None)
    ok = (ev.valid & truth.intrinsics[0].in_image(ev.px, 5.0)).reshape(len(T), K)
    whole = np.nonzero(ok.all(axis=1))[0][:n]
    assert len(whole) == n
    px = ev.px.reshape(len(T), K, 2)[whole]
    return px + rng.normal(0, NOISE_PX, px.shape), board[:, :2]


def _write_set(d: Path, px: np.ndarray, board_xy: np.ndarray) -> tuple[Path, list[str]]:
    names = [f"img{i:02d}.png" for i in range(len(px))]
    write_png(d / names[0], np.zeros((H, W), np.uint8))   # only its size is read with a corners file
    np.savez(d / "corners.npz", image_names=np.array(names), corners_xy=px, board_xy_mm=board_xy)
    return d / "corners.npz", names


def _check_accounting(doc: dict) -> dict:
    """The bookkeeping identities of the output; returns the summary."""
    acc = doc["corner_accounting"]
    n_rej, n_drop = sum(acc["rejected"].values()), sum(acc["dropped_at_start"].values())
    assert acc["detected"] == acc["kept"] + n_rej + n_drop
    assert acc["kept"] == doc["n_points"] and n_rej == len(doc["rejected"]) and n_drop == len(doc["dropped_at_start"])
    assert acc["detected"] == sum(p["n_detected"] for p in doc["per_image"])
    for p in doc["per_image"]:
        assert p["n_detected"] == p["n_used"] + p["n_rejected"] + p["n_dropped_at_start"], p
        assert sum(p.get("not_used", {}).values()) == p["n_rejected"] + p["n_dropped_at_start"], p
    # every corner with a board pose is either counted in rms_all_px or said to be unmapped
    no_pose = sum(1 for x in doc["dropped_at_start"] if x["reason"].startswith("board pose not initialised"))
    assert doc["n_points_all"] >= doc["n_points"]
    assert doc["n_points_all"] + acc["not_mapped_by_the_fitted_model"] + no_pose == acc["detected"]
    reasons = [x["reason"] for x in doc["rejected"] + doc["dropped_at_start"]]
    assert not any("stereo part" in r for r in reasons)   # a single mirror has none
    return acc


def test_clean_synthetic_set_keeps_every_corner(tmp_path):
    """Noise only: all 420 corners kept and counted by both RMS figures, which sit at the noise
    (0.2 px per coordinate is 0.28 px per point; bound 0.35 px leaves room for the fit's own
    misfit of a model with more freedom than the truth)."""
    px, bxy = _synthetic_corners()
    corners, _ = _write_set(tmp_path, px, bxy)
    doc = calibrate_single(tmp_path, PATTERN, 30.0, "hyperbola:1", tmp_path / "c.json", corners=corners).to_dict()
    assert doc["converged"], doc["reason"]
    acc = _check_accounting(doc)
    assert acc["detected"] == acc["kept"] == doc["n_points_all"] == 420
    assert acc["rejected"] == {} and acc["dropped_at_start"] == {} and len(doc["images_used"]) == 10
    assert doc["rms_px"] <= 0.35 and doc["rms_all_px"] == pytest.approx(doc["rms_px"], rel=1e-9)


def test_every_detected_corner_is_accounted_for_with_its_reason(tmp_path):
    """Known faults in a synthetic set: 3 corners of img01 moved by 10 px (outliers), no board in img02,
    img03's 42 corners all at one pixel (a broken detection; measured: all dropped at the start, no
    reflection point on the start mirror), img04's board moved by 150 px (part of it then maps off the
    mirror; measured: 6 corners dropped at the start, 16 rejected without a reflection point under the
    fitted model; the same with 1 and 2 BLAS threads).  Every one of the 378 detected corners ends up
    kept, rejected or dropped, per image and in total, with its reason; the output file says the same."""
    px, bxy = _synthetic_corners()
    px[1, [0, 7, 20]] += [8.0, -6.0]
    px[2] = np.nan
    px[3] = px[3].mean(axis=0)
    px[4] += [150.0, 0.0]
    corners, names = _write_set(tmp_path, px, bxy)
    doc = calibrate_single(tmp_path, PATTERN, 30.0, "poly:4", tmp_path / "c.json", corners=corners).to_dict()
    assert doc["converged"], doc["reason"]
    acc = _check_accounting(doc)
    assert acc["detected"] == 9 * 42 and acc["images_without_board"] == 1
    per = {p["image"]: p for p in doc["per_image"]}
    assert not per[names[2]]["found"] and per[names[2]]["n_detected"] == 0 and per[names[2]]["reason"]
    # the outliers: exactly the moved corners (no renumbering with a corners file), as outliers
    out = sorted(x["corner"] for x in doc["rejected"] if x["frame"] == names[1])
    assert out == [0, 7, 20] and per[names[1]]["not_used"] == {OUTLIER: 3}
    # the broken detection: nothing of it is used, all of it is accounted for, the start stage shows
    assert per[names[3]]["n_used"] == 0 and per[names[3]]["n_rejected"] + per[names[3]]["n_dropped_at_start"] == 42
    assert names[3] not in doc["images_used"] and sum(acc["dropped_at_start"].values()) >= 42
    # the moved board: some corners without a reflection point, in single-mirror words
    assert acc["rejected"].get(NO_REFLECTION, 0) >= 1
    # the untouched images are used whole
    for n in names[5:] + names[:1]:
        assert per[n]["n_used"] == 42, per[n]
    # the JSON output carries the same counts and the keys other tools read
    saved = json.loads((tmp_path / "c.json").read_text())
    assert saved["corner_accounting"] == acc
    assert {"rms_px", "rms_all_px", "converged", "images_used"} <= set(saved)


# -- image formats ---------------------------------------------------------------------------------

def _board_image(seed: int) -> np.ndarray:
    """A plain perspective view of an 8 x 6 inner-corner board (grey, 640 x 480)."""
    import cv2

    sq = 24
    board = np.full((9 * sq, 11 * sq), 230, np.uint8)
    for r in range(7):
        for c in range(9):
            if (r + c) % 2 == 0:
                board[(r + 1) * sq:(r + 2) * sq, (c + 1) * sq:(c + 2) * sq] = 20
    rng = np.random.default_rng(seed)
    src = np.array([[0, 0], [board.shape[1], 0], [board.shape[1], board.shape[0]], [0, board.shape[0]]], np.float32)
    dst = (np.array([[120, 80], [520, 60], [560, 420], [90, 400]]) + rng.uniform(-25, 25, (4, 2))).astype(np.float32)
    return cv2.warpPerspective(board, cv2.getPerspectiveTransform(src, dst), (640, 480), borderValue=128)


def test_image_reader_takes_every_opencv_format_in_any_case(tmp_path):
    """Pixels read back exactly (lossless formats) from files written by OpenCV and OpenEXR, whatever
    the case of the extension; the list of accepted extensions covers OpenCV's imread formats."""
    import cv2

    img = _board_image(0)
    assert {".pgm", ".ppm", ".pbm", ".pnm", ".pxm", ".tiff", ".tif", ".jpeg", ".jpg", ".jpe", ".jp2", ".png", ".bmp",
            ".dib", ".webp", ".exr", ".hdr", ".pic", ".sr", ".ras"} <= set(IMAGE_EXTENSIONS)
    for i, ext in enumerate((".pgm", ".PGM", ".pnm", ".Tif", ".TIFF", ".bmp", ".DIB", ".png")):
        low, p = tmp_path / f"a{i}{ext.lower()}", tmp_path / f"a{i}{ext}"
        assert cv2.imwrite(str(low), img)
        low.rename(p)
        assert is_image_file(p), ext
        assert np.array_equal(read_image(p), img), ext
    rgb = np.dstack([img, img // 2, img // 3])
    assert cv2.imwrite(str(tmp_path / "c.ppm"), rgb[..., ::-1])
    assert np.array_equal(read_image(tmp_path / "c.ppm"), rgb)   # RGB order, not OpenCV's BGR
    f = img.astype(np.float32) / 255.0
    write_view_exr(tmp_path / "v.EXR", np.dstack([f, f, f]))
    assert np.allclose(read_image(tmp_path / "v.EXR", grey=True), f, atol=1e-3)   # half floats: 11-bit mantissa
    (tmp_path / "notes.txt").write_text("x")
    assert not is_image_file(tmp_path / "notes.txt") and not is_image_file(tmp_path / "missing.pgm")
    with pytest.raises(InputError, match="cannot read image"):
        read_image(tmp_path / "notes.txt")


def test_calibrate_single_takes_a_folder_of_pgm_images(tmp_path):
    """A folder of .pgm/.PGM/.ppm board images (and a text file) is read and detected; an empty
    folder is refused with the list of accepted formats."""
    import cv2

    for i, name in enumerate(["b0.pgm", "b1.PGM", "b2.pgm", "b3.ppm"]):
        img = _board_image(i)
        low = tmp_path / name.lower()
        assert cv2.imwrite(str(low), np.dstack([img] * 3) if name.endswith(".ppm") else img)
        low.rename(tmp_path / name)
    (tmp_path / "notes.txt").write_text("not an image")
    out = tmp_path / "out" / "c.json"
    doc = calibrate_single(tmp_path, (8, 6), 24.0, "hyperbola:1", out, workers=1).to_dict()
    assert [p["image"] for p in doc["per_image"]] == ["b0.pgm", "b1.PGM", "b2.pgm", "b3.ppm"]
    assert all(p["found"] and p["n_detected"] == 48 for p in doc["per_image"]), doc["per_image"]
    assert doc["corner_accounting"]["detected"] == 4 * 48
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError) as ei:
        calibrate_single(empty, (8, 6), 24.0, "hyperbola:1", out)
    assert "pgm" in str(ei.value) and "tif" in str(ei.value) and "webp" in str(ei.value)
