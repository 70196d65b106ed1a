"""Rays against mirror surfaces: intersection and reflection (pure array code).

All inputs in the mirror frame (mm), vectorised over leading dimensions
``(...,)``.  Directions need not be unit length unless stated.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..surfaces.base import Surface

__all__ = ["reflect", "RayHit", "intersect_surface", "closest_distance_to_point", "ray_midpoints"]


def reflect(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Mirror-reflect directions ``d`` ``(..., 3)`` about unit normals ``n`` ``(..., 3)``."""
    return d - 2.0 * np.sum(d * n, axis=-1, keepdims=True) * n


class RayHit(NamedTuple):
    """Result of :func:`intersect_surface`; all ``(...,)`` or ``(..., 3)``."""

    t: np.ndarray          # ray parameter of the hit (mm if d is unit)
    point: np.ndarray      # p_mirror of the hit (..., 3)
    normal: np.ndarray     # unit surface normal there (..., 3)
    converged: np.ndarray  # bool: |residual| <= tol within max_iter
    residual: np.ndarray   # z(t) - s(x(t), y(t)) at the returned t (mm)


def intersect_surface(
    surface: Surface,
    origin: np.ndarray,
    direction: np.ndarray,
    t0: np.ndarray | None = None,
    tol: float = 1e-12,
    max_iter: int = 50,
) -> RayHit:
    """First-order-safe Newton solve of ``o_z + t d_z = s(o_xy + t d_xy)`` for ``t``.

    ``origin``, ``direction`` ``(..., 3)`` in the mirror frame (mm).  The start
    ``t0`` defaults to the hit of the plane ``z = 0`` (the vertex plane).  Steps
    are limited to 10 % of the distance already covered plus 1 mm so that a
    poor start cannot jump to the far side of a strongly curved surface.
    Returns a :class:`RayHit`; rays that miss or do not converge have
    ``converged == False`` (not an exception).
    """
    o = np.asarray(origin, dtype=float)
    d = np.asarray(direction, dtype=float)
    o, d = np.broadcast_arrays(o, d)
    if t0 is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(np.abs(d[..., 2]) > 1e-15, -o[..., 2] / d[..., 2], 0.0)
    else:
        t = np.broadcast_to(np.asarray(t0, float), o.shape[:-1]).copy()
    t = np.where(np.isfinite(t), t, 0.0)
    done = np.zeros(t.shape, dtype=bool)
    g = np.full(t.shape, np.inf)
    for _ in range(max_iter):
        p = o + t[..., None] * d
        z, zx, zy = surface.derivatives_xy(p[..., 0], p[..., 1], order=1)
        g = p[..., 2] - z
        gp = d[..., 2] - zx * d[..., 0] - zy * d[..., 1]
        done = np.abs(g) <= tol
        if np.all(done):
            break
        with np.errstate(divide="ignore", invalid="ignore"):
            step = np.where(np.abs(gp) > 1e-300, -g / gp, 0.0)
        lim = 0.1 * np.abs(t) + 1.0
        step = np.clip(step, -lim, lim)
        t = np.where(done, t, t + step)
    p = o + t[..., None] * d
    z, zx, zy = surface.derivatives_xy(p[..., 0], p[..., 1], order=1)
    g = p[..., 2] - z
    n = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    conv = (np.abs(g) <= max(tol, 1e-9)) & np.isfinite(t)
    return RayHit(t, p, n, conv, g)


def closest_distance_to_point(origin: np.ndarray, direction: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Distance (mm) from point(s) ``q`` ``(..., 3)`` to the lines ``origin + s direction``."""
    d = direction / np.linalg.norm(direction, axis=-1, keepdims=True)
    w = q - origin
    return np.linalg.norm(w - np.sum(w * d, axis=-1, keepdims=True) * d, axis=-1)


def ray_midpoints(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Midpoints ``(N, 3)`` of the closest approach of ray pairs ``o + t d`` (mm), and the ray
    parameters ``t1``, ``t2`` ``(N,)`` (NaN for parallel rays); a triangulation."""
    w = o1 - o2
    a, b, c = np.sum(d1 * d1, 1), np.sum(d1 * d2, 1), np.sum(d2 * d2, 1)
    dd, e = np.sum(d1 * w, 1), np.sum(d2 * w, 1)
    den = a * c - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = den > 1e-12
        t1 = np.where(ok, (b * e - c * dd) / den, np.nan)
        t2 = np.where(ok, (a * e - b * dd) / den, np.nan)
    return 0.5 * (o1 + t1[:, None] * d1 + o2 + t2[:, None] * d2), t1, t2
