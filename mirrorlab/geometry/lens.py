"""Thin-lens defocus through a mirror: the blur a point gets, predicted without rendering (pure numpy).

A catadioptric camera does not look at the world but at the virtual image that the convex mirror
forms a few centimetres behind its surface; that image is curved and astigmatic, so a lens focused
at one distance blurs some of it (Baker and Nayar 1999; Swaminathan, Grossberg and Nayar 2001).

The lens model is the renderer's (Mitsuba ``thinlens``): rays leave a point ``L`` of the aperture
disk (radius ``focal / (2 N)``, in the pupil plane ``z = 0`` of the camera frame) and a pixel
collects the rays that cross the plane in focus ``z = s`` (``focus_distance_mm``) at the point the
pixel's chief ray (through the pupil centre) crosses it.  So the image of a world point ``X`` seen
through the mirror from aperture point ``L`` lies at the pinhole projection of the point where
that ray, ``L -> P_L`` (``P_L`` its reflection point for a camera centre at ``L``), meets
``z = s``.  The chief ray (``L = 0``) gives the ground-truth pixel; the rim of the aperture gives
the outline of the blur spot.  :func:`pencil` solves the reflection for rim points of the aperture
(the exact non-central solve of :mod:`mirrorlab.geometry.projection`), and :func:`blur` turns that
pencil into the blur spot at any focus distance without solving again; :meth:`Pencil.in_focus_mm`
is the focus distance that makes the point sharpest (the distance of its virtual image, averaged
over the astigmatic foci).

Frames: camera frame of :mod:`mirrorlab.frames` (OpenCV), mirror frame for surfaces; mm and px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import apply_T, invert_T, make_T
from ..serialize import dataclass_from_dict, fields_to_dict
from .projection import project_points, reflection_points
from .rays import reflect

__all__ = ["ThinLens", "Pencil", "BlurSpot", "pencil", "blur", "band_points", "default_focus", "FocusChoice"]


@dataclass(frozen=True)
class ThinLens:
    """A thin lens of ``focal_mm`` at ``f_number``, focused on the plane ``z = focus_distance_mm``
    (camera frame, mm: the distance from the pupil to the plane in focus, as Mitsuba's ``thinlens``
    means it)."""

    focal_mm: float
    f_number: float
    focus_distance_mm: float

    def __post_init__(self) -> None:
        for name in ("focal_mm", "f_number", "focus_distance_mm"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"must be a finite number > 0, got {v!r}", field=name)
        if self.f_number < 0.5:
            raise InputError(f"{self.f_number} is not a lens f-number (a lens in air has N >= 0.5)", field="f_number")
        if self.focus_distance_mm <= self.focal_mm:
            raise InputError(f"a lens of {self.focal_mm} mm cannot focus at {self.focus_distance_mm} mm "
                             f"(the plane in focus must lie beyond the focal length)", field="focus_distance_mm")

    @classmethod
    def unfocused(cls, focal_mm: float, f_number: float) -> "ThinLens":
        """The lens at a placeholder focus (twice the focal length, plus 1 mm): for checking an
        f-number and for :func:`default_focus`, which sets the focus itself."""
        return cls(focal_mm, f_number, 2.0 * focal_mm + 1.0)

    @property
    def aperture_radius_mm(self) -> float:
        """Radius of the entrance pupil (mm): ``focal / (2 N)``."""
        return self.focal_mm / (2.0 * self.f_number)

    def to_dict(self) -> dict[str, Any]:
        return fields_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "lens") -> "ThinLens":
        return dataclass_from_dict(cls, d, prefix=prefix, err=InputError)


class Pencil(NamedTuple):
    """The rays from a rim of the aperture to world points, through the mirror; camera frame.

    ``px``: ``(N, 2)`` ground-truth (chief-ray) pixels; ``origin``: ``(M, 2)`` aperture points
    ``(x, y)`` at ``z = 0`` (mm); ``slope``: ``(N, M, 2)`` ``(dx/dz, dy/dz)`` of the ray from each
    aperture point to its reflection point; ``chief_slope``: ``(N, 2)``; ``valid``: ``(N,)``,
    every ray of the pencil has a converged reflection point.
    """

    px: np.ndarray
    origin: np.ndarray
    slope: np.ndarray
    chief_slope: np.ndarray
    valid: np.ndarray

    def in_focus_mm(self) -> np.ndarray:
        """``(N,)`` focus distance (mm) at which each point's blur is smallest: the ``s`` minimising
        the spread of ``origin / s + slope`` (image-plane directions of the rim rays), in closed form
        (least squares in ``1 / s``); inf where the pencil converges nowhere in front."""
        L = self.origin - self.origin.mean(0)                       # (M, 2)
        m = self.slope - self.slope.mean(1, keepdims=True)          # (N, M, 2)
        w = -np.einsum("md,nmd->n", L, m) / np.sum(L * L)
        with np.errstate(divide="ignore"):
            s = np.where(w > 0, 1.0 / w, np.inf)
        return np.where(self.valid, s, np.nan)


class BlurSpot(NamedTuple):
    """The blur spot of each point at one focus distance (px).

    ``diameter_px``: ``(N,)`` largest diameter of the spot (the image of the aperture disk: an
    ellipse to first order); ``cov_px2``: ``(N, 2, 2)`` covariance of the spot's light (a uniformly
    lit disk: a quarter of ``A A^T`` where ``A`` maps the unit circle onto the rim's image);
    ``offsets_px``: ``(N, M, 2)`` rim images relative to the chief-ray pixel.
    """

    diameter_px: np.ndarray
    cov_px2: np.ndarray
    offsets_px: np.ndarray


def pencil(surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray, r_range: tuple[float, float],
           lens: ThinLens, n_rim: int = 12) -> Pencil:
    """Solve the rays from ``n_rim`` points of the aperture's rim to mirror-frame points
    ``x_mirror`` ``(N, 3)`` (mm) via ``surface`` (reflection points within ``r_range``)."""
    x = np.asarray(x_mirror, float).reshape(-1, 3)
    px, chief = project_points(surface, camera, T_mirror_cam, x, r_range)
    R = T_mirror_cam[:3, :3]
    a = lens.aperture_radius_mm
    th = 2.0 * np.pi * np.arange(n_rim) / n_rim
    origin = np.stack([a * np.cos(th), a * np.sin(th)], -1)
    T_cam_mirror = invert_T(T_mirror_cam)
    d0 = apply_T(T_cam_mirror, chief.point)
    with np.errstate(invalid="ignore", divide="ignore"):
        chief_slope = d0[:, :2] / d0[:, 2:3]
    slope = np.full((len(x), n_rim, 2), np.nan)
    valid = chief.converged.copy()
    start = chief.point[:, :2]
    for k in range(n_rim):
        T_k = T_mirror_cam @ make_T(np.eye(3), [origin[k, 0], origin[k, 1], 0.0])
        c = np.broadcast_to(T_k[:3, 3], x.shape)
        ok = chief.converged
        refl = reflection_points(surface, c[ok], x[ok], r_range, start_xy=start[ok])
        d = (refl.point - c[ok]) @ R                    # camera-frame direction (R^T v) from the aperture point
        sl = np.full((len(x), 2), np.nan)
        with np.errstate(invalid="ignore", divide="ignore"):
            sl[ok] = d[:, :2] / d[:, 2:3]
        v = np.zeros(len(x), bool)
        v[ok] = refl.converged & (d[:, 2] > 0)
        valid &= v
        slope[:, k] = sl
    return Pencil(px, origin, slope, chief_slope, valid)


def blur(p: Pencil, camera, focus_distance_mm: float | np.ndarray) -> BlurSpot:
    """The blur spot of every point of pencil ``p`` for a lens focused at ``focus_distance_mm``
    (a scalar, or ``(N,)``): each rim ray's crossing of the focus plane, projected through the pupil
    centre (distortion included), relative to the chief-ray pixel."""
    s = np.broadcast_to(np.asarray(focus_distance_mm, float), p.px.shape[:1])[:, None, None]
    q = p.origin[None] + s * p.slope                                     # (N, M, 2) on the focus plane
    pts = np.concatenate([q, np.broadcast_to(s, q.shape[:2] + (1,))], -1)
    img = camera.project(pts.reshape(-1, 3)).reshape(q.shape)
    off = img - p.px[:, None, :]
    M = p.origin.shape[0]
    th = np.arctan2(p.origin[:, 1], p.origin[:, 0])
    U = np.stack([np.cos(th), np.sin(th)], -1)                          # (M, 2)
    # least-squares linear map rim -> image: off_k = c + A u_k (exact for a small aperture)
    c = off.mean(1, keepdims=True)
    A = np.einsum("nmi,mj->nij", off - c, U) * (2.0 / M)                 # sum u u^T = M/2 I over a full circle
    sv = np.linalg.svd(np.nan_to_num(A), compute_uv=False)
    diam = 2.0 * sv[:, 0]
    cov = A @ np.transpose(A, (0, 2, 1)) / 4.0
    bad = ~p.valid
    diam = np.where(bad, np.nan, diam)
    cov[bad] = np.nan
    return BlurSpot(diam, cov, off)


def band_points(surface, T_mirror_cam: np.ndarray, r_range: tuple[float, float], distances_mm,
                n_r: int = 16, azimuths: int = 4, elevation_rad: tuple[float, float] | None = None,
                up_mirror: np.ndarray | None = None) -> np.ndarray:
    """World points ``(K, 3)`` (mirror frame, mm) seen by the camera at ``T_mirror_cam`` across the
    band ``r_range`` of the mirror: at ``n_r`` radii and ``azimuths`` azimuths of the mirror, along
    each reflected chief ray at each distance of ``distances_mm`` (mm from the mirror).

    ``elevation_rad``: keep only reflected rays whose elevation above the plane normal to
    ``up_mirror`` (the rig's up direction in the mirror frame; default the mirror's ``+z``) lies in
    this range (the stereo band): the radii are then spread over the part of ``r_range`` that
    images the band."""
    c = T_mirror_cam[:3, 3]
    up = np.array([0.0, 0.0, 1.0]) if up_mirror is None else np.asarray(up_mirror, float) / np.linalg.norm(up_mirror)

    def rays(r):
        R, P = np.meshgrid(r, 2.0 * np.pi * np.arange(azimuths) / azimuths, indexing="ij")
        p = surface.point(R.ravel(), P.ravel())
        d = p - c
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return p, reflect(d, surface.normal(R.ravel(), P.ravel()))

    r = np.linspace(r_range[0], r_range[1], n_r)
    if elevation_rad is not None:
        fine = np.linspace(r_range[0], r_range[1], 64 * n_r)
        _, out = rays(fine)
        el = np.arcsin(np.clip(out @ up, -1.0, 1.0)).reshape(len(fine), azimuths)
        inside = np.all((el >= elevation_rad[0]) & (el <= elevation_rad[1]), axis=1)
        if not inside.any():
            raise ValueError(f"no radius of {r_range} images the elevation band {np.degrees(elevation_rad)} deg")
        r = np.linspace(fine[inside].min(), fine[inside].max(), n_r)
    p, out = rays(r)
    D = np.asarray(distances_mm, float)
    return (p[:, None, :] + out[:, None, :] * D[None, :, None]).reshape(-1, 3)


class FocusChoice(NamedTuple):
    """The focus distance that minimises the worst blur over a set of points, and that blur."""

    focus_distance_mm: float
    worst_blur_px: float
    median_blur_px: float
    in_focus_range_mm: tuple[float, float]   # the spread of the points' own best-focus distances


def default_focus(surface, camera, T_mirror_cam: np.ndarray, x_mirror: np.ndarray, r_range: tuple[float, float],
                  lens: ThinLens, n_grid: int = 400) -> FocusChoice:
    """The focus distance (mm) with the smallest worst blur diameter over the points ``x_mirror``
    (``lens.focus_distance_mm`` is ignored): a log-spaced search between the points' nearest and
    farthest best-focus distances (widened by 20 %), then a bounded refinement."""
    from scipy.optimize import minimize_scalar

    p = pencil(surface, camera, T_mirror_cam, x_mirror, r_range, lens)
    ok = p.valid
    if not ok.any():
        raise ValueError("no point of the band has a converged pencil of rays")
    p = Pencil(p.px[ok], p.origin, p.slope[ok], p.chief_slope[ok], p.valid[ok])
    s_pt = p.in_focus_mm()
    s_pt = s_pt[np.isfinite(s_pt)]
    lo = max(lens.focal_mm * 1.05, 0.8 * float(s_pt.min())) if s_pt.size else lens.focal_mm * 1.05
    hi = 1.2 * float(s_pt.max()) if s_pt.size else 1e4

    def worst(s: float) -> float:
        return float(np.nanmax(blur(p, camera, s).diameter_px))

    grid = np.geomspace(lo, hi, n_grid)
    vals = np.array([worst(s) for s in grid])
    k = int(np.argmin(vals))
    a, b = grid[max(k - 1, 0)], grid[min(k + 1, n_grid - 1)]
    res = minimize_scalar(worst, bounds=(a, b), method="bounded", options={"xatol": 1e-3})
    s_best = float(res.x) if res.fun <= vals[k] else float(grid[k])
    d = blur(p, camera, s_best).diameter_px
    return FocusChoice(s_best, float(np.nanmax(d)), float(np.nanmedian(d)),
                       (float(s_pt.min()), float(s_pt.max())) if s_pt.size else (math.nan, math.nan))
