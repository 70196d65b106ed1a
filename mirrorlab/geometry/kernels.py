"""Compiled (numba) reflection-point solve: :func:`mirrorlab.geometry.projection.reflection_points`
point by point, for the paths that solve for very many points (the model-based panorama
expansion: 0.8 M pixels per camera at 2048 px width).

Same algorithm, and its rules are taken from :mod:`~mirrorlab.geometry.projection`, not restated:

* start: the radii of :func:`~.projection.search_radii` along the world point's azimuth about the
  mirror axis, picked by the rule of :func:`~.projection.start_index` (the best interior local
  minimum of the optical path, else its global minimum); or a warm start ``start_xy``, whose
  failures are solved again from that search;
* damped Newton on the optical path, step limit :func:`~.projection.newton_step_limit`, stop
  when a step is shorter than :func:`~.projection.newton_stop_length` or not finite, at most
  ``max_iter`` steps;
* acceptance: stopped, radius within ``r_range`` +- ``RANGE_SLACK_MM``, both points in front of
  the surface, path gradient below ``GRADIENT_TOL``.

The result is the numpy result up to rounding (operation order, numba's libm against numpy's
vectorised ``sin``/``cos``/``arctan2``): reflection points agree to ~1e-12 mm and the converged
masks agree except for a point within rounding of an acceptance bound (``tests/test_kernels.py``).

Surfaces: :class:`~mirrorlab.surfaces.hyperbolas.InterpolatedHyperbolas`,
:class:`~mirrorlab.surfaces.polynomial.EvenPolynomial`, :class:`~mirrorlab.surfaces.polynomial.PolyFourier`,
:class:`~mirrorlab.surfaces.design.DesignSurface`, and a
:class:`~mirrorlab.surfaces.heightfield.HeightField` on one of them (or on none): every calibration
model and every ground-truth surface.  :func:`encode_surface` packs one into a float64 array
(layout in its docstring); :func:`supports` is False for anything else (also for subclasses) and
when numba is missing, and callers then use the numpy code.

Adding a compiled projection Jacobian (what the calibration needs) beside this: the per-point
routines are its parts.  ``_solve_point`` gives one point's reflection point ``(x, y)`` and whether
it is accepted; ``_sag_xy(p, x, y)`` the sag and its first and second Cartesian derivatives;
``_path_terms(p, x, y, c, X)`` the path's gradient and Hessian ``H`` with the unit vectors ``u1``,
``u2`` and distances ``d1``, ``d2`` -- every quantity of :func:`~.projection.project_points_jacobian`
but the camera's and the parameters'.  A ``_jacobian_points`` kernel (a ``prange`` loop like
``_solve_points``) would, per point, call ``_solve_point``, then ``_path_terms`` at the solution,
and form ``A_i = (I - u_i u_i^T) / d_i``, ``dy/dX = H^-1 P_y A2``, ``dy/dc = H^-1 P_y A1`` as that
docstring does; add a per-point pinhole-with-distortion Jacobian, and for ``d px / d theta`` a
per-kind ``_sag_param_derivatives(p, x, y, dz, dzx, dzy)`` over the layout of :func:`encode_surface`
(the sag is linear in the parameters of the polynomial, poly-Fourier and height-field kinds; the
hyperbolas' ``a_k``, ``b_k`` enter through the series weights by the chain rule of ``_analytic``).
Test it against the numpy Jacobian as ``tests/test_kernels.py`` tests this solve.

Units: mm, rad; arrays ``(N, 3)`` / ``(N, 2)``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from .reflection_rules import (GRADIENT_TOL, RANGE_SLACK_MM, ProjectionJacobian, Reflection, newton_step_limit,
                               newton_stop_length, search_radii)

__all__ = ["available", "supports", "encode_surface", "reflection_points", "start_index", "projection_jacobian",
           "projection_jacobian_sparse", "SparseProjectionJacobian"]

try:  # optional: the numpy path is always there
    import numba as _nb

    _njit = _nb.njit(cache=True, fastmath=False)
    _pnjit = _nb.njit(cache=True, parallel=True, fastmath=False)
    _prange = _nb.prange
except ImportError:  # pragma: no cover - exercised only without numba
    _nb = None

# kind codes of encode_surface
_HYPERBOLAS, _POLY, _POLYFOURIER, _DESIGN, _HEIGHTFIELD = 0, 1, 2, 3, 4
_R_AXIS = 1e-9   # as mirrorlab.surfaces.base: the polar form is evaluated at this radius on the axis


def available() -> bool:
    """True when numba is installed."""
    return _nb is not None


def _analytic_types():
    from ..surfaces.design import DesignSurface
    from ..surfaces.hyperbolas import InterpolatedHyperbolas
    from ..surfaces.polynomial import EvenPolynomial, PolyFourier

    return {InterpolatedHyperbolas: _HYPERBOLAS, EvenPolynomial: _POLY, PolyFourier: _POLYFOURIER,
            DesignSurface: _DESIGN}


def supports(surface) -> bool:
    """True when numba is installed and :func:`encode_surface` knows ``surface``'s exact type."""
    from ..surfaces.heightfield import HeightField

    if not available():
        return False
    kinds = _analytic_types()
    if type(surface) is HeightField:
        return surface.base is None or type(surface.base) in kinds
    return type(surface) in kinds


def _series_coefficients(samples) -> list[float]:
    """``[M, a_0..a_M, b_0..b_M]``: the trigonometric interpolant of
    :func:`~mirrorlab.surfaces.hyperbolas.periodic_series`, ``f = a_0 + sum a_m cos m phi + b_m sin m phi``."""
    f = np.asarray(samples, float)
    n = len(f)
    M = n // 2
    co, si = np.zeros(M + 1), np.zeros(M + 1)
    co[0] = f.mean()
    if n > 1:
        c = np.fft.rfft(f) / n
        for m in range(1, M + 1):
            nyq = n % 2 == 0 and m == n // 2
            co[m] = (1.0 if nyq else 2.0) * c[m].real
            si[m] = 0.0 if nyq else -2.0 * c[m].imag
    return [float(M)] + list(co) + list(si)


