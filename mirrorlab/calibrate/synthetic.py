"""Synthetic calibration data: board poses around a rig and their exact corner pixels (no rendering).

For tests with a known answer (noise-free corners through a known state are fitted to machine
precision) and for quick design studies of what a calibration can recover before any render.
"""

from __future__ import annotations

import numpy as np

from .problem import Observations, RigState, evaluate

__all__ = ["board_grid", "boards_around", "synthetic_observations", "whole_boards"]


def board_grid(cols: int, rows: int, square_mm: float) -> np.ndarray:
    """``(rows * cols, 3)`` inner corners in the board frame, row-major (mm)."""
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([j.ravel() * square_mm, i.ravel() * square_mm, np.zeros(j.size)], axis=-1).astype(float)


def boards_around(n: int, board: np.ndarray, rng: np.random.Generator, *, distance_mm=(500.0, 900.0),
                  height_mm: float = 0.0, elevation_frac: float = 0.05, tilt: float = 0.15) -> np.ndarray:
    """``(n, 4, 4)`` poses ``T_ref_board`` of boards facing the axis of the reference frame (mm).

    Board centres at random azimuths and distances, at ``height_mm`` +- ``elevation_frac`` of the
    distance along the reference z axis; board normals tilted randomly by about ``tilt`` rad.
    The board's visible face is its ``-z`` side (OpenCV board frame), so ``+z`` points outwards.
    """
    c0 = board.mean(0)
    out = []
    for _ in range(n):
        a = rng.uniform(0, 2 * np.pi)
        D = rng.uniform(*distance_mm)
        zb = np.array([np.cos(a), np.sin(a), 0.0]) + rng.normal(0, tilt, 3)
        zb /= np.linalg.norm(zb)
        yb = np.array([0.0, 0.0, -1.0])
        yb -= zb * (yb @ zb)
        yb /= np.linalg.norm(yb)
        xb = np.cross(yb, zb)
        R = np.stack([xb, yb, zb], 1)
        c = np.array([D * np.cos(a), D * np.sin(a), height_mm + rng.uniform(-1, 1) * elevation_frac * D])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = c - R @ c0
        out.append(T)
    return np.array(out)


def synthetic_observations(state: RigState, T_ref_board: np.ndarray, board: np.ndarray, noise_px: float = 0.0,
                           rng: np.random.Generator | None = None, *, margin_px: float = 5.0) -> Observations:
    """Every corner of every board in every camera that projects into the image (exact, plus noise)."""
    F, C, K = len(T_ref_board), len(state.camera_names), len(board)
    fr, ca, co = np.meshgrid(np.arange(F), np.arange(C), np.arange(K), indexing="ij")
    obs = Observations(fr.ravel(), ca.ravel(), co.ravel(), np.zeros((fr.size, 2)), board, tuple(f"board{f}" for f in range(F)))
    ev = evaluate(state, T_ref_board, obs, None)
    px = ev.px
    ok = ev.valid.copy()
    for c in range(C):
        Kc = state.intrinsics[c]
        s = obs.camera == c
        ok[s] &= Kc.in_image(px[s], margin_px)
    if noise_px > 0:
        px = px + (rng or np.random.default_rng(0)).normal(0, noise_px, px.shape)
    return Observations(obs.frame[ok], obs.camera[ok], obs.corner[ok], px[ok], board, obs.frame_labels)


def whole_boards(obs: Observations, n_corners: int, n_cameras: int) -> Observations:
    """``obs`` without the (board pose, camera) views that miss any of the ``n_corners`` corners: the
    detector finds whole boards only."""
    key = obs.frame * n_cameras + obs.camera
    ids, counts = np.unique(key, return_counts=True)
    return obs.subset(np.isin(key, ids[counts == n_corners]))
