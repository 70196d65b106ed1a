"""Jud et al.'s second and third mirror models: even polynomial, and polynomial plus Fourier.

Even polynomial (eq. 2), with a normalised radius ``rho = r / r_scale``::

    z(r) = a_0 rho + a_1 rho^2 + a_2 rho^4 + ... + a_k rho^(2k)

The coefficients ``a_j`` are in mm; ``r_scale`` (mm, fixed, typically the
mirror's outer radius) keeps them of similar size for the solver.  With
``r_scale = 1`` they are the paper's coefficients.

Polynomial plus Fourier series in phi::

    z(r, phi) = P(rho) + sum_{m=1..M} sum_{l=1..J} rho^l (c_ml cos(m phi) + s_ml sin(m phi))

The asymmetric terms vanish on the axis (so the surface stays continuous
there); ``J`` (``fourier_radial_degree``) sets how freely their amplitude can
vary with radius.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import Sag, Surface, register_surface

__all__ = ["EvenPolynomial", "PolyFourier", "RadialPolynomial", "even_exponents"]


def even_exponents(k: int) -> np.ndarray:
    """Exponents ``[1, 2, 4, ..., 2k]`` of Jud eq. 2 (``k + 1`` terms)."""
    return np.array([1] + [2 * j for j in range(1, k + 1)], dtype=float)


def _powers(rho: np.ndarray, e: np.ndarray, order: int) -> tuple[np.ndarray, ...]:
    """``rho^e`` and its first/second derivatives in rho, shape ``(..., len(e))``."""
    rho = rho[..., None]
    p0 = rho**e
    with np.errstate(divide="ignore", invalid="ignore"):
        p1 = np.where(e >= 1, e * rho ** np.maximum(e - 1, 0), 0.0)
        if order < 2:
            return p0, p1
        p2 = np.where(e >= 2, e * (e - 1) * rho ** np.maximum(e - 2, 0), 0.0)
    return p0, p1, p2


@register_surface
@dataclass(frozen=True)
class EvenPolynomial(Surface):
    """Rotationally symmetric even polynomial (Jud eq. 2); ``coeffs`` in mm, ``r_scale`` in mm."""

    coeffs: tuple[float, ...]
    r_scale: float = 1.0
    kind = "poly"

    def __post_init__(self) -> None:
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))
        if len(self.coeffs) < 2:
            raise ValueError("an even polynomial needs k >= 1 (at least the r and r^2 terms)")
        if not self.r_scale > 0:
            raise ValueError("r_scale must be positive")

    @property
    def k(self) -> int:
        return len(self.coeffs) - 1

    @classmethod
    def fit(cls, r: np.ndarray, z: np.ndarray, k: int, r_scale: float) -> "EvenPolynomial":
        """Least-squares fit of order ``k`` to samples ``z(r)`` (mm)."""
        e = even_exponents(k)
        A = (np.asarray(r, float).ravel() / r_scale)[:, None] ** e
        c, *_ = np.linalg.lstsq(A, np.asarray(z, float).ravel(), rcond=None)
        return cls(tuple(c), r_scale)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        c = np.asarray(self.coeffs)
        s = self.r_scale
        pw = _powers(r / s, even_exponents(self.k), order)
        z = pw[0] @ c
        z_r = (pw[1] @ c) / s
        zero = np.zeros_like(z)
        if order < 2:
            return Sag(z, z_r, zero)
        return Sag(z, z_r, zero, (pw[2] @ c) / (s * s), zero, zero)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"a{j}" for j in range(self.k + 1))

    @property
    def params(self) -> np.ndarray:
        return np.array(self.coeffs, dtype=float)

    def with_params(self, params: np.ndarray) -> "EvenPolynomial":
        return EvenPolynomial(tuple(np.asarray(params, float)), self.r_scale)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "coeffs": list(self.coeffs), "r_scale": self.r_scale}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "EvenPolynomial":
        return cls(tuple(d["coeffs"]), float(d.get("r_scale", 1.0)))


@register_surface
@dataclass(frozen=True)
class PolyFourier(Surface):
    """Even polynomial plus a Fourier series in phi (Jud et al.'s third model).

    ``coeffs``: radial polynomial (mm), as :class:`EvenPolynomial`.
    ``fourier``: shape ``(M, J, 2)`` flattened; entry ``[m-1, l-1, 0]`` is
    ``c_ml`` (cosine), ``[m-1, l-1, 1]`` is ``s_ml`` (sine), in mm.
    """

    coeffs: tuple[float, ...]
    fourier: tuple[float, ...]
    n_harmonics: int
    fourier_radial_degree: int = 2
    r_scale: float = 1.0
    kind = "polyfourier"

    def __post_init__(self) -> None:
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))
        object.__setattr__(self, "fourier", tuple(float(c) for c in self.fourier))
        if len(self.coeffs) < 2:
            raise ValueError("the radial polynomial needs k >= 1")
        if len(self.fourier) != 2 * self.n_harmonics * self.fourier_radial_degree:
            raise ValueError(f"fourier needs 2*M*J = {2 * self.n_harmonics * self.fourier_radial_degree} values, "
                             f"got {len(self.fourier)}")

    @classmethod
    def from_polynomial(cls, poly: EvenPolynomial, n_harmonics: int, fourier_radial_degree: int = 2) -> "PolyFourier":
        """Start from a rotationally symmetric fit with all Fourier terms zero."""
        return cls(poly.coeffs, (0.0,) * (2 * n_harmonics * fourier_radial_degree), n_harmonics,
                   fourier_radial_degree, poly.r_scale)

    @property
    def k(self) -> int:
        return len(self.coeffs) - 1

    def _fourier_array(self) -> np.ndarray:
        return np.asarray(self.fourier).reshape(self.n_harmonics, self.fourier_radial_degree, 2)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        s = self.r_scale
        c = np.asarray(self.coeffs)
        rho = r / s
        pw = _powers(rho, even_exponents(self.k), order)
        z = pw[0] @ c
        z_r = (pw[1] @ c) / s
        z_phi = np.zeros_like(z)
        if order >= 2:
            z_rr = (pw[2] @ c) / (s * s)
            z_rphi = np.zeros_like(z)
            z_phiphi = np.zeros_like(z)
        F = self._fourier_array()
        le = np.arange(1, self.fourier_radial_degree + 1, dtype=float)
        rp = _powers(rho, le, order)
        for m in range(1, self.n_harmonics + 1):
            cm, sm = np.cos(m * phi), np.sin(m * phi)
            A = rp[0] @ F[m - 1, :, 0]   # cosine amplitude at this radius
            Bs = rp[0] @ F[m - 1, :, 1]  # sine amplitude
            A1 = (rp[1] @ F[m - 1, :, 0]) / s
            B1 = (rp[1] @ F[m - 1, :, 1]) / s
            z = z + A * cm + Bs * sm
            z_r = z_r + A1 * cm + B1 * sm
            z_phi = z_phi + m * (-A * sm + Bs * cm)
            if order >= 2:
                A2 = (rp[2] @ F[m - 1, :, 0]) / (s * s)
                B2 = (rp[2] @ F[m - 1, :, 1]) / (s * s)
                z_rr = z_rr + A2 * cm + B2 * sm
                z_rphi = z_rphi + m * (-A1 * sm + B1 * cm)
                z_phiphi = z_phiphi - m * m * (A * cm + Bs * sm)
        if order < 2:
            return Sag(z, z_r, z_phi)
        return Sag(z, z_r, z_phi, z_rr, z_rphi, z_phiphi)

    @property
    def param_names(self) -> tuple[str, ...]:
        names = [f"a{j}" for j in range(self.k + 1)]
        for m in range(1, self.n_harmonics + 1):
            for l in range(1, self.fourier_radial_degree + 1):
                names += [f"c{m}_{l}", f"s{m}_{l}"]
        return tuple(names)

    @property
    def params(self) -> np.ndarray:
        return np.array(self.coeffs + self.fourier, dtype=float)

    def with_params(self, params: np.ndarray) -> "PolyFourier":
        p = np.asarray(params, float)
        n = self.k + 1
        return PolyFourier(tuple(p[:n]), tuple(p[n:]), self.n_harmonics, self.fourier_radial_degree, self.r_scale)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "coeffs": list(self.coeffs), "fourier": list(self.fourier),
                "n_harmonics": self.n_harmonics, "fourier_radial_degree": self.fourier_radial_degree,
                "r_scale": self.r_scale}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolyFourier":
        return cls(tuple(d["coeffs"]), tuple(d["fourier"]), int(d["n_harmonics"]),
                   int(d.get("fourier_radial_degree", 2)), float(d.get("r_scale", 1.0)))


@register_surface
@dataclass(frozen=True)
class RadialPolynomial(Surface):
    """Rotationally symmetric polynomial about a centre radius, for a narrow annulus (a mirror's inner rim)::

        z(r) = sum_j c_j u^j,   u = (r - r_c) / r_half

    ``coeffs`` in mm, ``r_c`` and ``r_half`` in mm (fixed: the annulus's middle and half-width keep ``u`` in
    [-1, 1] there).  The design's rim is a second-order polynomial in ``r``; a cubic leaves room for the print."""

    coeffs: tuple[float, ...]
    r_c: float
    r_half: float
    kind = "radialpoly"

    def __post_init__(self) -> None:
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))
        if len(self.coeffs) < 1:
            raise ValueError("a radial polynomial needs at least one coefficient")
        if not self.r_half > 0:
            raise ValueError("r_half must be positive")

    @classmethod
    def fit(cls, r: np.ndarray, z: np.ndarray, degree: int, r_c: float, r_half: float) -> "RadialPolynomial":
        """Least-squares fit of ``degree`` to samples ``z(r)`` (mm)."""
        u = (np.asarray(r, float).ravel() - r_c) / r_half
        c, *_ = np.linalg.lstsq(u[:, None] ** np.arange(degree + 1), np.asarray(z, float).ravel(), rcond=None)
        return cls(tuple(c), r_c, r_half)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        c = np.asarray(self.coeffs)
        u = (r - self.r_c) / self.r_half
        j = np.arange(len(c), dtype=float)
        p0 = u[..., None] ** j
        p1 = np.where(j >= 1, j * u[..., None] ** np.maximum(j - 1, 0), 0.0)
        z = p0 @ c
        z_r = (p1 @ c) / self.r_half
        zero = np.zeros_like(z)
        if order < 2:
            return Sag(z, z_r, zero)
        p2 = np.where(j >= 2, j * (j - 1) * u[..., None] ** np.maximum(j - 2, 0), 0.0)
        return Sag(z, z_r, zero, (p2 @ c) / self.r_half ** 2, zero, zero)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"c{j}" for j in range(len(self.coeffs)))

    @property
    def params(self) -> np.ndarray:
        return np.array(self.coeffs, dtype=float)

    def with_params(self, params: np.ndarray) -> "RadialPolynomial":
        return RadialPolynomial(tuple(np.asarray(params, float)), self.r_c, self.r_half)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "coeffs": list(self.coeffs), "r_c": self.r_c, "r_half": self.r_half}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "RadialPolynomial":
        return cls(tuple(d["coeffs"]), float(d["r_c"]), float(d["r_half"]))
