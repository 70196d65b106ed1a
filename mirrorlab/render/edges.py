"""Edge spread of a rendered board: the image sampled across the square edges (exact projection).

Used to measure the blur of rough chrome (``benchmarks/realism_blur.py``, ``tests/test_realism.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["edge_profiles", "rise_10_90"]


def _bilinear(img: np.ndarray, p: np.ndarray) -> np.ndarray:
    import cv2

    m = p.astype(np.float32)
    return cv2.remap(img.astype(np.float32), m[:, 0][None], m[:, 1][None], cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)[0]


def edge_profiles(rr, camera: str, spec, T_world_board: np.ndarray, grey: np.ndarray, visible: np.ndarray, *,
                  n: int = 201, half: float = 0.45) -> list[tuple[np.ndarray, np.ndarray]]:
    """(signed image distance px, grey value) along the board line through the middle of each interior
    square edge whose two end corners are visible, perpendicular to it, +-``half`` squares."""
    from ..frames import apply_T, invert_T
    from ..geometry.projection import project_points

    cam = rr.cameras[camera]
    mir = rr.mirrors[cam.mirror]
    s = spec.square_mm
    T_mb = invert_T(mir.T_world_mirror) @ T_world_board
    t = np.linspace(-half * s, half * s, n)
    out = []
    vis = visible.reshape(spec.rows, spec.cols)
    for i in range(spec.rows):
        for j in range(spec.cols):
            for di, dj in ((0, 1), (1, 0)):
                i2, j2 = i + di, j + dj
                if i2 >= spec.rows or j2 >= spec.cols or not (vis[i, j] and vis[i2, j2]):
                    continue
                mid = np.array([(j + j2) / 2 * s, (i + i2) / 2 * s, 0.0])
                across = np.array([di, dj, 0.0], float)        # perpendicular to the edge, in the board plane
                pts = mid + t[:, None] * across
                px, refl = project_points(mir.surface, cam.intrinsics, rr.T_mirror_cam(camera), apply_T(T_mb, pts), mir.r_stereo)
                if not np.all(refl.converged):
                    continue
                step = np.linalg.norm(np.diff(px, axis=0), axis=1)
                arc = np.concatenate([[0.0], np.cumsum(step)])
                arc -= arc[n // 2]
                v = _bilinear(grey, px)
                if np.all(np.isfinite(v)):
                    out.append((arc, v))
    return out


def rise_10_90(arc: np.ndarray, v: np.ndarray) -> float:
    """10-90 % rise distance (px) of an edge profile, normalised between its plateaus (outer fifths)."""
    k = max(3, len(v) // 5)
    a, b = np.median(v[:k]), np.median(v[-k:])
    if abs(b - a) < 1e-6:
        return float("nan")
    y = (v - a) / (b - a)
    # distance between the outermost crossings of 0.1 and 0.9 around the edge (monotone envelope)
    ym = np.maximum.accumulate(y)
    x10 = np.interp(0.1, ym, arc)
    x90 = np.interp(0.9, ym, arc)
    return float(x90 - x10)
