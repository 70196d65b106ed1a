"""Panoramic expansion of catadioptric images onto a virtual cylinder.

Panorama frame
    Origin at the sensor's viewpoint, ``z`` along the rig axis (up), ``x`` the rig's ``x``.
    Column ``u`` is the azimuth ``phi = phi_left - 2 pi (u + 0.5) / W`` (the centre column
    looks along ``+x`` with the default ``phi_left = 180 deg``; azimuth decreases to the right,
    so the panorama is not mirrored); row ``v`` is linear in the *tangent* of the elevation,
    ``tan(e) = tan(e_max) - (v + 0.5) / f_v`` with ``f_v = H / (tan e_max - tan e_min)`` px.
    A panorama pixel is therefore the point ``(cos phi, sin phi, tan e)`` of the unit cylinder:
    the panorama is a perspective image in the vertical direction, which is what makes
    Ozawa et al.'s distance ``Y = B f_v / (v_upper - v_lower)`` exact for two viewpoints on
    one vertical axis ``B`` apart (``Y``: horizontal distance from the axis).

Two expansions (both give, per panorama pixel, the image pixel to sample and the ray in the rig frame):

* :func:`central_expansion`: the exact single-viewpoint mapping of a hyperbolic mirror
  ``(z - b)^2 / b^2 - r^2 / a^2 = 1`` (mirror frame: vertex at 0, inner focus ``b - c``, outer
  focus ``b + c``, ``c = sqrt(a^2 + b^2)``) with the camera's pinhole at the outer focus,
  in closed form (Ozawa et al. eq. for ``x, y``; see :func:`ozawa_image_point`).  No
  four-quadrant stitching: every pixel of the cylinder maps directly.
* :func:`model_expansion`: any surface model and any camera pose (non-central, deformed,
  calibrated): each panorama pixel's point on a cylinder of radius ``radius_mm`` is projected
  through the mirror by the reflection solve (:func:`mirrorlab.geometry.projection.reflection_points`,
  compiled by :mod:`mirrorlab.geometry.kernels` where numba is installed).
  Exact for points at that radius; the rays stored with the map are exact for every distance,
  so distances triangulated from them do not depend on the cylinder radius.

Units: mm and radians inside; the spec's elevations are in degrees (``_deg``).  Pure numpy and
``cv2.remap`` apart from that reflection solve.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..frames import apply_R, apply_T, invert_T
from ..geometry.camera import PinholeCamera

__all__ = ["PanoramaSpec", "Expansion", "central_expansion", "model_expansion", "ozawa_image_point",
           "central_reflection_points", "axis_distance"]


@dataclass(frozen=True)
class PanoramaSpec:
    """Size and field of a cylindrical panorama.

    ``height = None`` gives square pixels at the horizon: ``f_v = W / (2 pi)``.
    ``elevation_deg`` ``(min, max)``, each in (-89, 89) degrees.
    """

    width: int = 2048
    height: int | None = None
    elevation_deg: tuple[float, float] = (-50.0, 3.0)
    azimuth_left_deg: float = 180.0

    def __post_init__(self) -> None:
        lo, hi = (float(v) for v in self.elevation_deg)
        if not (-89.0 < lo < hi < 89.0):
            raise InputError(f"elevation range {lo}, {hi} must satisfy -89 < min < max < 89 (degrees)",
                             field="elevation_deg")
        if int(self.width) < 16:
            raise InputError(f"panorama width {self.width} must be >= 16 px", field="width")
        object.__setattr__(self, "elevation_deg", (lo, hi))
        object.__setattr__(self, "width", int(self.width))
        if self.height is None:
            span = math.tan(math.radians(hi)) - math.tan(math.radians(lo))
            object.__setattr__(self, "height", max(8, int(round(self.width / (2 * math.pi) * span))))
        elif int(self.height) < 8:
            raise InputError(f"panorama height {self.height} must be >= 8 px", field="height")
        object.__setattr__(self, "height", int(self.height))

    # -- geometry ----------------------------------------------------------------
    @property
    def tan_range(self) -> tuple[float, float]:
        return math.tan(math.radians(self.elevation_deg[0])), math.tan(math.radians(self.elevation_deg[1]))

    @property
    def f_v(self) -> float:
        """Vertical focal length (px): rows per unit of ``tan(elevation)``."""
        lo, hi = self.tan_range
        return self.height / (hi - lo)

    @property
    def f_u(self) -> float:
        """Columns per radian of azimuth."""
        return self.width / (2 * math.pi)

    def azimuth(self, u: np.ndarray) -> np.ndarray:
        """Azimuth (rad) of columns ``u`` (any shape, fractional allowed)."""
        return math.radians(self.azimuth_left_deg) - (np.asarray(u, float) + 0.5) / self.f_u

    def tan_elevation(self, v: np.ndarray) -> np.ndarray:
        return self.tan_range[1] - (np.asarray(v, float) + 0.5) / self.f_v

    def directions(self, extra_top: int = 0) -> np.ndarray:
        """Cylinder points ``(H + extra_top, W, 3)`` (unit radius) of every pixel, panorama frame;
        ``extra_top`` rows are added above the first row (same ``f_v``)."""
        u = np.arange(self.width, dtype=float)
        v = np.arange(-extra_top, self.height, dtype=float)
        phi = self.azimuth(u)
        t = self.tan_elevation(v)
        out = np.empty((len(v), len(u), 3))
        out[..., 0] = np.cos(phi)[None, :]
        out[..., 1] = np.sin(phi)[None, :]
        out[..., 2] = t[:, None]
        return out

    def pixel_of(self, d_pano: np.ndarray) -> np.ndarray:
        """Panorama pixel ``(..., 2)`` (u, v) of directions ``(..., 3)`` (panorama frame); the
        column is wrapped into ``[-0.5, W - 0.5)``."""
        d = np.asarray(d_pano, float)
        rho = np.hypot(d[..., 0], d[..., 1])
        phi = np.arctan2(d[..., 1], d[..., 0])
        u = (math.radians(self.azimuth_left_deg) - phi) * self.f_u - 0.5
        u = np.mod(u + 0.5, self.width) - 0.5
        with np.errstate(divide="ignore", invalid="ignore"):
            v = (self.tan_range[1] - d[..., 2] / rho) * self.f_v - 0.5
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "elevation_deg": list(self.elevation_deg),
                "azimuth_left_deg": self.azimuth_left_deg}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PanoramaSpec":
        return cls(int(d["width"]), d.get("height"), tuple(d.get("elevation_deg", (-50.0, 3.0))),
                   float(d.get("azimuth_left_deg", 180.0)))


@dataclass(frozen=True, eq=False)
class Expansion:
    """Where each panorama pixel samples the image, and its ray.

    ``map_x``, ``map_y`` ``(H + extra_top, W)`` float32 image pixels (-1 where the pixel sees no
    mirror), ``valid`` bool; ``ray_origin``, ``ray_direction`` ``(H + extra_top, W, 3)`` float32 in
    the rig frame (mm; unit directions): the ray each pixel images, for triangulation.
    ``T_rig_pano`` ``(4, 4)``: the panorama frame in the rig frame.
    """

    spec: PanoramaSpec
    camera: str
    method: str
    image_size: tuple[int, int]            # (width, height) of the images this map samples
    T_rig_pano: np.ndarray
    map_x: np.ndarray
    map_y: np.ndarray
    valid: np.ndarray
    ray_origin: np.ndarray
    ray_direction: np.ndarray
    extra_top: int = 0
    info: dict[str, Any] = field(default_factory=dict)
    _fixed: Any = field(default=None, repr=False, compare=False)

    @property
    def viewpoint_rig(self) -> np.ndarray:
        return self.T_rig_pano[:3, 3].copy()

    def apply(self, image: np.ndarray, interpolation: str = "linear") -> np.ndarray:
        """Panorama of ``image`` (``(h, w)`` or ``(h, w, C)``, any dtype cv2 remaps); pixels
        without mirror are 0.  Raises :class:`InputError` for an image of the wrong size."""
        import cv2

        h, w = image.shape[:2]
        if (w, h) != tuple(self.image_size):
            raise InputError(f"image is {w}x{h} px but the expansion of camera {self.camera!r} was made for "
                             f"{self.image_size[0]}x{self.image_size[1]}", field="image")
        flag = {"linear": cv2.INTER_LINEAR, "cubic": cv2.INTER_CUBIC, "nearest": cv2.INTER_NEAREST}[interpolation]
        if not image.flags.c_contiguous:
            image = np.ascontiguousarray(image)
        if flag == cv2.INTER_LINEAR and image.dtype == np.uint8:
            # fixed-point maps (1/32 px): about twice as fast as float maps, made once
            if self._fixed is None:
                object.__setattr__(self, "_fixed", cv2.convertMaps(self.map_x, self.map_y, cv2.CV_16SC2))
            m1, m2 = self._fixed
            return cv2.remap(image, m1, m2, interpolation=flag, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        return cv2.remap(image, self.map_x, self.map_y, interpolation=flag, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def rows(self, first: int, count: int) -> "Expansion":
        """The rows ``first .. first + count`` (indices into the stored rows)."""
        sl = slice(first, first + count)
        return replace(self, map_x=self.map_x[sl], map_y=self.map_y[sl], valid=self.valid[sl],
                       ray_origin=self.ray_origin[sl], ray_direction=self.ray_direction[sl], _fixed=None)

    def to_npz(self, path) -> None:
        import json

        np.savez_compressed(path, map_x=self.map_x, map_y=self.map_y, valid=self.valid, ray_origin=self.ray_origin,
                            ray_direction=self.ray_direction, T_rig_pano=self.T_rig_pano,
                            meta=json.dumps({"spec": self.spec.to_dict(), "camera": self.camera, "method": self.method,
                                             "image_size": list(self.image_size), "extra_top": self.extra_top,
                                             "info": self.info}))

    @classmethod
    def from_npz(cls, path) -> "Expansion":
        import json

        z = np.load(path)
        m = json.loads(str(z["meta"]))
        return cls(PanoramaSpec.from_dict(m["spec"]), m["camera"], m["method"], tuple(m["image_size"]), z["T_rig_pano"],
                   z["map_x"], z["map_y"], z["valid"], z["ray_origin"], z["ray_direction"], int(m["extra_top"]), m["info"])


def axis_distance(p_rig: np.ndarray, T_rig_pano: np.ndarray) -> np.ndarray:
    """Horizontal distance (mm) of points ``(..., 3)`` (rig frame) from the panorama's axis (its ``z``
    through its origin): the distance ``Y`` of Ozawa's formula."""
    rel = np.asarray(p_rig) - T_rig_pano[:3, 3]
    z = T_rig_pano[:3, 2]
    return np.linalg.norm(rel - (rel @ z)[..., None] * z, axis=-1)


