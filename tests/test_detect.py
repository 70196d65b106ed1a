"""Checkerboard detection: synthetic boards with exact corners, real catadioptric images against the
OCamCalib toolbox's sub-pixel corners, and failures as values with reasons."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mirrorlab.detect import detect_board

REAL = Path(__file__).resolve().parents[2] / "shared" / "data" / "real"  # ../shared beside the checkout


def _synthetic(cols=8, rows=6, sq=24.0, up=4, seed=0):
    """A perspective-warped board rendered at ``up`` x and area-averaged down (anti-aliased), with
    its exact corner pixels (OpenCV convention) and mild sensor noise."""
    import cv2

    W, H = 640, 480
    board = np.zeros(((rows + 3) * int(sq), (cols + 3) * int(sq)), np.uint8) + 230
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y0, x0 = int((r + 1) * sq), int((c + 1) * sq)
                board[y0:y0 + int(sq), x0:x0 + int(sq)] = 20
    src = np.array([[0, 0], [board.shape[1], 0], [board.shape[1], board.shape[0]], [0, board.shape[0]]], np.float32)
    dst = np.array([[120, 80], [520, 60], [560, 420], [90, 400]], np.float32)
    Hm = cv2.getPerspectiveTransform(src, dst)
    S = np.diag([up, up, 1.0])
    big = cv2.warpPerspective(board, S @ Hm, (W * up, H * up), flags=cv2.INTER_NEAREST, borderValue=128)
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA).astype(float)
    img += np.random.default_rng(seed).normal(0, 2.0, img.shape)
    # inner corner (i, j) lies on the square edges at board pixel (j + 2) * sq, i.e. half a pixel before
    # that pixel's centre; warpPerspective maps pixel centres; INTER_AREA by `up` maps big-image
    # centre coordinates x to (x + 0.5) / up - 0.5
    jj, ii = np.meshgrid(np.arange(cols), np.arange(rows))
    inner = np.stack([(jj.ravel() + 2) * sq - 0.5, (ii.ravel() + 2) * sq - 0.5], -1)
    p = cv2.perspectiveTransform(inner.reshape(-1, 1, 2).astype(np.float64), S @ Hm).reshape(-1, 2)
    return np.clip(img, 0, 255).astype(np.uint8), (p + 0.5) / up - 0.5


def _nearest_errors(found: np.ndarray, ref: np.ndarray) -> np.ndarray:
    d = np.linalg.norm(found[:, None, :] - ref[None], axis=2)
    assert len(set(d.argmin(axis=1).tolist())) == len(ref)  # one to one
    return d.min(axis=1)


def test_synthetic_board_to_a_few_hundredths_of_a_pixel():
    """Exact corners of an anti-aliased perspective board with noise (sigma 2 grey levels).  The
    error is the detector's own (anti-aliasing, refinement), not the noise: over 16 noise seeds the
    mean is 0.035-0.038 px and the max 0.106-0.118 px; bounds 3x those (a half-pixel convention
    error, 0.5-0.7 px on every corner, still fails)."""
    img, gt = _synthetic()
    r = detect_board(img, (8, 6))
    assert r.found and r.reason is None and r.corners_px.shape == (48, 2)
    e = _nearest_errors(r.corners_px, gt)
    assert e.mean() <= 0.12 and e.max() <= 0.36, (e.mean(), e.max(), r.method)


def test_no_board_is_a_value_with_a_reason():
    img = np.random.default_rng(1).integers(0, 255, (300, 400), dtype=np.uint8)
    r = detect_board(img, (8, 6))
    assert not r.found and r.corners_px is None and "8x6" in r.reason
    assert r.to_dict()["found"] is False


@pytest.mark.skipif(not (REAL / "ocamcalib_VMRImage").is_dir(), reason="shared real data not present")
def test_real_ocamcalib_images_agree_with_the_toolbox_subpixel_corners():
    """All 10 OCamCalib sample images: the board is found and the corners agree with the toolbox's
    own sub-pixel corners to a median of about 0.1 px (bounds: median <= 0.15 px, 95 % <= 0.5 px;
    the reference corners carry their own error)."""
    import cv2

    d = np.load(REAL / "ocamcalib_VMRImage" / "corners_ocam_subpixel.npz")
    errs = []
    for k, name in enumerate(d["image_names"]):
        g = cv2.imread(str(REAL / "ocamcalib_VMRImage" / str(name)), cv2.IMREAD_GRAYSCALE)
        r = detect_board(g, (6, 7))
        assert r.found, (name, r.reason)
        errs.append(_nearest_errors(r.corners_px, d["corners_xy"][k]))
    e = np.concatenate(errs)
    assert np.median(e) <= 0.15 and np.percentile(e, 95) <= 0.5, (np.median(e), np.percentile(e, 95))


@pytest.mark.skipif(not (REAL / "opencv_gsoc_omnidir_images").is_dir(), reason="shared real data not present")
def test_real_opencv_omnidir_images_are_found():
    import cv2

    for name in ("1.jpg", "2.jpg", "7.jpg", "11.jpg", "18.jpg"):  # 2, 11 and 18 needed the fallbacks here
        g = cv2.imread(str(REAL / "opencv_gsoc_omnidir_images" / name), cv2.IMREAD_GRAYSCALE)
        r = detect_board(g, (6, 9))
        assert r.found and r.corners_px.shape == (54, 2), (name, r.reason)


@pytest.mark.skipif(not (REAL / "ocamcalib_VMRImage").exists(), reason="needs ../shared/data/real beside the checkout")
def test_polar_unwrapping_fallback_finds_real_boards_alone():
    """The fallback for boards too curved for the image detectors: locate on a polar unwrapping about
    the image centre, map back, cornerSubPix.  Forced on its own here, it finds 9 of the 10 OCamCalib
    boards (measured), agreeing with the normal path to a median of ~0.1 px."""
    import cv2

    found, med = 0, []
    for f in sorted((REAL / "ocamcalib_VMRImage").glob("VMRImage*.jpg")):
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        a = detect_board(img, (6, 7))
        b = detect_board(img, (6, 7), unwrap="only")
        assert a.found
        if b.found:
            assert b.method == "unwrap+subpix"
            found += 1
            d = np.linalg.norm(b.corners_px[:, None] - a.corners_px[None], axis=2).min(1)
            med.append(np.median(d))
        else:
            assert "unwrapping" in b.reason
    assert found >= 8 and max(med) < 0.2
