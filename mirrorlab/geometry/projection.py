"""Non-central catadioptric projection through any mirror surface (pure array code).

Forward: a point ``x_mirror`` is seen by a pinhole at ``c_mirror`` via the
point ``p`` of the surface ``z = s(x, y)`` where the optical path
``|p - c| + |p - x|`` is stationary (Fermat); for a convex mirror it is a
minimum, so a damped 2-D Newton on ``(x, y)`` converges from a start near it.
The start is a 1-D search along the azimuth of ``x`` (about the mirror axis)
over a radius range the caller chooses (that range also picks *which* image of
the point is meant when a mirror region folds: stereo part or inner rim), or a
warm start from an earlier solve.  The rules of the solve are written once here
in :mod:`mirrorlab.geometry.reflection_rules` (:func:`search_radii`, :func:`start_index`,
:func:`newton_step_limit`, :func:`newton_stop_length`, :data:`GRADIENT_TOL`,
:data:`RANGE_SLACK_MM`), which this numpy solve and the compiled one of
:mod:`mirrorlab.geometry.kernels` (``compiled=True``) both use.

Backward: pixel -> camera ray -> surface hit -> reflected ray.

All coordinates in the mirror frame of :mod:`mirrorlab.frames` (mm),
vectorised over leading dimensions ``(...,)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..frames import apply_R, apply_T, invert_T
from ..surfaces.base import Surface
from .rays import intersect_surface, reflect
from .reflection_rules import (GRADIENT_TOL, RANGE_SLACK_MM, ProjectionJacobian, Reflection, newton_step_limit,
                               newton_stop_length, search_radii, start_index)

__all__ = ["Reflection", "reflection_points", "project_points", "ProjectionJacobian", "project_points_jacobian",
           "BackProjection", "backproject", "search_radii", "start_index", "newton_step_limit", "newton_stop_length",
           "GRADIENT_TOL", "RANGE_SLACK_MM"]

# points per block of the start search (a bound on its memory: ~3 GB for a height field)
SEARCH_BLOCK = 65536


def _path_terms(surface: Surface, xy: np.ndarray, c: np.ndarray, x: np.ndarray, order: int):
    z, zx, zy, *second = surface.derivatives_xy(xy[..., 0], xy[..., 1], order=order)
    p = np.stack([xy[..., 0], xy[..., 1], z], axis=-1)
    return p, zx, zy, second


def reflection_points(surface: Surface, c_mirror: np.ndarray, x_mirror: np.ndarray,
                      r_range: tuple[float, float], n_search: int = 96, tol: float = 1e-12,
                      max_iter: int = 30, start_xy: np.ndarray | None = None,
                      search_range: tuple[float, float] | None = None, compiled: bool = False) -> Reflection:
    """Reflection points for pinholes ``c_mirror`` and world points ``x_mirror`` ``(..., 3)`` (mm).

    ``r_range``: radii (mm) of the surface region that may carry the image;
    the Newton start is the radius of :func:`search_radii` (``n_search`` of them
    along the azimuth of ``x_mirror`` about the mirror axis) that
    :func:`start_index` picks.  ``start_xy``
    ``(..., 2)`` (mm) replaces that search by a given start (a warm start from
    a previous solve, as a solver iterating on nearby parameters has); points
    whose warm start does not converge are solved again from the search.  ``search_range``
    (mm) limits the start search to a narrower band than the one accepted (default: ``r_range``).
    Newton stops after a step shorter than :func:`newton_stop_length` (at most ``max_iter`` steps);
    a point is accepted (``converged``) where it stopped, its radius is in ``r_range``
    (+- :data:`RANGE_SLACK_MM`), both points are in front of the surface and the path's gradient is
    below :data:`GRADIENT_TOL`.

    ``compiled=True``: the numba solve of :mod:`mirrorlab.geometry.kernels` where it supports the
    surface and numba is installed (the same result up to rounding, ~1e-12 mm), else this code.
    """
    if compiled:
        from . import kernels

        if kernels.supports(surface):
            return kernels.reflection_points(surface, c_mirror, x_mirror, r_range, n_search, tol, max_iter,
                                             start_xy, search_range)
    c = np.asarray(c_mirror, float)
    x = np.asarray(x_mirror, float)
    c, x = np.broadcast_arrays(c, x)
    shape = c.shape[:-1]
    c = c.reshape(-1, 3)
    x = x.reshape(-1, 3)
    r_lo, r_hi = float(r_range[0]), float(r_range[1])
    if start_xy is not None:
        xy0 = np.broadcast_to(np.asarray(start_xy, float), shape + (2,)).reshape(-1, 2).copy()
        warm = _newton(surface, c, x, xy0, r_lo, r_hi, tol, max_iter)
        bad = ~warm.converged
        if not bad.any():
            return Reflection(warm.point.reshape(shape + (3,)), warm.normal.reshape(shape + (3,)),
                              warm.converged.reshape(shape), warm.gradient.reshape(shape), warm.iterations)
        cold = reflection_points(surface, c[bad], x[bad], r_range, n_search, tol, max_iter, search_range=search_range)
        out = [a.copy() for a in warm[:4]]
        for o, v in zip(out, cold[:4]):
            o[bad] = v
        return Reflection(out[0].reshape(shape + (3,)), out[1].reshape(shape + (3,)), out[2].reshape(shape),
                          out[3].reshape(shape), max(warm.iterations, cold.iterations))
    # -- start: 1-D search along the azimuth of x about the mirror axis -------------
    phi = np.arctan2(x[:, 1], x[:, 0])
    rs = search_radii(r_range, search_range, n_search)
    r_start = np.empty(len(phi))
    # in blocks: the search evaluates n_search surface points per point (a height field's sag holds
    # (N, n_search, 4, 4) spline terms, ~50 KB per point), so millions of points at once run out of memory
    for k in range(0, len(phi), SEARCH_BLOCK):
        sl = slice(k, k + SEARCH_BLOCK)
        R = np.broadcast_to(rs, (len(phi[sl]), len(rs)))
        P = np.broadcast_to(phi[sl, None], R.shape)
        z = surface.sag(R, P)
        pts = np.stack([R * np.cos(P), R * np.sin(P), z], axis=-1)
        L = np.linalg.norm(pts - c[sl, None], axis=-1) + np.linalg.norm(pts - x[sl, None], axis=-1)
        r_start[sl] = rs[start_index(L)]
    xy = np.stack([r_start * np.cos(phi), r_start * np.sin(phi)], axis=-1)
    ref = _newton(surface, c, x, xy, r_lo, r_hi, tol, max_iter)
    return Reflection(ref.point.reshape(shape + (3,)), ref.normal.reshape(shape + (3,)), ref.converged.reshape(shape),
                      ref.gradient.reshape(shape), ref.iterations)


def _newton(surface: Surface, c: np.ndarray, x: np.ndarray, xy: np.ndarray, r_lo: float, r_hi: float,
            tol: float, max_iter: int) -> Reflection:
    """Damped Newton on the optical path from starts ``xy`` ``(N, 2)``; flat ``(N, ...)`` results."""
    # -- damped Newton on the path length (only on points not yet converged) ------
    done = np.zeros(len(xy), bool)
    lim = newton_step_limit(r_hi)
    stop = newton_stop_length(tol, r_hi)
    it = 0
    for it in range(1, max_iter + 1):
        a = np.nonzero(~done)[0]
        if a.size == 0:
            break
        ca, xa, xya = c[a], x[a], xy[a]
        p, zx, zy, (zxx, zxy, zyy) = _path_terms(surface, xya, ca, xa, order=2)
        v1, v2 = p - ca, p - xa
        d1 = np.linalg.norm(v1, axis=-1)
        d2 = np.linalg.norm(v2, axis=-1)
        u1, u2 = v1 / d1[:, None], v2 / d2[:, None]
        s = u1 + u2
        Px = np.stack([np.ones_like(zx), np.zeros_like(zx), zx], axis=-1)
        Py = np.stack([np.zeros_like(zy), np.ones_like(zy), zy], axis=-1)
        gx, gy = np.sum(s * Px, -1), np.sum(s * Py, -1)

        def quad(a_, b_):
            # a^T [(I - u1 u1^T)/d1 + (I - u2 u2^T)/d2] b
            ab = np.sum(a_ * b_, -1)
            return ((ab - np.sum(a_ * u1, -1) * np.sum(b_ * u1, -1)) / d1
                    + (ab - np.sum(a_ * u2, -1) * np.sum(b_ * u2, -1)) / d2)

        hxx = quad(Px, Px) + s[:, 2] * zxx
        hxy = quad(Px, Py) + s[:, 2] * zxy
        hyy = quad(Py, Py) + s[:, 2] * zyy
        det = hxx * hyy - hxy * hxy
        ok = (det > 0) & (hxx > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            sx = np.where(ok, -(hyy * gx - hxy * gy) / det, -gx)
            sy = np.where(ok, -(-hxy * gx + hxx * gy) / det, -gy)
        n = np.hypot(sx, sy)
        scale = np.where(n > lim, lim / np.maximum(n, 1e-300), 1.0)
        xy[a] = xya + np.stack([sx * scale, sy * scale], axis=-1)
        fin = (n < stop) | ~np.isfinite(n)
        done[a[fin]] = True
    p, zx, zy, _ = _path_terms(surface, xy, c, x, order=1)
    nrm = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    u1 = (p - c) / np.linalg.norm(p - c, axis=-1, keepdims=True)
    u2 = (p - x) / np.linalg.norm(p - x, axis=-1, keepdims=True)
    s = u1 + u2
    grad = np.hypot(s[:, 0] + s[:, 2] * zx, s[:, 1] + s[:, 2] * zy)
    r = np.hypot(xy[:, 0], xy[:, 1])
    front = (np.sum((c - p) * nrm, -1) > 0) & (np.sum((x - p) * nrm, -1) > 0)
    conv = (done & (r >= r_lo - RANGE_SLACK_MM) & (r <= r_hi + RANGE_SLACK_MM) & front & np.isfinite(r)
            & (grad < GRADIENT_TOL))
    return Reflection(p, nrm, conv, grad, it)


def rim_reflection_points(surface: Surface, c_mirror: np.ndarray, x_mirror: np.ndarray, r_range: tuple[float, float],
                          tol: float = 1e-10, max_iter: int = 40) -> Reflection:
    """Reflection points (as :func:`reflection_points`) for a steep inner rim, which throws its rays across the mirror
    axis: there the optical path is a saddle, not a minimum, and the search along the point's own azimuth finds
    nothing.  Solved instead by Levenberg-Marquardt on the reflected ray's direction (the unit reflection of the
    camera ray at ``P(x, y)`` against the unit direction from ``P`` to the point: 3 residuals, 2 unknowns; forward
    differences), from both sides of the axis at the middle of ``r_range``; the better converged one is kept.
    ``converged``: the residual is below ``tol`` with the point inside ``r_range`` (+- :data:`RANGE_SLACK_MM`)."""
    from .rays import reflect
    from .reflection_rules import RANGE_SLACK_MM

    c = np.asarray(c_mirror, float)
    x = np.asarray(x_mirror, float)
    c, x = np.broadcast_arrays(c, x)
    shape = c.shape[:-1]
    c, x = c.reshape(-1, 3), x.reshape(-1, 3)
    r_lo, r_hi = float(r_range[0]), float(r_range[1])

    def resid(xy):
        P = np.concatenate([xy, surface.sag_xy(xy[:, 0], xy[:, 1])[:, None]], 1)
        n = surface.normal_xy(xy[:, 0], xy[:, 1])
        u = P - c
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        w = x - P
        w /= np.linalg.norm(w, axis=1, keepdims=True)
        return reflect(u, n) - w, P, n

    phi = np.arctan2(x[:, 1], x[:, 0])
    r0 = 0.5 * (r_lo + r_hi)
    best = None
    for sign in (-1.0, 1.0):
        xy = np.stack([sign * r0 * np.cos(phi), sign * r0 * np.sin(phi)], 1)
        lam = np.full(len(xy), 1e-3)
        e, P, n = resid(xy)
        h = 1e-6
        for _ in range(max_iter):
            J = np.stack([(resid(xy + [h, 0.0])[0] - e) / h, (resid(xy + [0.0, h])[0] - e) / h], 2)   # (N, 3, 2)
            A = np.einsum("nki,nkj->nij", J, J)
            g = np.einsum("nki,nk->ni", J, e)
            step = -np.linalg.solve(A + lam[:, None, None] * np.eye(2), g[..., None])[..., 0]
            step = np.clip(step, -0.25 * r_hi, 0.25 * r_hi)
            e2, P2, n2 = resid(xy + step)
            better = np.linalg.norm(e2, axis=1) < np.linalg.norm(e, axis=1)
            xy = np.where(better[:, None], xy + step, xy)
            e = np.where(better[:, None], e2, e)
            P = np.where(better[:, None], P2, P)
            n = np.where(better[:, None], n2, n)
            lam = np.where(better, lam * 0.3, lam * 10.0)
            if np.all(np.linalg.norm(e, axis=1) < tol):
                break
        err = np.linalg.norm(e, axis=1)
        r = np.hypot(xy[:, 0], xy[:, 1])
        ok = (err < tol) & (r >= r_lo - RANGE_SLACK_MM) & (r <= r_hi + RANGE_SLACK_MM)
        if best is None:
            best = [P, n, ok, err]
        else:
            take = ok & (~best[2] | (err < best[3]))
            for k, v in enumerate((P, n, ok, err)):
                best[k] = np.where(take[:, None], v, best[k]) if v.ndim == 2 else np.where(take, v, best[k])
    P, n, ok, err = best
    return Reflection(P.reshape(shape + (3,)), n.reshape(shape + (3,)), ok.reshape(shape), err.reshape(shape), max_iter)


def project_points(surface: Surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray,
                   r_range: tuple[float, float], **kw) -> tuple[np.ndarray, Reflection]:
    """Pixels ``(..., 2)`` of mirror-frame points ``(..., 3)`` seen through ``surface``.

    ``camera``: a :class:`~mirrorlab.geometry.camera.PinholeCamera`;
    ``T_mirror_cam`` ``(4, 4)`` places it.  Pixels of points with no converged
    reflection point in ``r_range`` are NaN.  ``rim=True``: through an inner rim
    (:func:`rim_reflection_points`).
    """
    c = np.broadcast_to(T_mirror_cam[:3, 3], np.shape(x_mirror))
    refl = (rim_reflection_points(surface, c, x_mirror, r_range) if kw.pop("rim", False) else
            reflection_points(surface, c, x_mirror, r_range, **kw))
    p_cam = apply_T(invert_T(T_mirror_cam), refl.point)
    px = camera.project(p_cam)
    px[~refl.converged] = np.nan
    return px, refl


def project_points_jacobian(surface: Surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray,
                            r_range: tuple[float, float], param_derivatives=None, **kw) -> ProjectionJacobian:
    """:func:`project_points` with derivatives by implicit differentiation of the reflection condition.

    The reflection point ``y = (x, y)`` solves ``g(y; c, X) = grad_y L = 0`` with the optical path
    ``L = |P(y) - c| + |P(y) - X|``, so ``dy/dq = -H^-1 dg/dq`` with ``H`` the path's Hessian and
    ``dg_i/dX = -P_i^T (I - u2 u2^T) / d2``, ``dg_i/dc = -P_i^T (I - u1 u1^T) / d1``
    (``P_i = dP/dy_i``, ``u1``, ``u2`` unit vectors from ``c`` and ``X`` to ``P``, ``d1``, ``d2`` the
    distances).  ``param_derivatives(x, y) -> (dz, dz_x, dz_y)``, each ``(N, P)``, gives the
    model's sag and slope derivatives with respect to its parameters ``theta``; with it the
    result also has ``d px / d theta``: ``dg_i/dtheta = P_i^T (A1 + A2) e_z z_theta + s_z z_i,theta``
    and the reflection point moves by ``dP/dtheta = P_y dy/dtheta + e_z z_theta``.
    Rows of points without a converged reflection point are NaN.
    """
    x = np.asarray(x_mirror, float).reshape(-1, 3)
    px, refl = project_points(surface, camera, T_mirror_cam, x, r_range, **kw)
    P = refl.point
    R, c = T_mirror_cam[:3, :3], T_mirror_cam[:3, 3]
    _z, zx, zy, zxx, zxy, zyy = surface.derivatives_xy(P[:, 0], P[:, 1], order=2)
    Py = np.stack([np.stack([np.ones_like(zx), np.zeros_like(zx), zx], -1),
                   np.stack([np.zeros_like(zy), np.ones_like(zy), zy], -1)], axis=1)   # (N, 2, 3): rows P_x, P_y
    v1, v2 = P - c, P - x
    d1 = np.linalg.norm(v1, axis=1)
    d2 = np.linalg.norm(v2, axis=1)
    u1, u2 = v1 / d1[:, None], v2 / d2[:, None]
    I = np.eye(3)
    A1 = (I - u1[:, :, None] * u1[:, None, :]) / d1[:, None, None]
    A2 = (I - u2[:, :, None] * u2[:, None, :]) / d2[:, None, None]
    s = u1 + u2
    H = Py @ (A1 + A2) @ np.transpose(Py, (0, 2, 1))
    H[:, 0, 0] += s[:, 2] * zxx
    H[:, 0, 1] += s[:, 2] * zxy
    H[:, 1, 0] += s[:, 2] * zxy
    H[:, 1, 1] += s[:, 2] * zyy
    Hinv = np.linalg.inv(H)
    dy_dX = Hinv @ (Py @ A2)            # = -H^-1 dg/dX
    dy_dc = Hinv @ (Py @ A1)
    Pt = np.transpose(Py, (0, 2, 1))    # (N, 3, 2): dP/dy
    dP_dX = Pt @ dy_dX
    dP_dc = Pt @ dy_dc
    p_cam = (P - c) @ R                 # R^T (P - c)
    Jp = camera.project_jacobian(p_cam)  # (N, 2, 3)
    JR = Jp @ R.T                        # d px / d P (mirror frame)
    d_point = JR @ dP_dX
    d_centre = JR @ (dP_dc - I)
    skew = np.zeros((len(P), 3, 3))
    skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -p_cam[:, 2], p_cam[:, 1], -p_cam[:, 0]
    skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = p_cam[:, 2], -p_cam[:, 1], p_cam[:, 0]
    d_rotation = Jp @ skew               # p_cam(omega) = exp(-[omega]x) p_cam  =>  d p_cam / d omega = [p_cam]x
    d_params = None
    if param_derivatives is not None:
        dz, dzx, dzy = param_derivatives(P[:, 0], P[:, 1])             # (N, Q) each
        AA = A1 + A2
        ez_term = (Py @ AA[:, :, 2:3])[:, :, 0]                          # (N, 2): P_i^T (A1 + A2) e_z
        dg = ez_term[:, :, None] * dz[:, None, :] + s[:, 2, None, None] * np.stack([dzx, dzy], axis=1)  # (N, 2, Q)
        dy = -Hinv @ dg                                                   # (N, 2, Q)
        dP = Pt @ dy                                                      # (N, 3, Q)
        dP[:, 2, :] += dz
        d_params = JR @ dP                                                # (N, 2, Q)
    bad = ~refl.converged
    for J in (d_point, d_centre, d_rotation) + ((d_params,) if d_params is not None else ()):
        J[bad] = np.nan
    return ProjectionJacobian(px, d_point, d_centre, d_rotation, refl, d_params)


class BackProjection(NamedTuple):
    """Reflected rays for pixels, in the mirror frame; ``(...,)`` or ``(..., 3)``."""

    origin: np.ndarray     # reflection point p_mirror (mm)
    direction: np.ndarray  # unit reflected direction
    normal: np.ndarray     # unit surface normal at the reflection point
    hit: np.ndarray        # bool: the camera ray met the surface


def backproject(surface: Surface, camera, T_mirror_cam: np.ndarray, px: np.ndarray) -> BackProjection:
    """Reflected rays of pixels ``(..., 2)`` (camera ray -> surface hit -> mirror reflection)."""
    d_cam = camera.rays(px)
    d = apply_R(T_mirror_cam, d_cam)
    o = np.broadcast_to(T_mirror_cam[:3, 3], d.shape)
    hit = intersect_surface(surface, o, d)
    out = reflect(d, hit.normal)
    return BackProjection(hit.point, out, hit.normal, hit.converged & (hit.t > 0))
