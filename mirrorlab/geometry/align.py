"""Rigid alignment of point sets (pure numpy)."""

from __future__ import annotations

import numpy as np

__all__ = ["kabsch"]


def kabsch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, float]:
    """Rigid ``T`` (4x4) with ``B ~ T A`` for points ``A, B`` ``(N, 3)`` (rows are points), least squares,
    no reflection; and the RMS distance (same unit as the points)."""
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cb - R @ ca
    return T, float(np.sqrt(np.mean(np.sum((A @ R.T + T[:3, 3] - B) ** 2, 1))))