# ----------------------------------------------------------------------------- central (closed form)
def central_reflection_points(v_mirror: np.ndarray, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
    """Where rays towards the inner focus meet the hyperboloid (closed form).

    ``v_mirror`` ``(..., 3)``: directions from the inner focus ``F1 = (0, 0, b - c)`` towards the
    world (mirror frame).  The line ``F1 + t v`` meets the sheet through the vertex at
    ``t = a^2 / (c v_z + b |v|)`` (substitute into ``(z - b)^2/b^2 - r^2/a^2 = 1`` with
    ``c^2 - b^2 = a^2``).  Returns ``(P (..., 3), ok (...))``; ``ok`` is false where ``t <= 0``.
    """
    v = np.asarray(v_mirror, float)
    c = math.hypot(a, b)
    den = c * v[..., 2] + b * np.linalg.norm(v, axis=-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = a * a / den
    ok = np.isfinite(t) & (t > 0)
    P = v * np.where(ok, t, np.nan)[..., None]
    P[..., 2] += b - c
    return P, ok


def ozawa_image_point(X: np.ndarray, Y: np.ndarray, Z: np.ndarray, a: float, b: float, f: float,
                      xc: float = 0.0, yc: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Ozawa et al.'s (Sensors 2023, Sect. 2.3) image point of a world point, literally:

    ``x = a^2 f X / ((b^2 + c^2) Z - 2 b c sqrt(X^2 + Y^2 + Z^2)) + x_c`` (and ``y`` with ``Y``),
    with ``(X, Y, Z)`` relative to the mirror's focus, ``Z`` along the axis pointing away from
    the camera, ``f`` in pixels.  Kept as the reference the closed-form expansion is tested against.
    """
    c = math.hypot(a, b)
    den = (b * b + c * c) * Z - 2 * b * c * np.sqrt(X * X + Y * Y + Z * Z)
    return a * a * f * X / den + xc, a * a * f * Y / den + yc


def central_expansion(spec: PanoramaSpec, a: float, b: float, intrinsics: PinholeCamera, T_mirror_cam: np.ndarray,
                      T_rig_mirror: np.ndarray, T_rig_pano: np.ndarray, r_range: tuple[float, float],
                      camera: str = "camera", extra_top: int = 0) -> Expansion:
    """Exact central expansion of a hyperbolic mirror (camera at its outer focus).

    ``T_rig_pano``: the panorama frame (origin: the mirror's inner focus); ``T_rig_mirror``,
    ``T_mirror_cam`` place the mirror and the camera (their nominal poses: the model is central
    only when the pinhole sits at the outer focus).  Pixels whose reflection point falls outside
    ``r_range`` (mm) or outside the image are invalid.
    """
    d_pano = spec.directions(extra_top)
    T_mirror_pano = invert_T(T_rig_mirror) @ T_rig_pano
    v_m = apply_R(T_mirror_pano, d_pano)
    P, ok = central_reflection_points(v_m, a, b)
    r = np.hypot(P[..., 0], P[..., 1])
    ok &= (r >= r_range[0]) & (r <= r_range[1])
    p_cam = apply_T(invert_T(T_mirror_cam), np.where(ok[..., None], P, 0.0))
    ok &= p_cam[..., 2] > 0
    px = intrinsics.project(np.where(ok[..., None], p_cam, [0.0, 0.0, 1.0]))
    ok &= intrinsics.in_image(px)
    origin = np.broadcast_to(T_rig_pano[:3, 3], d_pano.shape)
    dirs = apply_R(T_rig_pano, d_pano / np.linalg.norm(d_pano, axis=-1, keepdims=True))
    return _finish(spec, camera, "central", intrinsics, T_rig_pano, px, ok, origin, dirs, extra_top,
                   {"a_mm": a, "b_mm": b, "c_mm": math.hypot(a, b), "f_px": intrinsics.fx})


# ----------------------------------------------------------------------------- model based (reflection solve)
def model_expansion(spec: PanoramaSpec, sensor, *, radius_mm: float = 3000.0, camera: str = "camera",
                    extra_top: int = 0, step: int = 8, progress=None, compiled: bool = True) -> Expansion:
    """Expansion of any mirror surface and camera pose by the reflection solve.

    ``sensor``: a camera and its mirror (a :class:`~mirrorlab.stereo.geometry.SensorGeometry`): its ``surface``
    (mirror frame), ``intrinsics``, ``T_mirror_cam``, ``T_rig_mirror``, ``T_rig_pano`` and the stereo part's radii
    ``r_range``.

    Each pixel's point ``radius_mm * (cos phi, sin phi, tan e)`` of the panorama frame is
    projected into the camera through ``surface`` (mirror frame, ``T_rig_mirror``);
    the solve runs from a radius search on every ``step``-th row and column, from the
    interpolated reflection points (a warm start) everywhere else, and from the search again on
    the pixels within ``step`` of the coarse solve's region that the interpolation does not
    reach.  The stored ray of a pixel is the reflected ray through its reflection point (exact
    at every distance).  ``compiled``: solve with the numba kernel where it supports ``surface``
    (every surface model of this package: about 10 times faster at 2048 px, see
    ``results/bench/projection.json``; the same maps up to rounding), else with numpy.
    """
    import cv2

    from ..geometry.projection import reflection_points

    surface, intrinsics, r_range = sensor.surface, sensor.intrinsics, sensor.r_range
    T_mirror_cam, T_rig_mirror, T_rig_pano = sensor.T_mirror_cam, sensor.T_rig_mirror, sensor.T_rig_pano
    d_pano = spec.directions(extra_top)
    H, W = d_pano.shape[:2]
    T_mirror_pano = invert_T(T_rig_mirror) @ T_rig_pano
    X_m = apply_T(T_mirror_pano, radius_mm * d_pano)
    c_m = T_mirror_cam[:3, 3]
    iy = np.unique(np.r_[np.arange(0, H, step), H - 1])
    ix = np.unique(np.r_[np.arange(0, W, step), W - 1])
    Xc = X_m[np.ix_(iy, ix)]
    refl_c = reflection_points(surface, np.broadcast_to(c_m, Xc.shape), Xc, r_range, compiled=compiled)
    xy_c = np.where(refl_c.converged[..., None], refl_c.point[..., :2], np.nan).astype(np.float32)
    if progress:
        progress(f"coarse solve {len(iy)}x{len(ix)}: {int(refl_c.converged.sum())} converged")
    # interpolate the coarse reflection points to every pixel (bilinear on the coarse grid)
    gy = np.interp(np.arange(H), iy, np.arange(len(iy))).astype(np.float32)
    gx = np.interp(np.arange(W), ix, np.arange(len(ix))).astype(np.float32)
    mx, my = np.meshgrid(gx, gy)
    start = np.stack([cv2.remap(np.ascontiguousarray(xy_c[..., k]), mx, my, cv2.INTER_LINEAR,
                                borderMode=cv2.BORDER_REPLICATE) for k in range(2)], -1).astype(float)
    have = np.all(np.isfinite(start), -1)
    P = np.full((H, W, 3), np.nan)
    conv = np.zeros((H, W), bool)
    cc = np.broadcast_to(c_m, (int(have.sum()), 3))
    rw = reflection_points(surface, cc, X_m[have], r_range, start_xy=start[have], compiled=compiled)
    P[have] = rw.point
    conv[have] = rw.converged
    # pixels next to the edge of the coarse solve's region: a full search
    edge = ~have
    if edge.any():
        near = cv2.dilate(have.astype(np.uint8), np.ones((2 * step + 1, 2 * step + 1), np.uint8)).astype(bool) & edge
        if near.any():
            re = reflection_points(surface, np.broadcast_to(c_m, (int(near.sum()), 3)), X_m[near], r_range,
                                   compiled=compiled)
            P[near] = re.point
            conv[near] = re.converged
    ok = conv.copy()
    p_cam = apply_T(invert_T(T_mirror_cam), np.where(ok[..., None], P, [0.0, 0.0, 0.0]))
    ok &= p_cam[..., 2] > 0
    px = intrinsics.project(np.where(ok[..., None], p_cam, [0.0, 0.0, 1.0]))
    ok &= intrinsics.in_image(px)
    dirs_m = X_m - P
    dirs_m /= np.linalg.norm(dirs_m, axis=-1, keepdims=True)
    origin = apply_T(T_rig_mirror, np.where(ok[..., None], P, 0.0))
    dirs = apply_R(T_rig_mirror, np.where(ok[..., None], dirs_m, 0.0))
    return _finish(spec, camera, "model", intrinsics, T_rig_pano, px, ok, origin, dirs, extra_top,
                   {"radius_mm": radius_mm, "coarse_step": step})


def _finish(spec, camera, method, K, T_rig_pano, px, ok, origin, dirs, extra_top, info) -> Expansion:
    map_x = np.where(ok, px[..., 0], -1.0).astype(np.float32)
    map_y = np.where(ok, px[..., 1], -1.0).astype(np.float32)
    info = {**info, "valid_fraction": float(ok[extra_top:].mean())}
    return Expansion(spec, camera, method, (K.width, K.height), np.asarray(T_rig_pano, float), map_x, map_y, ok,
                     np.ascontiguousarray(origin, np.float32), np.ascontiguousarray(dirs, np.float32), int(extra_top), info)
