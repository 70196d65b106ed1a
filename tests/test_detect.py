"""Checkerboard detection: synthetic boards with exact corners, real catadioptric images against the
OCamCalib toolbox's sub-pixel corners, failures as values with reasons, and the board's numberings."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mirrorlab.detect import ORDERINGS, board_orderings, detect_board, order_like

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


def _grid_px(cols, rows, seed=0):
    """Ground-truth pixels of a ``cols x rows`` grid under a random perspective view (no image)."""
    import cv2

    rng = np.random.default_rng(seed)
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    src = np.array([[0, 0], [cols - 1, 0], [cols - 1, rows - 1], [0, rows - 1]], np.float32)
    dst = (np.array([[100, 80], [500, 60], [540, 400], [90, 380]]) + rng.uniform(-30, 30, (4, 2))).astype(np.float32)
    Hm = cv2.getPerspectiveTransform(src, dst)
    g = np.stack([j.ravel(), i.ravel()], -1).astype(float).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(g, Hm).reshape(-1, 2)


@pytest.mark.parametrize("pattern", [(8, 6), (5, 5)])
def test_order_like_recovers_every_numbering_with_invisible_corners(pattern):
    """A synthetic grid renumbered by each numbering, with noise (sigma 0.05 px) and a quarter of the
    ground-truth corners invisible (NaN): order_like names the numbering and undoes it.  Bound: 0.3 px
    (6 sigma of the noise; a wrong numbering is off by at least one square, tens of pixels)."""
    cols, rows = pattern
    truth = _grid_px(cols, rows)
    rng = np.random.default_rng(1)
    ref = truth.copy()
    ref[rng.choice(len(ref), len(ref) // 4, replace=False)] = np.nan
    maps = board_orderings(pattern)
    assert list(maps)[:4] == list(ORDERINGS) and len(maps) == (8 if cols == rows else 4)
    for name, perm in maps.items():
        det = truth[perm] + rng.normal(0, 0.05, truth.shape)   # detected corner k is board corner perm[k]
        out, used = order_like(det, ref, pattern)
        assert used == name
        assert np.abs(out - truth).max() < 0.3


def test_board_orderings_are_those_the_calibration_start_tries():
    from mirrorlab.calibrate.setup import numberings

    for pattern in [(6, 7), (8, 6), (5, 5)]:
        ours = list(board_orderings(pattern).values())
        theirs = numberings(*pattern)
        assert len(ours) == len(theirs) and all(np.array_equal(a, b) for a, b in zip(ours, theirs))


def test_order_like_refuses_what_it_cannot_compare():
    truth = _grid_px(8, 6)
    with pytest.raises(ValueError, match="48 corners"):
        order_like(truth[:40], truth, (8, 6))
    with pytest.raises(ValueError, match="no corner is finite"):
        order_like(truth, np.full_like(truth, np.nan), (8, 6))


@pytest.mark.parametrize("flip", ["left-right", "up-down"])
def test_a_mirrored_board_image_is_numbered_with_a_flip(flip):
    """The synthetic board image mirrored, as a convex mirror shows it: the detector's numbering
    matches the (mirrored) ground truth only after flipping the rows or the columns alone, not
    after a turn (measured with OpenCV 5.1: left-right -> cols_flipped, up-down -> rows_flipped);
    the unmirrored image is numbered as the truth or turned (identity here).  Error bounds as in the synthetic test above."""
    img, gt = _synthetic()
    H, W = img.shape
    if flip == "left-right":
        img, gt = img[:, ::-1], np.column_stack([W - 1 - gt[:, 0], gt[:, 1]])
    else:
        img, gt = img[::-1], np.column_stack([gt[:, 0], H - 1 - gt[:, 1]])
    r = detect_board(np.ascontiguousarray(img), (8, 6))
    assert r.found, r.reason
    out, used = order_like(r.corners_px, gt, (8, 6))
    assert used in ("rows_flipped", "cols_flipped")
    e = np.linalg.norm(out - gt, axis=1)
    assert e.mean() <= 0.12 and e.max() <= 0.36, (e.mean(), e.max())
    plain, gt0 = _synthetic()
    assert order_like(detect_board(plain, (8, 6)).corners_px, gt0, (8, 6))[1] in ("identity", "reversed")