def _encode_analytic(s) -> list[float]:
    from ..surfaces.polynomial import even_exponents

    kind = _analytic_types()[type(s)]
    if kind == _HYPERBOLAS:
        return [kind, s.r0] + _series_coefficients(s.a) + _series_coefficients(s.b)
    if kind in (_POLY, _POLYFOURIER):
        e = even_exponents(s.k)
        out = [kind, s.r_scale, len(e)] + list(e) + list(s.coeffs)
        if kind == _POLYFOURIER:
            out += [s.n_harmonics, s.fourier_radial_degree] + list(s.fourier)
        return out
    pr = s.profile
    if pr.has_rim:
        zj, sj, _ = (float(v) for v in pr.hyperbola_derivs(np.array(pr.rim_junction_radius)))
        rim = [1.0, pr.rim_junction_radius, zj, sj, pr.rim_c2]
    else:
        rim = [0.0, 0.0, 0.0, 0.0, 0.0]
    return [kind, pr.a, pr.b, pr.r0] + rim


def encode_surface(surface) -> np.ndarray:
    """One float64 array for the compiled code (raises ``TypeError`` where :func:`supports` is False).

    Layout, from offset ``o`` (``p[o]`` the kind code):

    * hyperbolas ``[0, r0, Ma, a_0..a_Ma, a'_0..a'_Ma, Mb, ...]``: the cosine and sine coefficients of
      ``a(phi)`` and ``b(phi)`` (:func:`_series_coefficients`);
    * even polynomial ``[1, r_scale, n, e_1..e_n, c_1..c_n]``; poly-Fourier the same with kind 2 and
      ``[M, J, fourier (M * J * 2)]`` appended;
    * design ``[3, a, b, r0, has_rim, r_junction, z_junction, slope_junction, c2]``;
    * height field ``[4, r_min, r_max, n_r, n_phi, has_base, C ((n_r + 2) * n_phi, row-major, the
      B-spline coefficients with their ghost rows)]``, followed by its base's block.
    """
    from ..surfaces.heightfield import HeightField

    if not supports(surface):
        raise TypeError(f"no compiled reflection solve for surface {surface!r}")
    if type(surface) is HeightField:
        n_r, n_phi = surface.shape
        head = [_HEIGHTFIELD, surface.r_min, surface.r_max, n_r, n_phi, 0.0 if surface.base is None else 1.0]
        tail = [] if surface.base is None else _encode_analytic(surface.base)
        return np.concatenate([np.array(head, float), np.ascontiguousarray(surface._coeffs, float).ravel(),
                               np.array(tail, float)])
    return np.array(_encode_analytic(surface), float)


