"""Compiled forward projection (numba) for the rotationally parametrised calibration models.

The same algorithm as :func:`mirrorlab.geometry.projection.project_points` -- a radius search along
the point's azimuth (or a warm start), then damped Newton on the optical path length, then the
pinhole with OpenCV distortion -- written point by point so numba compiles it to a parallel loop.
Models: :class:`~mirrorlab.surfaces.hyperbolas.InterpolatedHyperbolas` (``hyperbola:N``) and
:class:`~mirrorlab.surfaces.polynomial.EvenPolynomial` (``poly:K``).  Other models use the numpy
path.  ``available()`` is False when numba is missing; nothing else depends on it.
Units: mm, rad, px; all arrays ``(N, 3)`` / ``(N, 2)``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["available", "project_points_compiled", "supports"]

try:  # optional: the numpy path is always there
    import numba as _nb

    _njit = _nb.njit(cache=True, fastmath=False)
    _pnjit = _nb.njit(cache=True, parallel=True, fastmath=False)
    _prange = _nb.prange
except ImportError:  # pragma: no cover - exercised only without numba
    _nb = None


def available() -> bool:
    return _nb is not None


def supports(surface) -> bool:
    from ..surfaces.hyperbolas import InterpolatedHyperbolas
    from ..surfaces.polynomial import EvenPolynomial

    return available() and isinstance(surface, (InterpolatedHyperbolas, EvenPolynomial))


def _model_arrays(surface):
    """(kind, params float array): kind 0 = hyperbolas as Fourier series of a and b, 1 = even polynomial."""
    from ..surfaces.hyperbolas import InterpolatedHyperbolas

    if isinstance(surface, InterpolatedHyperbolas):
        out = [surface.r0]
        for f in (np.asarray(surface.a), np.asarray(surface.b)):
            n = len(f)
            c = np.fft.rfft(f) / n
            M = n // 2
            co = np.zeros(M + 1)
            si = np.zeros(M + 1)
            co[0] = f.mean()
            for m in range(1, M + 1):
                nyq = n % 2 == 0 and m == n // 2
                co[m] = (1.0 if nyq else 2.0) * c[m].real
                si[m] = 0.0 if nyq else -2.0 * c[m].imag
            out += [M] + list(co) + list(si)
        return 0, np.array(out, float)
    e = np.array([1] + [2 * j for j in range(1, surface.k + 1)], float)
    return 1, np.concatenate([[surface.r_scale, len(e)], e, np.asarray(surface.coeffs, float)])


if _nb is not None:

    @_njit
    def _series(p, off, phi):
        M = int(p[off])
        f, f1, f2 = p[off + 1], 0.0, 0.0
        for m in range(1, M + 1):
            a, b = p[off + 1 + m], p[off + 2 + M + m]
            cm, sm = math.cos(m * phi), math.sin(m * phi)
            f += a * cm + b * sm
            f1 += m * (-a * sm + b * cm)
            f2 -= m * m * (a * cm + b * sm)
        return f, f1, f2, off + 2 + 2 * M + 1

    @_njit
    def _polar(kind, p, r, phi):
        """z, z_r, z_phi, z_rr, z_rphi, z_phiphi at (r, phi)."""
        if kind == 0:
            r0 = p[0]
            a, a1, a2, nxt = _series(p, 1, phi)
            b, b1, b2, _ = _series(p, nxt, phi)
            u = r - r0
            q = math.sqrt(u * u + a * a)
            g = 1.0 - q / a
            q_r, q_a = u / q, a / q
            g_r = -q_r / a
            g_a = -q_a / a + q / (a * a)
            q3 = q * q * q
            q_rr, q_ra, q_aa = a * a / q3, -u * a / q3, u * u / q3
            g_rr = -q_rr / a
            g_ra = -q_ra / a + q_r / (a * a)
            g_aa = -q_aa / a + 2 * q_a / (a * a) - 2 * q / (a * a * a)
            z = b * g
            return (z, b * g_r, b1 * g + b * g_a * a1, b * g_rr, b1 * g_r + b * g_ra * a1,
                    b2 * g + 2 * b1 * g_a * a1 + b * (g_aa * a1 * a1 + g_a * a2))
        s = p[0]
        n = int(p[1])
        rho = r / s
        z = zr = zrr = 0.0
        for j in range(n):
            e = p[2 + j]
            c = p[2 + n + j]
            z += c * rho ** e
            zr += c * e * rho ** (e - 1.0)
            if e >= 2.0:
                zrr += c * e * (e - 1.0) * rho ** (e - 2.0)
        return z, zr / s, 0.0, zrr / (s * s), 0.0, 0.0

    @_njit
    def _cart(kind, p, x, y):
        r = math.hypot(x, y)
        if r < 1e-9:
            r = 1e-9
        phi = math.atan2(y, x)
        z, zr, zp, zrr, zrp, zpp = _polar(kind, p, r, phi)
        c, s = math.cos(phi), math.sin(phi)
        ir = 1.0 / r
        zx = c * zr - s * zp * ir
        zy = s * zr + c * zp * ir
        zxx = c * c * zrr - 2 * s * c * ir * zrp + s * s * ir * ir * zpp + s * s * ir * zr + 2 * s * c * ir * ir * zp
        zyy = s * s * zrr + 2 * s * c * ir * zrp + c * c * ir * ir * zpp + c * c * ir * zr - 2 * s * c * ir * ir * zp
        zxy = (s * c * zrr + (c * c - s * s) * ir * zrp - s * c * ir * ir * zpp - s * c * ir * zr
               - (c * c - s * s) * ir * ir * zp)
        return z, zx, zy, zxx, zxy, zyy

    @_njit
    def _solve_one(kind, p, cx_, cy_, cz_, X, Y, Z, x, y, r_lo, r_hi, tol, max_iter):
        lim = max(1.0, 0.05 * r_hi)
        for _ in range(max_iter):
            z, zx, zy, zxx, zxy, zyy = _cart(kind, p, x, y)
            v1x, v1y, v1z = x - cx_, y - cy_, z - cz_
            v2x, v2y, v2z = x - X, y - Y, z - Z
            d1 = math.sqrt(v1x * v1x + v1y * v1y + v1z * v1z)
            d2 = math.sqrt(v2x * v2x + v2y * v2y + v2z * v2z)
            u1x, u1y, u1z = v1x / d1, v1y / d1, v1z / d1
            u2x, u2y, u2z = v2x / d2, v2y / d2, v2z / d2
            sx, sy, sz = u1x + u2x, u1y + u2y, u1z + u2z
            gx = sx + sz * zx
            gy = sy + sz * zy
            # a^T [(I - u1 u1^T)/d1 + (I - u2 u2^T)/d2] b with P_x = (1, 0, zx), P_y = (0, 1, zy)
            px1 = u1x + u1z * zx
            py1 = u1y + u1z * zy
            px2 = u2x + u2z * zx
            py2 = u2y + u2z * zy
            axx = 1 + zx * zx
            axy = zx * zy
            ayy = 1 + zy * zy
            hxx = (axx - px1 * px1) / d1 + (axx - px2 * px2) / d2 + sz * zxx
            hxy = (axy - px1 * py1) / d1 + (axy - px2 * py2) / d2 + sz * zxy
            hyy = (ayy - py1 * py1) / d1 + (ayy - py2 * py2) / d2 + sz * zyy
            det = hxx * hyy - hxy * hxy
            if det > 0 and hxx > 0:
                stx = -(hyy * gx - hxy * gy) / det
                sty = -(-hxy * gx + hxx * gy) / det
            else:
                stx, sty = -gx, -gy
            n = math.hypot(stx, sty)
            if n > lim:
                stx *= lim / n
                sty *= lim / n
            x += stx
            y += sty
            if n < tol * max(1.0, r_hi):
                return x, y, True
            if not math.isfinite(n):
                return x, y, False
        return x, y, False

    @_njit
    def _central_start(kind, p, zf, Xi, Yi, Zi, r_lo, r_hi):
        """Where the line from the viewpoint (0, 0, zf) to the point meets the surface (Newton on t)."""
        rX = math.hypot(Xi, Yi)
        phi = math.atan2(Yi, Xi)
        t = 0.5 * (r_lo + r_hi) / max(rX, 1e-9)
        for _ in range(8):
            r = t * rX
            z, zr = _polar(kind, p, r, phi)[:2]
            f = zf + t * (Zi - zf) - z
            df = (Zi - zf) - zr * rX
            if df == 0.0:
                break
            dt = f / df
            t -= dt
            if abs(dt) * rX < 1e-6:
                break
        r = min(max(t * rX, r_lo), r_hi)
        return r * math.cos(phi), r * math.sin(phi)

    @_pnjit
    def _project(kind, p, C, R, X, start, use_start, r_lo, r_hi, n_search, tol, max_iter, K, dist, out, conv, refl, zf):
        N = X.shape[0]
        for i in _prange(N):
            Xi, Yi, Zi = X[i, 0], X[i, 1], X[i, 2]
            if use_start:
                x, y = start[i, 0], start[i, 1]
            elif n_search == 0:
                x, y = _central_start(kind, p, zf, Xi, Yi, Zi, r_lo, r_hi)
            else:
                phi = math.atan2(Yi, Xi)
                c, s = math.cos(phi), math.sin(phi)
                best, rb = 1e300, r_lo
                for k in range(n_search):
                    r = r_lo + (r_hi - r_lo) * k / (n_search - 1)
                    z = _polar(kind, p, r, phi)[0]
                    px_, py_ = r * c, r * s
                    L = (math.sqrt((px_ - C[0]) ** 2 + (py_ - C[1]) ** 2 + (z - C[2]) ** 2)
                         + math.sqrt((px_ - Xi) ** 2 + (py_ - Yi) ** 2 + (z - Zi) ** 2))
                    if L < best:
                        best, rb = L, r
                x, y = rb * c, rb * s
            x, y, ok = _solve_one(kind, p, C[0], C[1], C[2], Xi, Yi, Zi, x, y, r_lo, r_hi, tol, max_iter)
            z, zx, zy = _cart(kind, p, x, y)[:3]
            r = math.hypot(x, y)
            # both points in front of the surface
            nz = 1.0 / math.sqrt(1 + zx * zx + zy * zy)
            nx, ny = -zx * nz, -zy * nz
            f1 = (C[0] - x) * nx + (C[1] - y) * ny + (C[2] - z) * nz
            f2 = (Xi - x) * nx + (Yi - y) * ny + (Zi - z) * nz
            ok = ok and r >= r_lo - 1e-9 and r <= r_hi + 1e-9 and f1 > 0 and f2 > 0
            refl[i, 0], refl[i, 1], refl[i, 2] = x, y, z
            conv[i] = ok
            # camera: p_cam = R^T (P - C)
            dx, dy, dz = x - C[0], y - C[1], z - C[2]
            qx = R[0, 0] * dx + R[1, 0] * dy + R[2, 0] * dz
            qy = R[0, 1] * dx + R[1, 1] * dy + R[2, 1] * dz
            qz = R[0, 2] * dx + R[1, 2] * dy + R[2, 2] * dz
            xn, yn = qx / qz, qy / qz
            r2 = xn * xn + yn * yn
            rad = 1 + dist[0] * r2 + dist[1] * r2 * r2 + dist[4] * r2 * r2 * r2
            xd = xn * rad + 2 * dist[2] * xn * yn + dist[3] * (r2 + 2 * xn * xn)
            yd = yn * rad + dist[2] * (r2 + 2 * yn * yn) + 2 * dist[3] * xn * yn
            if ok:
                out[i, 0] = K[0] * xd + K[2]
                out[i, 1] = K[1] * yd + K[3]
            else:
                out[i, 0] = np.nan
                out[i, 1] = np.nan


def project_points_compiled(surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray, r_range,
                            start_xy: np.ndarray | None = None, n_search: int = 0, tol: float = 1e-12,
                            max_iter: int = 30):
    """Pixels ``(N, 2)`` (NaN where not converged), reflection points ``(N, 3)`` and the converged mask.

    Same contract as :func:`~mirrorlab.geometry.projection.project_points` (numpy), for the models
    :func:`supports` accepts.  Start: ``start_xy`` (warm), else ``n_search > 0`` radii along the
    azimuth (as the numpy path), else (default) the central approximation: the surface point on
    the line from the effective viewpoint to the world point; the viewpoint is the axis point
    closest (least squares) to the reflected rays of 64 sample points of the band.
    """
    if not supports(surface):
        raise TypeError(f"no compiled kernel for surface kind {surface.kind!r}")
    kind, p = _model_arrays(surface)
    X = np.ascontiguousarray(np.asarray(x_mirror, float).reshape(-1, 3))
    N = len(X)
    out = np.empty((N, 2))
    conv = np.empty(N, np.bool_)
    refl = np.empty((N, 3))
    st = np.zeros((N, 2)) if start_xy is None else np.ascontiguousarray(np.asarray(start_xy, float).reshape(N, 2))
    K = np.array([camera.fx, camera.fy, camera.cx, camera.cy], float)
    zf = _viewpoint_z(surface, T_mirror_cam[:3, 3], r_range)
    _project(kind, p, np.ascontiguousarray(T_mirror_cam[:3, 3]), np.ascontiguousarray(T_mirror_cam[:3, :3]), X, st,
             start_xy is not None, float(r_range[0]), float(r_range[1]), int(n_search), float(tol), int(max_iter),
             K, np.array(camera.dist, float), out, conv, refl, float(zf))
    return out, refl, conv


def _viewpoint_z(surface, c: np.ndarray, r_range) -> float:
    """Axis height (mm) closest to the rays the camera at ``c`` sees reflected by the band."""
    r = np.linspace(r_range[0], r_range[1], 8)
    phi = 2 * np.pi * np.arange(8) / 8
    R, P = np.meshgrid(r, phi, indexing="ij")
    pts = surface.point(R, P).reshape(-1, 3)
    n = surface.normal(R, P).reshape(-1, 3)
    d = pts - c
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    refl = d - 2 * np.sum(d * n, axis=1, keepdims=True) * n   # reflected direction (outgoing)
    # closest point (0, 0, z) to the backward extensions pts - s refl: minimise distance over z
    A, b = 0.0, 0.0
    ez = np.array([0.0, 0.0, 1.0])
    for o, u in zip(pts, refl):
        Pm = np.eye(3) - np.outer(u, u)
        A += ez @ Pm @ ez
        b += ez @ Pm @ o
    return float(b / A)
