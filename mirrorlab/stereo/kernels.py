"""Compiled per-pixel triangulation of a disparity map (numba), the fast path of
:func:`mirrorlab.stereo.depth.triangulate_disparity` for whole panoramas.

``benchmarks/bench_depth.py`` showed the numpy version taking 0.25 s per 2048 x 406 frame (gathers
and temporaries of 0.8 M x 3 floats), 20 times the SGM-free rest of the pipeline.  Same
arithmetic (float64 inside), one pass per pixel.  ``available()`` is False without numba.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba as _nb

    _pnjit = _nb.njit(cache=True, parallel=True, fastmath=False)
    _prange = _nb.prange
    _HAVE = True
except ImportError:  # pragma: no cover - exercised only without numba
    _HAVE = False
    _prange = range

    def _pnjit(f):
        return f

__all__ = ["available", "triangulated_distance"]


def available() -> bool:
    return _HAVE


@_pnjit
def _kernel(o1, d1, lo_o, lo_d, lo_valid, disp, extra_u, extra_l, c, z, out):  # pragma: no cover - compiled
    H, W = disp.shape
    n = lo_o.shape[0]
    for r in _prange(H):
        for k in range(W):
            dd = disp[r, k]
            out[r, k] = np.nan
            if not (dd == dd):
                continue
            vl = r - dd + extra_l
            v0 = int(math.floor(vl))
            if v0 < 0:
                v0 = 0
            if v0 > n - 2:
                v0 = n - 2
            w = vl - v0
            if w < 0.0:
                w = 0.0
            if w > 1.0:
                w = 1.0
            if not (lo_valid[v0, k] and lo_valid[v0 + 1, k]):
                continue
            ru = r + extra_u
            a = b = cc = e1 = e2 = 0.0
            p1 = np.empty(3)
            q1 = np.empty(3)
            p2 = np.empty(3)
            q2 = np.empty(3)
            for i in range(3):
                p1[i] = o1[ru, k, i]
                q1[i] = d1[ru, k, i]
                p2[i] = lo_o[v0, k, i] * (1.0 - w) + lo_o[v0 + 1, k, i] * w
                q2[i] = lo_d[v0, k, i] * (1.0 - w) + lo_d[v0 + 1, k, i] * w
            for i in range(3):
                wv = p1[i] - p2[i]
                a += q1[i] * q1[i]
                b += q1[i] * q2[i]
                cc += q2[i] * q2[i]
                e1 += q1[i] * wv
                e2 += q2[i] * wv
            den = a * cc - b * b
            if not den > 1e-12:
                continue
            t1 = (b * e2 - cc * e1) / den
            t2 = (a * e2 - b * e1) / den
            m = np.empty(3)
            for i in range(3):
                m[i] = 0.5 * (p1[i] + t1 * q1[i] + p2[i] + t2 * q2[i]) - c[i]
            h = m[0] * z[0] + m[1] * z[1] + m[2] * z[2]
            s = 0.0
            for i in range(3):
                x = m[i] - h * z[i]
                s += x * x
            out[r, k] = math.sqrt(s)


def triangulated_distance(exp_upper, exp_lower, disparity: np.ndarray) -> np.ndarray:
    """Horizontal distance (mm) ``(H, W)`` from the upper panorama's axis of the closest approach of
    the rays of upper pixel ``(u, v)`` and lower pixel ``(u, v - d)``; NaN where there is no match."""
    d = np.ascontiguousarray(disparity, np.float64)
    out = np.empty(d.shape, np.float64)
    T = exp_upper.T_rig_pano
    _kernel(exp_upper.ray_origin, exp_upper.ray_direction, exp_lower.ray_origin, exp_lower.ray_direction,
            exp_lower.valid, d, int(exp_upper.extra_top), int(exp_lower.extra_top),
            np.ascontiguousarray(T[:3, 3], np.float64), np.ascontiguousarray(T[:3, 2], np.float64), out)
    return out
