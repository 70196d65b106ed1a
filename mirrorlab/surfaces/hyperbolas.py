"""Jud et al.'s first mirror model: N hyperbolas interpolated around the axis.

``z(r, phi) = b(phi) - b(phi)/a(phi) * sqrt((r - r0)^2 + a(phi)^2)`` (eq. 1),
with ``a`` and ``b`` given at ``N`` equally spaced angles ``phi_k = 2 pi k / N``
and interpolated between them by trigonometric (band-limited, periodic)
interpolation: smooth (C-infinity) in ``phi``, exact at the samples, and
linear in the samples, so ``a(phi) = W(phi) @ a_k`` with the weights below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from .base import Sag, Surface, register_surface

__all__ = ["InterpolatedHyperbolas", "periodic_series", "periodic_weights"]


def periodic_series(samples: np.ndarray, phi: np.ndarray, order: int = 2) -> tuple[np.ndarray, ...]:
    """Trigonometric interpolant of ``samples`` ``(n,)`` at ``2 pi k / n`` and its phi-derivatives.

    Same interpolant as :func:`periodic_weights` (``f = W(phi) @ samples``),
    evaluated through its Fourier coefficients: ``O(n)`` work per point
    instead of ``O(n^2)``.  Returns ``(f, f', f'')`` up to ``order``.
    """
    f = np.asarray(samples, dtype=float)
    n = len(f)
    phi = np.asarray(phi, dtype=float)
    out = [np.full(phi.shape, f.mean())] + [np.zeros(phi.shape) for _ in range(order)]
    if n == 1:
        return tuple(out)
    c = np.fft.rfft(f) / n  # c_m = (1/n) sum_k f_k exp(-i m phi_k)
    for m in range(1, n // 2 + 1):
        nyq = n % 2 == 0 and m == n // 2
        a = (1.0 if nyq else 2.0) * c[m].real
        b = 0.0 if nyq else -2.0 * c[m].imag
        cm, sm = np.cos(m * phi), np.sin(m * phi)
        out[0] = out[0] + a * cm + b * sm
        if order >= 1:
            out[1] = out[1] + m * (-a * sm + b * cm)
        if order >= 2:
            out[2] = out[2] - m * m * (a * cm + b * sm)
    return tuple(out)


def periodic_weights(phi: np.ndarray, n: int, deriv: int = 0) -> np.ndarray:
    """Trigonometric interpolation weights ``(..., n)`` for samples at ``2 pi k / n``.

    ``f(phi) = periodic_weights(phi, n) @ f_k`` interpolates the samples
    ``f_k``; ``deriv`` (0, 1, 2) gives the weights of the derivatives in phi.
    For even ``n`` the Nyquist term is ``cos(n phi / 2)`` (the real interpolant
    of least degree).
    """
    phi = np.asarray(phi, dtype=float)[..., None]
    k = np.arange(n)
    phik = 2.0 * np.pi * k / n
    if n == 1:
        return np.ones(phi.shape[:-1] + (1,)) if deriv == 0 else np.zeros(phi.shape[:-1] + (1,))
    w = np.full(phi.shape[:-1] + (n,), 1.0 / n if deriv == 0 else 0.0)
    m_max = (n - 1) // 2
    for m in range(1, m_max + 1):
        arg = m * (phi - phik)
        if deriv == 0:
            w = w + (2.0 / n) * np.cos(arg)
        elif deriv == 1:
            w = w - (2.0 / n) * m * np.sin(arg)
        else:
            w = w - (2.0 / n) * m * m * np.cos(arg)
    if n % 2 == 0:
        m = n // 2
        sign = np.cos(np.pi * k)  # (-1)^k: cos(m phi_k)
        if deriv == 0:
            w = w + (1.0 / n) * sign * np.cos(m * phi)
        elif deriv == 1:
            w = w - (1.0 / n) * sign * m * np.sin(m * phi)
        else:
            w = w - (1.0 / n) * sign * m * m * np.cos(m * phi)
    return w


@register_surface
@dataclass(frozen=True)
class InterpolatedHyperbolas(Surface):
    """``N`` hyperbolas (eq. 1 of Jud et al.) interpolated in phi; ``N = len(a)``.

    Fields: ``a``, ``b`` (mm, one per sample angle ``2 pi k / N``), ``r0`` (mm,
    fixed radial offset, not a parameter).  Parameter vector
    ``[a_0..a_{N-1}, b_0..b_{N-1}]``.
    """

    a: tuple[float, ...]
    b: tuple[float, ...]
    r0: float = 0.0
    kind = "hyperbola"

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", tuple(float(v) for v in self.a))
        object.__setattr__(self, "b", tuple(float(v) for v in self.b))
        if len(self.a) != len(self.b) or len(self.a) < 1:
            raise ValueError(f"a and b need the same length >= 1, got {len(self.a)} and {len(self.b)}")
        if min(self.a) <= 0 or min(self.b) <= 0:
            raise ValueError("hyperbola parameters a and b must be positive")

    @classmethod
    def uniform(cls, n: int, a: float, b: float, r0: float = 0.0) -> "InterpolatedHyperbolas":
        """``n`` identical hyperbolas: the rotationally symmetric start of a calibration."""
        return cls((a,) * n, (b,) * n, r0)

    @property
    def n(self) -> int:
        return len(self.a)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        a, a1, *a2 = periodic_series(self.a, phi, max(order, 1))
        b, b1, *b2 = periodic_series(self.b, phi, max(order, 1))
        u = r - self.r0
        q = np.sqrt(u * u + a * a)
        # z = b - (b/a) q = b (1 - q/a)
        g = 1.0 - q / a  # z = b g
        z = b * g
        q_r = u / q
        q_a = a / q
        g_r = -q_r / a
        g_a = -q_a / a + q / (a * a)
        z_r = b * g_r
        z_phi = b1 * g + b * g_a * a1
        if order < 2:
            return Sag(z, z_r, z_phi)
        a2, b2 = a2[0], b2[0]
        q_rr = a * a / q**3
        q_ra = -u * a / q**3
        q_aa = u * u / q**3
        g_rr = -q_rr / a
        g_ra = -q_ra / a + q_r / (a * a)
        g_aa = -q_aa / a + 2 * q_a / (a * a) - 2 * q / a**3
        z_rr = b * g_rr
        z_rphi = b1 * g_r + b * g_ra * a1
        z_phiphi = b2 * g + 2 * b1 * g_a * a1 + b * (g_aa * a1 * a1 + g_a * a2)
        return Sag(z, z_r, z_phi, z_rr, z_rphi, z_phiphi)

    @property
    def param_names(self) -> tuple[str, ...]:
        return tuple(f"a{k}" for k in range(self.n)) + tuple(f"b{k}" for k in range(self.n))

    @property
    def params(self) -> np.ndarray:
        return np.array(self.a + self.b, dtype=float)

    def with_params(self, params: np.ndarray) -> "InterpolatedHyperbolas":
        p = np.asarray(params, dtype=float)
        return InterpolatedHyperbolas(tuple(p[: self.n]), tuple(p[self.n :]), self.r0)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "a": list(self.a), "b": list(self.b), "r0": self.r0}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "InterpolatedHyperbolas":
        return cls(tuple(d["a"]), tuple(d["b"]), float(d.get("r0", 0.0)))
