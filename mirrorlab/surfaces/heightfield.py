"""Gridded height field: the representation of a deformed, ground-truth surface.

``z(r, phi) = base(r, phi) + dz(r, phi)`` where ``base`` is an analytic surface
(usually the design) and ``dz`` is given on a regular polar grid

* ``r_i = r_min + i (r_max - r_min) / (n_r - 1)``, ``i = 0 .. n_r - 1`` (mm),
* ``phi_j = 2 pi j / n_phi``, ``j = 0 .. n_phi - 1`` (rad),

and interpolated by a tensor-product cubic B-spline: periodic in phi; in r the
end second derivatives are estimated from the samples (see ``_radial_coeffs_1d``).  The spline passes through every sample, is C2, and its
gradient and second derivatives are the exact derivatives of the interpolant,
so normals and sag are always consistent.  Storing only the deviation keeps the
large-scale shape analytic (exact) and the grid's values small, so float32
storage (EXR) loses nothing that matters (~1e-8 mm for +-0.25 mm).

Outside ``[r_min, r_max]`` the deviation continues linearly in ``r`` from the
edge circle (value and slope continuous), so points a rounding error outside
the grid get the same normal as points just inside.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.linalg import solve_banded

from ..serialize import decode_array, encode_array
from .base import Sag, Surface, register_surface, surface_from_dict

__all__ = ["HeightField", "bspline_coefficients", "bspline_basis", "coefficient_map"]


def _radial_coeffs_1d(f: np.ndarray) -> np.ndarray:
    """Cubic B-spline coefficients along axis 0; returns ``(n + 2, ...)`` including the two ghosts.

    End conditions: the second derivative at each end is set to its one-sided
    second-order estimate from the samples, ``(2 f0 - 5 f1 + 4 f2 - f3) / h^2``
    (``n >= 4``), so the ends are as accurate as the interior (O(h^4)) instead
    of being forced flat as a natural spline would; natural ends for ``n < 4``.
    """
    n = f.shape[0]
    if n < 2:
        raise ValueError("need at least 2 radial samples")
    C = np.empty((n + 2,) + f.shape[1:])
    if n >= 4:
        d0 = 2 * f[0] - 5 * f[1] + 4 * f[2] - f[3]        # h^2 f''(r_min)
        d1 = 2 * f[-1] - 5 * f[-2] + 4 * f[-3] - f[-4]    # h^2 f''(r_max)
    else:
        d0 = d1 = np.zeros(f.shape[1:])
    # with C_-1 - 2 C_0 + C_1 = d0 and C_-1 + 4 C_0 + C_1 = 6 f_0:  C_0 = f_0 - d0 / 6
    C[1] = f[0] - d0 / 6.0
    C[n] = f[-1] - d1 / 6.0
    if n > 2:
        m = n - 2
        rhs = 6.0 * f[1:-1].copy()
        rhs[0] -= C[1]
        rhs[-1] -= C[n]
        ab = np.zeros((3, m))
        ab[0, 1:] = 1.0
        ab[1, :] = 4.0
        ab[2, :-1] = 1.0
        C[2:n] = solve_banded((1, 1), ab, rhs.reshape(m, -1)).reshape(rhs.shape)
    C[0] = d0 + 2.0 * C[1] - C[2]
    C[n + 1] = d1 + 2.0 * C[n] - C[n - 1]
    return C


def _periodic_coeffs(f: np.ndarray, axis: int) -> np.ndarray:
    """Periodic cubic B-spline coefficients along ``axis`` (circulant solve by FFT)."""
    n = f.shape[axis]
    k = np.arange(n)
    denom = (4.0 + 2.0 * np.cos(2.0 * np.pi * k / n)) / 6.0
    shape = [1] * f.ndim
    shape[axis] = n
    return np.real(np.fft.ifft(np.fft.fft(f, axis=axis) / denom.reshape(shape), axis=axis))


def bspline_coefficients(values: np.ndarray) -> np.ndarray:
    """Coefficients ``(n_r + 2, n_phi)`` interpolating ``values`` ``(n_r, n_phi)``."""
    return _radial_coeffs_1d(_periodic_coeffs(np.asarray(values, float), axis=1))


def bspline_basis(t: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
    """Uniform cubic B-spline basis on ``t in [0, 1]`` and derivatives, each ``(..., 4)``."""
    t2, t3 = t * t, t * t * t
    u = 1.0 - t
    b0 = np.stack([u * u * u, 3 * t3 - 6 * t2 + 4, -3 * t3 + 3 * t2 + 3 * t + 1, t3], axis=-1) / 6.0
    b1 = np.stack([-u * u, 3 * t2 - 4 * t, -3 * t2 + 2 * t + 1, t2], axis=-1) / 2.0
    if order < 2:
        return b0, b1
    b2 = np.stack([u, 3 * t - 2, -3 * t + 1, t], axis=-1)
    return b0, b1, b2


@functools.lru_cache(maxsize=16)
def coefficient_map(n_r: int, n_phi: int) -> np.ndarray:
    """``((n_r + 2) * n_phi, n_r * n_phi)`` matrix taking a height field's grid values (its parameters,
    row-major) to its B-spline coefficients (ghost rows included): the interpolation is linear, so
    a sag derivative per coefficient times this is the derivative per grid value."""
    eye = np.eye(n_r * n_phi)
    cols = [bspline_coefficients(eye[k].reshape(n_r, n_phi)).ravel() for k in range(n_r * n_phi)]
    out = np.stack(cols, axis=1)
    out.flags.writeable = False
    return out


@register_surface
@dataclass(frozen=True, eq=False)
class HeightField(Surface):
    """Analytic ``base`` plus a cubic-B-spline deviation grid ``values`` ``(n_r, n_phi)`` (mm).

    ``base`` may be ``None`` (a pure gridded surface).  Parameter vector: the
    grid values, flattened row-major (radius-major).
    """

    values: np.ndarray = field(repr=False)
    r_min: float
    r_max: float
    base: Surface | None = None
    kind = "heightfield"

    def __post_init__(self) -> None:
        v = np.array(self.values, dtype=float)
        if v.ndim != 2 or v.shape[0] < 2 or v.shape[1] < 3:
            raise ValueError(f"values must be (n_r >= 2, n_phi >= 3), got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError("height field values must be finite")
        if not self.r_max > self.r_min >= 0:
            raise ValueError(f"need 0 <= r_min < r_max, got {self.r_min}, {self.r_max}")
        v.setflags(write=False)
        object.__setattr__(self, "values", v)

    # -- construction -------------------------------------------------------------
    @classmethod
    def sample(
        cls,
        deviation: Callable[[np.ndarray, np.ndarray], np.ndarray],
        r_min: float,
        r_max: float,
        n_r: int,
        n_phi: int,
        base: Surface | None = None,
    ) -> "HeightField":
        """Sample ``deviation(r, phi)`` (mm) on the grid and interpolate it."""
        r, phi = cls.grid_axes(r_min, r_max, n_r, n_phi)
        R, P = np.meshgrid(r, phi, indexing="ij")
        return cls(np.asarray(deviation(R, P), float), r_min, r_max, base)

    @staticmethod
    def grid_axes(r_min: float, r_max: float, n_r: int, n_phi: int) -> tuple[np.ndarray, np.ndarray]:
        """The sample radii ``(n_r,)`` (mm) and angles ``(n_phi,)`` (rad) of a grid."""
        return np.linspace(r_min, r_max, n_r), 2.0 * np.pi * np.arange(n_phi) / n_phi

    @property
    def shape(self) -> tuple[int, int]:
        return self.values.shape  # type: ignore[return-value]

    @property
    def radii(self) -> np.ndarray:
        return self.grid_axes(self.r_min, self.r_max, *self.shape)[0]

    @property
    def angles(self) -> np.ndarray:
        return self.grid_axes(self.r_min, self.r_max, *self.shape)[1]

    @functools.cached_property
    def _coeffs(self) -> np.ndarray:
        return bspline_coefficients(self.values)

    # -- evaluation -------------------------------------------------------------------
    def cells(self, r: np.ndarray, phi: np.ndarray):
        """Grid cell of each ``(r, phi)``: ``i, tr`` (radial index, fraction), ``j, tp`` (angular),
        and the steps ``hr`` (mm), ``hp`` (rad); radii outside the grid go to its edge cells."""
        n_r, n_phi = self.shape
        hr = (self.r_max - self.r_min) / (n_r - 1)
        hp = 2.0 * np.pi / n_phi
        u = (np.clip(r, self.r_min, self.r_max) - self.r_min) / hr
        i = np.clip(np.floor(u).astype(np.intp), 0, n_r - 2)
        v = np.mod(phi, 2.0 * np.pi) / hp
        j = np.floor(v).astype(np.intp)
        return i, u - i, np.mod(j, n_phi), v - j, hr, hp

    def deviation_derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        """The gridded part ``dz`` alone and its polar derivatives (same units as :class:`Sag`)."""
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        n_r, n_phi = self.shape
        i, tr, j, tp, hr, hp = self.cells(r, phi)
        inside = (r >= self.r_min) & (r <= self.r_max)
        Br = bspline_basis(tr, order)
        Bp = bspline_basis(tp, order)
        ri = i[..., None] + np.arange(4)                 # ghost-shifted: coeff row i-1+k is index i+k
        pj = np.mod(j[..., None] + np.arange(-1, 3), n_phi)
        C = self._coeffs[ri[..., :, None], pj[..., None, :]]  # (..., 4, 4)

        def contract(br: np.ndarray, bp: np.ndarray) -> np.ndarray:
            return np.einsum("...k,...kl,...l->...", br, C, bp)

        # beyond the grid the deviation continues linearly in r from the edge circle (C1)
        dr = r - np.clip(r, self.r_min, self.r_max)
        z0 = contract(Br[0], Bp[0])
        zr0 = contract(Br[1], Bp[0]) / hr
        zp0 = contract(Br[0], Bp[1]) / hp
        zrp0 = contract(Br[1], Bp[1]) / (hr * hp)
        z = z0 + dr * zr0
        z_p = zp0 + dr * zrp0
        if order < 2:
            return Sag(z, zr0, z_p)
        z_rr = np.where(inside, contract(Br[2], Bp[0]) / (hr * hr), 0.0)
        z_pp = contract(Br[0], Bp[2]) / (hp * hp) + dr * contract(Br[1], Bp[2]) / (hr * hp * hp)
        return Sag(z, zr0, z_p, z_rr, zrp0, z_pp)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        d = self.deviation_derivatives(r, phi, order)
        if self.base is None:
            return d
        b = self.base.derivatives(r, phi, order)
        return Sag(*(None if x is None else x + y for x, y in zip(b, d)))

    # -- parameter view ----------------------------------------------------------------------
    @property
    def param_names(self) -> tuple[str, ...]:
        n_r, n_phi = self.shape
        return tuple(f"dz[{i},{j}]" for i in range(n_r) for j in range(n_phi))

    @property
    def params(self) -> np.ndarray:
        return self.values.ravel().copy()

    def with_params(self, params: np.ndarray) -> "HeightField":
        return HeightField(np.asarray(params, float).reshape(self.shape), self.r_min, self.r_max, self.base)

    @property
    def n_params(self) -> int:
        return int(self.values.size)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "r_min": self.r_min,
            "r_max": self.r_max,
            "base": None if self.base is None else self.base.to_dict(),
            "values": encode_array(self.values),
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "HeightField":
        base = None if d.get("base") is None else surface_from_dict(d["base"])
        return cls(decode_array(d["values"], "values"), float(d["r_min"]), float(d["r_max"]), base)
