"""The shared surface interface: sag, gradient, normal, parameter vector.

Every mirror surface model is a height field ``z = s(r, phi)`` in the mirror
frame of :mod:`mirrorlab.frames` (mm, rad), with the reflective side facing
``+z``.  Models implement one method, :meth:`Surface.derivatives`, returning
the sag and its polar partial derivatives; everything else (Cartesian
gradients, unit normals, second derivatives in x/y) is derived here once.

All functions are vectorised: ``r`` and ``phi`` broadcast against each other
and results have their broadcast shape ``(...,)``; normals are ``(..., 3)``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar, NamedTuple

import numpy as np

__all__ = ["Sag", "Surface", "register_surface", "surface_from_dict", "SURFACE_KINDS"]

# radius below which polar -> Cartesian conversion uses this radius instead
# (the polar form is singular on the axis); far below any length that matters
_R_AXIS = 1e-9


class Sag(NamedTuple):
    """Sag and polar partial derivatives at ``(r, phi)``; all ``(...,)`` arrays.

    Units: ``z`` mm; ``z_r`` dimensionless; ``z_phi`` mm/rad; ``z_rr`` 1/mm;
    ``z_rphi`` 1/rad; ``z_phiphi`` mm/rad^2.  Second-order entries are ``None``
    when only first order was asked for.
    """

    z: np.ndarray
    z_r: np.ndarray
    z_phi: np.ndarray
    z_rr: np.ndarray | None = None
    z_rphi: np.ndarray | None = None
    z_phiphi: np.ndarray | None = None


SURFACE_KINDS: dict[str, type["Surface"]] = {}


def register_surface(cls: type["Surface"]) -> type["Surface"]:
    """Class decorator: make ``cls`` reachable from :func:`surface_from_dict` by its ``kind``."""
    SURFACE_KINDS[cls.kind] = cls
    return cls


def surface_from_dict(d: dict[str, Any]) -> "Surface":
    """Rebuild any registered surface model from its :meth:`Surface.to_dict` form."""
    from ..errors import InputError

    kind = d.get("kind") if isinstance(d, dict) else None
    if kind not in SURFACE_KINDS:
        raise InputError(f"unknown surface kind {kind!r} (known: {', '.join(sorted(SURFACE_KINDS))})", field="kind")
    return SURFACE_KINDS[kind].from_dict(d)


class Surface(ABC):
    """Abstract mirror surface ``z = s(r, phi)`` (mm, rad), reflective side towards ``+z``."""

    kind: ClassVar[str]

    # -- the one method a model implements ---------------------------------------
    @abstractmethod
    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        """Sag and polar derivatives up to ``order`` (1 or 2) at ``(r, phi)`` (mm, rad)."""

    # -- parameter vector view (calibration optimises it) ----------------------------
    @property
    @abstractmethod
    def param_names(self) -> tuple[str, ...]:
        """Names of the entries of :attr:`params`, in order."""

    @property
    @abstractmethod
    def params(self) -> np.ndarray:
        """Parameter vector ``(P,)`` (a fresh copy)."""

    @abstractmethod
    def with_params(self, params: np.ndarray) -> "Surface":
        """A new surface of the same model with parameter vector ``params`` ``(P,)``."""

    @abstractmethod
    def to_dict(self) -> dict[str, Any]:
        """Plain data with a ``kind`` key; :func:`surface_from_dict` inverts it."""

    @classmethod
    @abstractmethod
    def from_dict(cls, d: dict[str, Any]) -> "Surface":
        """Inverse of :meth:`to_dict`."""

    # -- derived, shared by all models ---------------------------------------------------
    def sag(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Height ``z`` (mm) at ``(r, phi)``, shape ``(...,)``."""
        return self.derivatives(r, phi, order=1).z

    def gradient(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Polar gradient ``(..., 2)``: ``[dz/dr, dz/dphi]`` (dimensionless, mm/rad)."""
        d = self.derivatives(r, phi, order=1)
        return np.stack(np.broadcast_arrays(d.z_r, d.z_phi), axis=-1)

    def normal(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Unit normal ``(..., 3)`` in the mirror frame, pointing to ``+z`` (towards the camera)."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        zx, zy = self._cartesian_first(r, phi, self.derivatives(r, phi, order=1))
        n = np.stack([-zx, -zy, np.ones_like(zx)], axis=-1)
        return n / np.linalg.norm(n, axis=-1, keepdims=True)

    def point(self, r: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Surface point ``p_mirror`` ``(..., 3)`` (mm) at ``(r, phi)``."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        return np.stack([r * np.cos(phi), r * np.sin(phi), self.sag(r, phi)], axis=-1)

    # Cartesian forms: what ray tracing and the reflection solve use
    def sag_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Height ``z`` (mm) at mirror-frame ``(x, y)`` (mm)."""
        return self.sag(np.hypot(x, y), np.arctan2(y, x))

    def normal_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Unit normal ``(..., 3)`` at mirror-frame ``(x, y)`` (mm)."""
        return self.normal(np.hypot(x, y), np.arctan2(y, x))

    def derivatives_xy(self, x: np.ndarray, y: np.ndarray, order: int = 1) -> tuple[np.ndarray, ...]:
        """Cartesian ``(z, z_x, z_y)`` or, for ``order=2``, ``(z, z_x, z_y, z_xx, z_xy, z_yy)``.

        Units mm, dimensionless, 1/mm.  On the axis (``r < 1e-9`` mm) the polar
        form is evaluated at ``r = 1e-9`` mm.
        """
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        r = np.hypot(x, y)
        phi = np.arctan2(y, x)
        r = np.maximum(r, _R_AXIS)
        d = self.derivatives(r, phi, order=order)
        zx, zy = self._cartesian_first(r, phi, d)
        if order < 2:
            return d.z, zx, zy
        c, s = np.cos(phi), np.sin(phi)
        ir = 1.0 / r
        zr, zp, zrr, zrp, zpp = d.z_r, d.z_phi, d.z_rr, d.z_rphi, d.z_phiphi
        zxx = c * c * zrr - 2 * s * c * ir * zrp + s * s * ir * ir * zpp + s * s * ir * zr + 2 * s * c * ir * ir * zp
        zyy = s * s * zrr + 2 * s * c * ir * zrp + c * c * ir * ir * zpp + c * c * ir * zr - 2 * s * c * ir * ir * zp
        zxy = (s * c * zrr + (c * c - s * s) * ir * zrp - s * c * ir * ir * zpp - s * c * ir * zr
               - (c * c - s * s) * ir * ir * zp)
        return d.z, zx, zy, zxx, zxy, zyy

    @staticmethod
    def _cartesian_first(r: np.ndarray, phi: np.ndarray, d: Sag) -> tuple[np.ndarray, np.ndarray]:
        c, s = np.cos(phi), np.sin(phi)
        rr = np.maximum(r, _R_AXIS)
        zp_over_r = np.where(r > _R_AXIS, d.z_phi / rr, 0.0)
        return c * d.z_r - s * zp_over_r, s * d.z_r + c * zp_over_r

    # -- conveniences -----------------------------------------------------------------------
    @property
    def n_params(self) -> int:
        return len(self.param_names)

    def __repr__(self) -> str:  # short: parameter vectors can be long
        return f"{type(self).__name__}(kind={self.kind!r}, n_params={self.n_params})"