if _nb is not None:

    @_njit
    def _series(p, off, phi):
        """Trigonometric series at ``off`` and its two phi-derivatives; also the offset after it."""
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
    def _powers(rho, e):
        """``rho^e`` and its first two derivatives (zero below exponents 1 and 2) for an integer
        ``e >= 0`` (every model's exponents are): products, not ``pow``, which dominated otherwise."""
        p0 = rho ** e
        p1 = e * rho ** (e - 1) if e >= 1 else 0.0
        p2 = e * (e - 1) * rho ** (e - 2) if e >= 2 else 0.0
        return p0, p1, p2

    @_njit
    def _analytic(p, o, r, phi):
        """z, z_r, z_phi, z_rr, z_rphi, z_phiphi of the analytic block at ``o``."""
        kind = int(p[o])
        if kind == 0:
            r0 = p[o + 1]
            a, a1, a2, nxt = _series(p, o + 2, phi)
            b, b1, b2, _ = _series(p, nxt, phi)
            u = r - r0
            q = math.sqrt(u * u + a * a)
            g = 1.0 - q / a
            q_r, q_a = u / q, a / q
            g_r = -q_r / a
            g_a = -q_a / a + q / (a * a)
            q3 = q ** 3
            q_rr, q_ra, q_aa = a * a / q3, -u * a / q3, u * u / q3
            g_rr = -q_rr / a
            g_ra = -q_ra / a + q_r / (a * a)
            g_aa = -q_aa / a + 2 * q_a / (a * a) - 2 * q / a ** 3
            return (b * g, b * g_r, b1 * g + b * g_a * a1, b * g_rr, b1 * g_r + b * g_ra * a1,
                    b2 * g + 2 * b1 * g_a * a1 + b * (g_aa * a1 * a1 + g_a * a2))
        if kind == 3:
            a, b, r0 = p[o + 1], p[o + 2], p[o + 3]
            if p[o + 4] != 0.0 and r < p[o + 5]:
                u = r - p[o + 5]
                c2 = p[o + 8]
                return p[o + 6] + p[o + 7] * u + c2 * u * u, p[o + 7] + 2.0 * c2 * u, 0.0, 2.0 * c2, 0.0, 0.0
            u = r - r0
            q = math.sqrt(u * u + a * a)
            k = b / a
            return b - k * q, -k * u / q, 0.0, -k * a * a / q ** 3, 0.0, 0.0
        # even polynomial, and poly-Fourier
        s = p[o + 1]
        n = int(p[o + 2])
        rho = r / s
        z = zr = zrr = 0.0
        for j in range(n):
            c = p[o + 3 + n + j]
            p0, p1, p2 = _powers(rho, int(p[o + 3 + j]))
            z += p0 * c
            zr += p1 * c
            zrr += p2 * c
        zr /= s
        zrr /= s * s
        zp = zrp = zpp = 0.0
        if kind == 2:
            f = o + 3 + 2 * n
            M, J = int(p[f]), int(p[f + 1])
            for m in range(1, M + 1):
                cm, sm = math.cos(m * phi), math.sin(m * phi)
                A = B = A1 = B1 = A2 = B2 = 0.0
                for l in range(1, J + 1):
                    p0, p1, p2 = _powers(rho, l)
                    k = f + 2 + ((m - 1) * J + (l - 1)) * 2
                    A += p0 * p[k]
                    B += p0 * p[k + 1]
                    A1 += p1 * p[k]
                    B1 += p1 * p[k + 1]
                    A2 += p2 * p[k]
                    B2 += p2 * p[k + 1]
                A1 /= s
                B1 /= s
                A2 /= s * s
                B2 /= s * s
                z += A * cm + B * sm
                zr += A1 * cm + B1 * sm
                zp += m * (-A * sm + B * cm)
                zrr += A2 * cm + B2 * sm
                zrp += m * (-A1 * sm + B1 * cm)
                zpp -= m * m * (A * cm + B * sm)
        return z, zr, zp, zrr, zrp, zpp

    @_njit
    def _basis(t):
        """Uniform cubic B-spline basis at ``t`` and its two derivatives (as the height field's)."""
        t2, t3 = t * t, t * t * t
        u = 1.0 - t
        b0 = ((u * u * u) / 6.0, (3 * t3 - 6 * t2 + 4) / 6.0, (-3 * t3 + 3 * t2 + 3 * t + 1) / 6.0, t3 / 6.0)
        b1 = ((-u * u) / 2.0, (3 * t2 - 4 * t) / 2.0, (-3 * t2 + 2 * t + 1) / 2.0, t2 / 2.0)
        b2 = (u, 3 * t - 2, -3 * t + 1, t)
        return b0, b1, b2

    @_njit
    def _cell(p, r, phi):
        """The grid cell of the height field encoded at 0 holding ``(r, phi)``: radial index and fraction,
        angular index and fraction, the steps ``hr`` (mm) and ``hp`` (rad), the radius clamped to the grid,
        and the grid's shape (the numpy ``HeightField.cells``)."""
        r_min, r_max = p[1], p[2]
        n_r, n_phi = int(p[3]), int(p[4])
        hr = (r_max - r_min) / (n_r - 1)
        hp = 2.0 * math.pi / n_phi
        rc = min(max(r, r_min), r_max)
        u = (rc - r_min) / hr
        i = min(max(int(math.floor(u)), 0), n_r - 2)
        v = (phi % (2.0 * math.pi)) / hp
        jf = math.floor(v)
        return i, u - i, int(jf) % n_phi, v - jf, hr, hp, rc, n_r, n_phi

    @_njit
    def _polar(p, r, phi):
        """z, z_r, z_phi, z_rr, z_rphi, z_phiphi of the encoded surface at ``(r, phi)``."""
        if int(p[0]) != 4:
            return _analytic(p, 0, r, phi)
        if r != r or phi != phi:   # NaN: no cell to look up (numpy's result is NaN too)
            return math.nan, math.nan, math.nan, math.nan, math.nan, math.nan
        i, tr, j, tp, hr, hp, rc, n_r, n_phi = _cell(p, r, phi)
        br0, br1, br2 = _basis(tr)
        bp0, bp1, bp2 = _basis(tp)
        cols = ((j - 1) % n_phi, j, (j + 1) % n_phi, (j + 2) % n_phi)
        c00 = c10 = c01 = c11 = c20 = c02 = c12 = 0.0
        for k in range(4):
            row = 6 + (i + k) * n_phi
            for l in range(4):
                c = p[row + cols[l]]
                c00 += br0[k] * c * bp0[l]
                c10 += br1[k] * c * bp0[l]
                c01 += br0[k] * c * bp1[l]
                c11 += br1[k] * c * bp1[l]
                c20 += br2[k] * c * bp0[l]
                c02 += br0[k] * c * bp2[l]
                c12 += br1[k] * c * bp2[l]
        dr = r - rc
        zr0 = c10 / hr
        zrp0 = c11 / (hr * hp)
        z = c00 + dr * zr0
        zp = c01 / hp + dr * zrp0
        zrr = c20 / (hr * hr) if r == rc else 0.0        # inside the grid (r not clamped)
        zpp = c02 / (hp * hp) + dr * c12 / (hr * hp * hp)
        if p[5] != 0.0:
            b = _analytic(p, 6 + (n_r + 2) * n_phi, r, phi)
            return z + b[0], zr0 + b[1], zp + b[2], zrr + b[3], zrp0 + b[4], zpp + b[5]
        return z, zr0, zp, zrr, zrp0, zpp

    @_njit
    def _sag_xy(p, x, y):
        """z, z_x, z_y, z_xx, z_xy, z_yy at mirror-frame ``(x, y)``, as ``Surface.derivatives_xy``."""
        r = max(math.hypot(x, y), _R_AXIS)
        phi = math.atan2(y, x)
        z, zr, zp, zrr, zrp, zpp = _polar(p, r, phi)
        c, s = math.cos(phi), math.sin(phi)
        zpr = zp / r if r > _R_AXIS else 0.0
        ir = 1.0 / r
        zxx = c * c * zrr - 2 * s * c * ir * zrp + s * s * ir * ir * zpp + s * s * ir * zr + 2 * s * c * ir * ir * zp
        zyy = s * s * zrr + 2 * s * c * ir * zrp + c * c * ir * ir * zpp + c * c * ir * zr - 2 * s * c * ir * ir * zp
        zxy = (s * c * zrr + (c * c - s * s) * ir * zrp - s * c * ir * ir * zpp - s * c * ir * zr
               - (c * c - s * s) * ir * ir * zp)
        return z, c * zr - s * zpr, s * zr + c * zpr, zxx, zxy, zyy

    @_njit
    def _path_terms(p, x, y, cx, cy, cz, X, Y, Z):
        """Gradient ``(gx, gy)`` and Hessian ``(hxx, hxy, hyy)`` in ``(x, y)`` of the optical path
        ``|P - c| + |P - X|``, with what a Jacobian needs: ``u1``, ``u2`` (unit, from c and X to P),
        ``d1``, ``d2`` and the surface terms ``z, zx, zy, zxx, zxy, zyy``."""
        z, zx, zy, zxx, zxy, zyy = _sag_xy(p, x, y)
        v1x, v1y, v1z = x - cx, y - cy, z - cz
        v2x, v2y, v2z = x - X, y - Y, z - Z
        d1 = math.sqrt(v1x * v1x + v1y * v1y + v1z * v1z)
        d2 = math.sqrt(v2x * v2x + v2y * v2y + v2z * v2z)
        u1 = (v1x / d1, v1y / d1, v1z / d1)
        u2 = (v2x / d2, v2y / d2, v2z / d2)
        sx, sy, sz = u1[0] + u2[0], u1[1] + u2[1], u1[2] + u2[2]
        gx = sx + sz * zx
        gy = sy + sz * zy
        # a^T [(I - u1 u1^T)/d1 + (I - u2 u2^T)/d2] b with P_x = (1, 0, zx), P_y = (0, 1, zy)
        px1, py1 = u1[0] + u1[2] * zx, u1[1] + u1[2] * zy
        px2, py2 = u2[0] + u2[2] * zx, u2[1] + u2[2] * zy
        axx, axy, ayy = 1.0 + zx * zx, zx * zy, 1.0 + zy * zy
        hxx = (axx - px1 * px1) / d1 + (axx - px2 * px2) / d2 + sz * zxx
        hxy = (axy - px1 * py1) / d1 + (axy - px2 * py2) / d2 + sz * zxy
        hyy = (ayy - py1 * py1) / d1 + (ayy - py2 * py2) / d2 + sz * zyy
        return gx, gy, hxx, hxy, hyy, u1, u2, d1, d2, (z, zx, zy, zxx, zxy, zyy)

    @_njit
    def _start_index_row(L):
        """The rule of :func:`mirrorlab.geometry.projection.start_index` on one profile ``L``."""
        n = L.shape[0]
        best, kb = np.inf, -1
        for k in range(1, n - 1):
            if L[k] < L[k - 1] and L[k] <= L[k + 1] and L[k] < best:
                best, kb = L[k], k
        if kb >= 0:
            return kb
        ka = 0   # np.argmin: the first NaN, else the first smallest value
        for k in range(n):
            if L[k] != L[k]:
                return k
            if L[k] < L[ka]:
                ka = k
        return ka

    @_njit
    def _start_indices(L):
        out = np.empty(L.shape[0], np.int64)
        for i in range(L.shape[0]):
            out[i] = _start_index_row(L[i])
        return out

    @_njit
    def _search_start(p, rs, L, cx, cy, cz, X, Y, Z):
        """Start ``(x, y)`` from the radii ``rs`` along the azimuth of ``X`` (``L``: scratch)."""
        phi = math.atan2(Y, X)
        c, s = math.cos(phi), math.sin(phi)
        for k in range(rs.shape[0]):
            r = rs[k]
            z = _polar(p, r, phi)[0]
            px_, py_ = r * c, r * s
            L[k] = (math.sqrt((px_ - cx) ** 2 + (py_ - cy) ** 2 + (z - cz) ** 2)
                    + math.sqrt((px_ - X) ** 2 + (py_ - Y) ** 2 + (z - Z) ** 2))
        r0 = rs[_start_index_row(L)]
        return r0 * c, r0 * s

    @_njit
    def _newton(p, x, y, cx, cy, cz, X, Y, Z, lim, stop, max_iter):
        """Damped Newton from ``(x, y)``: ``x, y, stopped, steps`` (numpy ``_newton``, one point)."""
        for it in range(1, max_iter + 1):
            gx, gy, hxx, hxy, hyy = _path_terms(p, x, y, cx, cy, cz, X, Y, Z)[:5]
            det = hxx * hyy - hxy * hxy
            if det > 0 and hxx > 0:
                sx = -(hyy * gx - hxy * gy) / det
                sy = -(-hxy * gx + hxx * gy) / det
            else:
                sx, sy = -gx, -gy
            n = math.hypot(sx, sy)
            scale = lim / max(n, 1e-300) if n > lim else 1.0
            x += sx * scale
            y += sy * scale
            if n < stop or not math.isfinite(n):
                return x, y, True, it
        return x, y, False, max_iter

    @_njit
    def _accept(p, x, y, cx, cy, cz, X, Y, Z, stopped, r_lo, r_hi, slack, grad_tol, out):
        """Reflection point, normal, gradient into ``out[0:7]``; True where accepted (numpy ``_newton``'s end)."""
        z, zx, zy = _sag_xy(p, x, y)[:3]
        nn = math.sqrt(zx * zx + zy * zy + 1.0)
        nx, ny, nz = -zx / nn, -zy / nn, 1.0 / nn
        d1 = math.sqrt((x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2)
        d2 = math.sqrt((x - X) ** 2 + (y - Y) ** 2 + (z - Z) ** 2)
        sx = (x - cx) / d1 + (x - X) / d2
        sy = (y - cy) / d1 + (y - Y) / d2
        sz = (z - cz) / d1 + (z - Z) / d2
        grad = math.hypot(sx + sz * zx, sy + sz * zy)
        r = math.hypot(x, y)
        front = ((cx - x) * nx + (cy - y) * ny + (cz - z) * nz > 0) and ((X - x) * nx + (Y - y) * ny + (Z - z) * nz > 0)
        out[0], out[1], out[2], out[3], out[4], out[5], out[6] = x, y, z, nx, ny, nz, grad
        return (stopped and r >= r_lo - slack and r <= r_hi + slack and front and math.isfinite(r)
                and grad < grad_tol)

    @_njit
    def _solve_point(p, cx, cy, cz, X, Y, Z, use_start, x0, y0, rs, r_lo, r_hi, lim, stop, max_iter, slack,
                     grad_tol, out):
        """One point: warm Newton from ``(x0, y0)`` (when ``use_start``), else or where that is not
        accepted the search and Newton.  Returns ``x, y, accepted, warm steps, cold steps`` (0: not
        run); ``out[0:7]``: reflection point, normal, gradient."""
        kw = 0
        if use_start:
            x, y, ok, kw = _newton(p, x0, y0, cx, cy, cz, X, Y, Z, lim, stop, max_iter)
            if _accept(p, x, y, cx, cy, cz, X, Y, Z, ok, r_lo, r_hi, slack, grad_tol, out):
                return x, y, True, kw, 0
        x, y = _search_start(p, rs, np.empty(rs.shape[0]), cx, cy, cz, X, Y, Z)
        x, y, ok, kc = _newton(p, x, y, cx, cy, cz, X, Y, Z, lim, stop, max_iter)
        return x, y, _accept(p, x, y, cx, cy, cz, X, Y, Z, ok, r_lo, r_hi, slack, grad_tol, out), kw, kc

    @_pnjit
    def _solve_points(p, C, Xs, start, use_start, rs, r_lo, r_hi, lim, stop, max_iter, slack, grad_tol,
                      res, conv, it_warm, it_cold):
        """``_solve_point`` on every point (``prange``: points are independent, so the result does
        not depend on the thread count)."""
        for i in _prange(Xs.shape[0]):
            x0, y0 = (start[i, 0], start[i, 1]) if use_start else (0.0, 0.0)
            sol = _solve_point(p, C[i, 0], C[i, 1], C[i, 2], Xs[i, 0], Xs[i, 1], Xs[i, 2], use_start, x0, y0, rs,
                               r_lo, r_hi, lim, stop, max_iter, slack, grad_tol, res[i])
            conv[i] = sol[2]
            it_warm[i] = sol[3]
            it_cold[i] = sol[4]


def start_index(L: np.ndarray) -> np.ndarray:
    """The compiled start rule on profiles ``L`` ``(N, n)``: indices ``(N,)`` (for tests against
    :func:`mirrorlab.geometry.projection.start_index`)."""
    return _start_indices(np.ascontiguousarray(L, float))


def _numpy_iterations(steps: np.ndarray, max_iter: int) -> int:
    """The ``iterations`` numpy's vectorised loop reports for per-point step counts (0: not solved)."""
    return int(min(int(steps.max(initial=0)) + 1, max_iter)) if steps.size else 1


def reflection_points(surface, c_mirror: np.ndarray, x_mirror: np.ndarray, r_range: tuple[float, float],
                      n_search: int = 96, tol: float = 1e-12, max_iter: int = 30, start_xy: np.ndarray | None = None,
                      search_range: tuple[float, float] | None = None) -> Reflection:
    """:func:`mirrorlab.geometry.projection.reflection_points`, compiled; the same arguments and result.

    Raises ``TypeError`` for a surface :func:`supports` rejects (the numpy function dispatches here
    only where it accepts).
    """
    p = encode_surface(surface)
    c, x = np.broadcast_arrays(np.asarray(c_mirror, float), np.asarray(x_mirror, float))
    shape = c.shape[:-1]
    C = np.ascontiguousarray(c.reshape(-1, 3))
    X = np.ascontiguousarray(x.reshape(-1, 3))
    N = len(X)
    r_lo, r_hi = float(r_range[0]), float(r_range[1])
    use_start = start_xy is not None
    st = (np.ascontiguousarray(np.broadcast_to(np.asarray(start_xy, float), shape + (2,)).reshape(-1, 2)) if use_start
          else np.zeros((1, 2)))
    rs = np.ascontiguousarray(search_radii(r_range, search_range, n_search))
    res = np.empty((N, 7))
    conv = np.empty(N, np.bool_)
    it_w = np.empty(N, np.int64)
    it_c = np.empty(N, np.int64)
    _solve_points(p, C, X, st, use_start, rs, r_lo, r_hi, float(newton_step_limit(r_hi)),
                  float(newton_stop_length(tol, r_hi)), int(max_iter), float(RANGE_SLACK_MM), float(GRADIENT_TOL),
                  res, conv, it_w, it_c)
    if use_start:
        bad = it_c > 0
        its = _numpy_iterations(it_w, max_iter)
        if bad.any():
            its = max(its, _numpy_iterations(it_c[bad], max_iter))
    else:
        its = _numpy_iterations(it_c, max_iter)
    return Reflection(res[:, 0:3].reshape(shape + (3,)), res[:, 3:6].reshape(shape + (3,)), conv.reshape(shape),
                      res[:, 6].reshape(shape), its)


# -- the projection Jacobian --------------------------------------------------------------------
#
# Per point at its solved reflection point: the implicit derivatives of the reflection condition
# (as :func:`mirrorlab.geometry.projection.project_points_jacobian`), the pinhole-with-distortion
# Jacobian, and the surface-parameter columns.  Those columns are *sparse* where the model is: a
# height field's sag depends on the 16 B-spline coefficients around the point (``param_index`` holds
# their indices into the coefficient array, ghost rows included; :func:`projection_jacobian` maps
# them to the grid values, the model's parameters, with the height field's linear coefficient map,
# as the numpy path does).  The analytic kinds (hyperbolas, polynomials) have few parameters, all
# of which move the sag anywhere: their columns are dense.  The hyperbolas' are exact (the chain
# rule through the interpolants' weights, :func:`_hyperbola_columns`; the numpy path takes a central
# difference there); the linear kinds' are the difference of the sag with one parameter moved by 1
# (exact), as :func:`mirrorlab.calibrate.models.surface_param_derivatives`.

if _nb is not None:

    @_njit
    def _camera_jacobian(K, qx, qy, qz, out):
        """Pixel and ``d px / d p_cam`` ``(2, 3)`` of camera-frame ``(qx, qy, qz)``; ``K``: fx fy cx cy k1 k2 p1 p2 k3."""
        fx, fy, cx, cy, k1, k2, p1, p2, k3 = K[0], K[1], K[2], K[3], K[4], K[5], K[6], K[7], K[8]
        x, y = qx / qz, qy / qz
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        dr = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        j00 = radial + x * dr * 2 * x + 2 * p1 * y + 6 * p2 * x
        j01 = x * dr * 2 * y + 2 * p1 * x + 2 * p2 * y
        j10 = y * dr * 2 * x + 2 * p1 * x + 2 * p2 * y
        j11 = radial + y * dr * 2 * y + 6 * p1 * y + 2 * p2 * x
        iz = 1.0 / qz
        # d(x, y)/d q = [[1/z, 0, -x/z], [0, 1/z, -y/z]]
        out[0, 0] = fx * j00 * iz
        out[0, 1] = fx * j01 * iz
        out[0, 2] = fx * (-j00 * x - j01 * y) * iz
        out[1, 0] = fy * j10 * iz
        out[1, 1] = fy * j11 * iz
        out[1, 2] = fy * (-j10 * x - j11 * y) * iz
        return fx * xd + cx, fy * yd + cy

    @_njit
    def _heightfield_columns(p, x, y, idx, wz, wx, wy):
        """The 16 B-spline coefficients a height field's sag at ``(x, y)`` depends on: indices into its
        coefficient array and ``dz``, ``dz_x``, ``dz_y`` per unit coefficient (the numpy path's weights)."""
        r = max(math.hypot(x, y), 1e-9)
        phi = math.atan2(y, x)
        i, tr, j, tp, hr, hp, rc, n_r, n_phi = _cell(p, r, phi)
        br0, br1, _b = _basis(tr)
        bp0, bp1, _c = _basis(tp)
        dr = r - rc
        c, s = math.cos(phi), math.sin(phi)
        n = 0
        for k in range(4):
            for l in range(4):
                idx[n] = (i + k) * n_phi + (j - 1 + l) % n_phi
                w0 = br0[k] * bp0[l] + dr * br1[k] * bp0[l] / hr
                w_r = br1[k] * bp0[l] / hr
                w_p = br0[k] * bp1[l] / hp + dr * br1[k] * bp1[l] / (hr * hp)
                wz[n] = w0
                wx[n] = c * w_r - s * w_p / r
                wy[n] = s * w_r + c * w_p / r
                n += 1

    @_njit
    def _hyperbola_columns(p, basis, x, y, wz, wx, wy):
        """Exact ``dz, dz_x, dz_y`` per sample ``a_k`` then ``b_k`` of interpolated hyperbolas (encoded at
        0): ``z = b(phi) g(r, a(phi))``, ``a``, ``b`` trigonometric interpolants linear in their samples,
        ``basis[k]`` the series of sample ``k``'s unit vector (its weight ``w_k(phi)``)."""
        r = max(math.hypot(x, y), _R_AXIS)
        phi = math.atan2(y, x)
        r0 = p[1]
        a, a1, _a2, nxt = _series(p, 2, phi)
        b, b1, _b2, _n = _series(p, nxt, phi)
        u = r - r0
        q = math.sqrt(u * u + a * a)
        g = 1.0 - q / a
        q_r, q_a = u / q, a / q
        g_r = -q_r / a
        g_a = -q_a / a + q / (a * a)
        q3 = q ** 3
        q_ra, q_aa = -u * a / q3, u * u / q3
        g_ra = -q_ra / a + q_r / (a * a)
        g_aa = -q_aa / a + 2 * q_a / (a * a) - 2 * q / a ** 3
        c, s_ = math.cos(phi), math.sin(phi)
        zpr = 1.0 / r if r > _R_AXIS else 0.0
        n = basis.shape[0]
        for k in range(n):
            w, w1, _w2, _o = _series(basis[k], 0, phi)
            # a_k: z = b g, z_r = b g_r, z_phi = b1 g + b g_a a1
            dz = b * g_a * w
            dzr = b * g_ra * w
            dzp = b1 * g_a * w + b * (g_aa * a1 * w + g_a * w1)
            wz[k] = dz
            wx[k] = c * dzr - s_ * dzp * zpr
            wy[k] = s_ * dzr + c * dzp * zpr
            # b_k
            dz = g * w
            dzr = g_r * w
            dzp = w1 * g + w * g_a * a1
            wz[n + k] = dz
            wx[n + k] = c * dzr - s_ * dzp * zpr
            wy[n + k] = s_ * dzr + c * dzp * zpr

    @_njit
    def _param_columns(p, pert, kind_hf, x, y, z, ez0, ez1, sz, i00, i01, i11, zx, zy, JR,
                       pidx_row, pval_row, idx, wz, wx, wy):
        """One point's surface-parameter columns into ``pidx_row`` ``(K,)``, ``pval_row`` ``(2, K)``:
        ``dg = (P_i^T (A1 + A2) e_z) dz + s_z (dz_x, dz_y)``, ``dy = -H^-1 dg``, ``dP = P_t dy + e_z dz``."""
        nq = pert.shape[0]
        if kind_hf == 1:
            ncol = 16
            _heightfield_columns(p, x, y, idx, wz, wx, wy)
        elif kind_hf == 2:     # hyperbolas, analytic: pert holds the samples' series (basis)
            ncol = 2 * nq
            _hyperbola_columns(p, pert, x, y, wz, wx, wy)
            for q in range(ncol):
                idx[q] = q
        else:
            ncol = nq
            for q in range(nq):
                hi = _sag_xy(pert[q], x, y)
                idx[q] = q
                wz[q] = hi[0] - z          # exact: the model is linear in its parameters
                wx[q] = hi[1] - zx
                wy[q] = hi[2] - zy
        for q in range(ncol):
            pidx_row[q] = idx[q]
            g0 = ez0 * wz[q] + sz * wx[q]
            g1 = ez1 * wz[q] + sz * wy[q]
            y0 = -(i00 * g0 + i01 * g1)
            y1 = -(i01 * g0 + i11 * g1)
            dq0 = y0
            dq1 = y1
            dq2 = zx * y0 + zy * y1 + wz[q]
            for a in range(2):
                pval_row[a, q] = JR[a, 0] * dq0 + JR[a, 1] * dq1 + JR[a, 2] * dq2

    @_njit
    def _point_jacobian(p, pert, R, cx, cy, cz, K, X, Y, Z, x, y, kind_hf,
                        px_row, dX_row, dC_row, dW_row, pidx_row, pval_row, W, idx, wz, wx, wy):
        """One point at its reflection point ``(x, y)``: its pixel and derivatives into the rows given.
        ``W`` ``(9, 3, 3)`` and ``idx``, ``wz``, ``wx``, ``wy``: scratch (one set per chunk of points)."""
        gx, gy, hxx, hxy, hyy, u1, u2, d1, d2, sag = _path_terms(p, x, y, cx, cy, cz, X, Y, Z)
        z, zx, zy = sag[0], sag[1], sag[2]
        det = hxx * hyy - hxy * hxy
        i00, i01, i11 = hyy / det, -hxy / det, hxx / det          # H^-1 (symmetric)
        Pr, B1, B2, dPX, dPc, Jp, JR, UU = W[0], W[1], W[2], W[3], W[4], W[5], W[6], W[7]
        Pr[0, 0], Pr[0, 1], Pr[0, 2] = 1.0, 0.0, zx
        Pr[1, 0], Pr[1, 1], Pr[1, 2] = 0.0, 1.0, zy
        U1, U2 = UU[0], UU[1]
        U1[0], U1[1], U1[2] = u1[0], u1[1], u1[2]
        U2[0], U2[1], U2[2] = u2[0], u2[1], u2[2]
        # B_k = P_y A_k (2 x 3), A_k = (I - u u^T) / d
        for a in range(2):
            pu1 = Pr[a, 0] * U1[0] + Pr[a, 1] * U1[1] + Pr[a, 2] * U1[2]
            pu2 = Pr[a, 0] * U2[0] + Pr[a, 1] * U2[1] + Pr[a, 2] * U2[2]
            for b in range(3):
                B1[a, b] = (Pr[a, b] - pu1 * U1[b]) / d1
                B2[a, b] = (Pr[a, b] - pu2 * U2[b]) / d2
        # dy/dX = H^-1 B2, dy/dc = H^-1 B1; dP = P_t dy (P_t: columns P_x, P_y); d px/d c has -I besides
        for b in range(3):
            yx0 = i00 * B2[0, b] + i01 * B2[1, b]
            yx1 = i01 * B2[0, b] + i11 * B2[1, b]
            yc0 = i00 * B1[0, b] + i01 * B1[1, b]
            yc1 = i01 * B1[0, b] + i11 * B1[1, b]
            for a in range(3):
                dPX[a, b] = Pr[0, a] * yx0 + Pr[1, a] * yx1
                dPc[a, b] = Pr[0, a] * yc0 + Pr[1, a] * yc1 - (1.0 if a == b else 0.0)
        # p_cam = R^T (P - c)
        vx, vy, vz = x - cx, y - cy, z - cz
        q0 = R[0, 0] * vx + R[1, 0] * vy + R[2, 0] * vz
        q1 = R[0, 1] * vx + R[1, 1] * vy + R[2, 1] * vz
        q2 = R[0, 2] * vx + R[1, 2] * vy + R[2, 2] * vz
        u_, v_ = _camera_jacobian(K, q0, q1, q2, Jp)
        px_row[0], px_row[1] = u_, v_
        # JR: d px / d P (mirror frame) = Jp R^T
        for a in range(2):
            for b in range(3):
                JR[a, b] = Jp[a, 0] * R[b, 0] + Jp[a, 1] * R[b, 1] + Jp[a, 2] * R[b, 2]
        for a in range(2):
            for b in range(3):
                sx_ = 0.0
                sc_ = 0.0
                for k in range(3):
                    sx_ += JR[a, k] * dPX[k, b]
                    sc_ += JR[a, k] * dPc[k, b]
                dX_row[a, b] = sx_
                dC_row[a, b] = sc_
            # d p_cam / d omega = [p_cam]x
            dW_row[a, 0] = Jp[a, 1] * q2 - Jp[a, 2] * q1
            dW_row[a, 1] = -Jp[a, 0] * q2 + Jp[a, 2] * q0
            dW_row[a, 2] = Jp[a, 0] * q1 - Jp[a, 1] * q0
        if pidx_row.shape[0] > 0 and (kind_hf == 1 or pert.shape[0] > 0):
            sz = U1[2] + U2[2]
            # P_i^T (A1 + A2) e_z
            ez0 = (Pr[0, 2] - (Pr[0, 0] * U1[0] + Pr[0, 1] * U1[1] + Pr[0, 2] * U1[2]) * U1[2]) / d1 + \
                  (Pr[0, 2] - (Pr[0, 0] * U2[0] + Pr[0, 1] * U2[1] + Pr[0, 2] * U2[2]) * U2[2]) / d2
            ez1 = (Pr[1, 2] - (Pr[1, 0] * U1[0] + Pr[1, 1] * U1[1] + Pr[1, 2] * U1[2]) * U1[2]) / d1 + \
                  (Pr[1, 2] - (Pr[1, 0] * U2[0] + Pr[1, 1] * U2[1] + Pr[1, 2] * U2[2]) * U2[2]) / d2
            _param_columns(p, pert, kind_hf, x, y, z, ez0, ez1, sz, i00, i01, i11, zx, zy, JR,
                           pidx_row, pval_row, idx, wz, wx, wy)

    @_pnjit
    def _jacobian_points(p, pert, R, cvec, K, Xs, XY, ok, kind_hf, px, dX, dC, dW, pidx, pval):
        """:func:`_point_jacobian` of every point ``i`` with ``ok[i]``; rows of the others NaN.
        ``pert`` ``(Q, L)``: a linear model's encoding with parameter ``q`` moved by 1, or the hyperbolas'
        sample weights (``kind_hf`` 2).  ``prange``: points are independent."""
        n = Xs.shape[0]
        chunk = 256                            # scratch is allocated once per chunk, not per point
        ncol = max(16, 2 * pert.shape[0])
        for ch in _prange((n + chunk - 1) // chunk):
            W = np.empty((9, 3, 3))
            idx = np.empty(ncol, np.int64)
            wz = np.empty(ncol)
            wx = np.empty(ncol)
            wy = np.empty(ncol)
            for i in range(ch * chunk, min(n, (ch + 1) * chunk)):
                if ok[i]:
                    _point_jacobian(p, pert, R, cvec[0], cvec[1], cvec[2], K, Xs[i, 0], Xs[i, 1],
                                    Xs[i, 2], XY[i, 0], XY[i, 1], kind_hf, px[i], dX[i], dC[i], dW[i], pidx[i], pval[i],
                                    W, idx, wz, wx, wy)
                else:
                    px[i, :] = math.nan
                    dX[i, :, :] = math.nan
                    dC[i, :, :] = math.nan
                    dW[i, :, :] = math.nan
                    pval[i, :, :] = math.nan


class SparseProjectionJacobian(NamedTuple):
    """:func:`projection_jacobian_sparse`'s result (mirror frame, mm, rad; rows of points without an
    accepted reflection point NaN)."""

    px: np.ndarray            # (N, 2)
    d_point: np.ndarray       # (N, 2, 3)
    d_centre: np.ndarray      # (N, 2, 3)
    d_rotation: np.ndarray    # (N, 2, 3)
    param_index: np.ndarray   # (N, K): parameter (analytic) or B-spline coefficient (height field) of each column
    param_value: np.ndarray   # (N, 2, K): d px / d that parameter or coefficient
    reflection: Reflection
    coefficient_space: bool   # True: param_index indexes a height field's coefficients, not its values


def _perturbed_encodings(surface) -> np.ndarray:
    """``(Q, L)``: the encodings of a linear model (even polynomial, poly-Fourier) with each parameter
    moved by 1, as :func:`mirrorlab.calibrate.models.surface_param_derivatives` moves it (the sag's
    difference is then its exact derivative)."""
    p0 = surface.params
    rows = []
    for k in range(len(p0)):
        q = p0.copy()
        q[k] += 1.0
        rows.append(encode_surface(surface.with_params(q)))
    return np.ascontiguousarray(np.array(rows, float)) if rows else np.zeros((0, 1))


def projection_jacobian_sparse(surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray,
                               r_range: tuple[float, float], params: bool = True, **kw) -> SparseProjectionJacobian:
    """:func:`mirrorlab.geometry.projection.project_points_jacobian`, compiled, with the surface-parameter
    columns kept sparse (``params``: False leaves them out).  ``kw``: the reflection solve's
    (``start_xy``, ``search_range``, ``n_search``, ``tol``, ``max_iter``).  Raises ``TypeError``
    where :func:`supports` is False."""
    from ..surfaces.heightfield import HeightField

    X = np.ascontiguousarray(np.asarray(x_mirror, float).reshape(-1, 3))
    T = np.asarray(T_mirror_cam, float)
    c = np.ascontiguousarray(T[:3, 3])
    refl = reflection_points(surface, np.broadcast_to(c, X.shape), X, r_range, **kw)
    from ..surfaces.hyperbolas import InterpolatedHyperbolas

    p = encode_surface(surface)
    hf = type(surface) is HeightField
    hyp = type(surface) is InterpolatedHyperbolas
    mode = 1 if hf else 2 if hyp else 0
    pert = np.zeros((0, 1))
    if params and hyp:     # the weight of each sample in the interpolant: the series of its unit vector
        n = len(surface.a)
        pert = np.ascontiguousarray(np.array([_series_coefficients(np.eye(n)[k]) for k in range(n)], float))
    elif params and not hf:
        pert = _perturbed_encodings(surface)
    K = np.array([camera.fx, camera.fy, camera.cx, camera.cy, *camera.dist], float)
    N = len(X)
    ncol = (16 if hf else surface.n_params) if params else 0
    px = np.empty((N, 2))
    dX, dC, dW = (np.empty((N, 2, 3)) for _ in range(3))
    pidx = np.empty((N, ncol), np.int64)
    pval = np.empty((N, 2, ncol))
    # a point behind the camera has no pixel (NaN, as the numpy path)
    P = refl.point.reshape(-1, 3)
    zc = (P - c) @ T[:3, 2]
    ok = np.ascontiguousarray(refl.converged.reshape(-1) & (zc > 0))
    XY = np.ascontiguousarray(P[:, :2])
    _jacobian_points(p, pert, np.ascontiguousarray(T[:3, :3]), c, K, X, XY, ok,
                     mode if params else 0, px, dX, dC, dW, pidx if ncol else np.empty((N, 16), np.int64),
                     pval if ncol else np.empty((N, 2, 16)))
    return SparseProjectionJacobian(px, dX, dC, dW, pidx, pval, refl, hf)


def projection_jacobian(surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray, r_range: tuple[float, float],
                        params: bool = True, **kw):
    """The compiled :func:`mirrorlab.geometry.projection.project_points_jacobian`: the same
    :class:`~mirrorlab.geometry.projection.ProjectionJacobian` (``d_params`` dense over the model's
    parameters when ``params``; a height field's from its coefficient columns by its linear
    coefficient map)."""
    s = projection_jacobian_sparse(surface, camera, T_mirror_cam, x_mirror, r_range, params, **kw)
    d_params = None
    if params:
        N, _two, k = s.param_value.shape
        if s.coefficient_space:
            from ..surfaces.heightfield import coefficient_map

            import scipy.sparse as sps

            M = coefficient_map(*surface.shape)            # (n_coeff, P)
            rows = np.repeat(np.arange(N), k)
            good = np.all(np.isfinite(s.px), axis=1)
            cols = np.where(good[:, None], s.param_index, 0).ravel()
            # each point's 16 coefficient columns as a sparse (N, n_coeff) map, times the dense coefficient map
            d_params = np.stack([sps.csr_matrix((np.where(good[:, None], s.param_value[:, a, :], 0.0).ravel(),
                                                 (rows, cols)), shape=(N, M.shape[0])) @ M for a in range(2)], axis=1)
        else:
            d_params = s.param_value.copy()
        d_params[~np.all(np.isfinite(s.px), axis=1)] = np.nan
    return ProjectionJacobian(s.px, s.d_point, s.d_centre, s.d_rotation, s.reflection, d_params)
