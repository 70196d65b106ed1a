"""Pinhole camera with optional radial-tangential distortion (pure array code).

Camera frame as in :mod:`mirrorlab.frames` (OpenCV: ``x`` right, ``y`` down,
``z`` forward).  Pixels follow OpenCV: the centre of the top-left pixel is
``(0, 0)``, so a centred principal point is ``cx = (width - 1) / 2``.
Distortion is OpenCV's five-parameter model ``(k1, k2, p1, p2, k3)`` applied
to normalised coordinates ``(x/z, y/z)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from ..errors import InputError
from ..serialize import dataclass_from_dict, fields_to_dict

__all__ = ["PinholeCamera", "film_window"]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics in pixels; ``dist`` = ``(k1, k2, p1, p2, k3)`` (all zero: ideal pinhole)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise InputError(f"image size must be positive, got {self.width}x{self.height}", field="width")
        if not (self.fx > 0 and self.fy > 0):
            raise InputError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}", field="fx")
        if len(self.dist) != 5:
            raise InputError("dist must have 5 values (k1, k2, p1, p2, k3)", field="dist")
        object.__setattr__(self, "dist", tuple(float(v) for v in self.dist))

    @classmethod
    def from_lens(cls, width: int, height: int, focal_mm: float, pixel_um: float,
                  cx: float | None = None, cy: float | None = None, dist=(0.0,) * 5) -> "PinholeCamera":
        """Square pixels of ``pixel_um`` micrometres behind a lens of ``focal_mm``; centred by default."""
        f = focal_mm / (pixel_um * 1e-3)
        return cls(width, height, f, f, (width - 1) / 2.0 if cx is None else cx,
                   (height - 1) / 2.0 if cy is None else cy, tuple(dist))

    @property
    def K(self) -> np.ndarray:
        """``(3, 3)`` intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in self.dist)

    def scaled(self, s: float) -> "PinholeCamera":
        """Pixels ``s`` times as many per mm of sensor: intrinsics times ``s`` (pixel centres keep
        the OpenCV convention), image size rounded to whole pixels (so the edge may lose a fraction
        of a pixel of field; square pixels stay square)."""
        w, h = max(1, int(round(self.width * s))), max(1, int(round(self.height * s)))
        return PinholeCamera(w, h, self.fx * s, self.fy * s, (self.cx + 0.5) * s - 0.5,
                             (self.cy + 0.5) * s - 0.5, self.dist)

    def undistorted(self) -> "PinholeCamera":
        return PinholeCamera(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    # -- normalised coordinates ---------------------------------------------------
    def distort(self, xn: np.ndarray) -> np.ndarray:
        """Apply distortion to normalised coordinates ``(..., 2)``."""
        if not self.has_distortion:
            return np.asarray(xn, float)
        k1, k2, p1, p2, k3 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
        yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
        return np.stack([xd, yd], axis=-1)

    def undistort(self, xd: np.ndarray, iters: int = 30) -> np.ndarray:
        """Invert :meth:`distort` by Newton iteration (numerical Jacobian-free fixed point + Newton)."""
        xd = np.asarray(xd, float)
        if not self.has_distortion:
            return xd
        x = xd.copy()
        h = 1e-7
        for _ in range(iters):
            f = self.distort(x) - xd
            jx = (self.distort(x + [h, 0.0]) - self.distort(x - [h, 0.0])) / (2 * h)
            jy = (self.distort(x + [0.0, h]) - self.distort(x - [0.0, h])) / (2 * h)
            det = jx[..., 0] * jy[..., 1] - jy[..., 0] * jx[..., 1]
            dx = (jy[..., 1] * f[..., 0] - jy[..., 0] * f[..., 1]) / det
            dy = (-jx[..., 1] * f[..., 0] + jx[..., 0] * f[..., 1]) / det
            x = x - np.stack([dx, dy], axis=-1)
            if np.nanmax(np.abs(f)) < 1e-15:
                break
        return x

    # -- projection ---------------------------------------------------------------
    def project(self, p_cam: np.ndarray) -> np.ndarray:
        """Pixels ``(..., 2)`` of camera-frame points ``(..., 3)`` (mm); NaN behind the camera."""
        p = np.asarray(p_cam, float)
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = p[..., :2] / np.where(z > 0, z, np.nan)[..., None]
        xd = self.distort(xn)
        return np.stack([self.fx * xd[..., 0] + self.cx, self.fy * xd[..., 1] + self.cy], axis=-1)

    def distort_jacobian(self, xn: np.ndarray) -> np.ndarray:
        """``(..., 2, 2)`` derivative of :meth:`distort` at normalised coordinates ``(..., 2)``."""
        xn = np.asarray(xn, float)
        J = np.zeros(xn.shape[:-1] + (2, 2))
        if not self.has_distortion:
            J[..., 0, 0] = J[..., 1, 1] = 1.0
            return J
        k1, k2, p1, p2, k3 = self.dist
        x, y = xn[..., 0], xn[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial_dr2 = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
        J[..., 0, 0] = radial + x * dradial_dr2 * 2 * x + 2 * p1 * y + 6 * p2 * x
        J[..., 0, 1] = x * dradial_dr2 * 2 * y + 2 * p1 * x + 2 * p2 * y
        J[..., 1, 0] = y * dradial_dr2 * 2 * x + 2 * p1 * x + 2 * p2 * y
        J[..., 1, 1] = radial + y * dradial_dr2 * 2 * y + 6 * p1 * y + 2 * p2 * x
        return J

    def project_jacobian(self, p_cam: np.ndarray) -> np.ndarray:
        """``(..., 2, 3)`` derivative of :meth:`project` (pixels per mm) at camera-frame points ``(..., 3)``."""
        p = np.asarray(p_cam, float)
        z = p[..., 2]
        xn = p[..., :2] / z[..., None]
        dxn = np.zeros(p.shape[:-1] + (2, 3))
        dxn[..., 0, 0] = dxn[..., 1, 1] = 1.0 / z
        dxn[..., 0, 2] = -xn[..., 0] / z
        dxn[..., 1, 2] = -xn[..., 1] / z
        J = self.distort_jacobian(xn) @ dxn
        J[..., 0, :] *= self.fx
        J[..., 1, :] *= self.fy
        return J

    def rays(self, px: np.ndarray) -> np.ndarray:
        """Unit camera-frame directions ``(..., 3)`` through pixels ``(..., 2)``."""
        px = np.asarray(px, float)
        xd = np.stack([(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy], axis=-1)
        xn = self.undistort(xd)
        d = np.concatenate([xn, np.ones(xn.shape[:-1] + (1,))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    def pixel_grid(self) -> np.ndarray:
        """``(height, width, 2)`` pixel-centre coordinates."""
        u, v = np.meshgrid(np.arange(self.width, dtype=float), np.arange(self.height, dtype=float))
        return np.stack([u, v], axis=-1)

    def in_image(self, px: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether pixels ``(..., 2)`` lie at least ``margin`` px inside the image (NaN: False)."""
        px = np.asarray(px, float)
        with np.errstate(invalid="ignore"):
            return ((px[..., 0] >= -0.5 + margin) & (px[..., 0] <= self.width - 0.5 - margin)
                    & (px[..., 1] >= -0.5 + margin) & (px[..., 1] <= self.height - 0.5 - margin))

    def half_fov_x(self) -> float:
        return math.atan(max(self.cx + 0.5, self.width - 0.5 - self.cx) / self.fx)

    def to_dict(self) -> dict[str, Any]:
        return fields_to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], prefix: str = "camera") -> "PinholeCamera":
        return dataclass_from_dict(cls, d, prefix=prefix, err=InputError)


def film_window(px: np.ndarray, width: int, height: int, margin: float) -> tuple[int, int, int, int] | None:
    """Window ``(x0, y0, w, h)`` of a ``width x height`` film around the finite pixels ``px`` ``(N, 2)``
    plus ``margin`` px, clipped to the film; None if nothing is left."""
    px = px[np.all(np.isfinite(px), -1)]
    if not len(px):
        return None
    x0 = int(max(0, np.floor(px[:, 0].min() - margin)))
    y0 = int(max(0, np.floor(px[:, 1].min() - margin)))
    x1 = int(min(width, np.ceil(px[:, 0].max() + margin) + 1))
    y1 = int(min(height, np.ceil(px[:, 1].max() + margin) + 1))
    if x1 <= x0 or y1 <= y0:
        return None
    # sizes in steps of 64 px: each new film size costs a kernel compilation (about 1 s)
    w = min(width, -(-(x1 - x0) // 64) * 64)
    h = min(height, -(-(y1 - y0) // 64) * 64)
    return (min(x0, width - w), min(y0, height - h), w, h)
