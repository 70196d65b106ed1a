"""Sensor model applied to the linear render (pure numpy): exposure, shot and read noise,
response curve and quantisation.  Seeded: the same seed gives the same image.

The noise is drawn with a fixed number of random numbers per pixel (two standard normals: shot,
read), so the noise image is a continuous function of the radiance: a render that differs in the
last bits (drjit compiles for the host CPU's vector width, see README "Determinism") gives the
same noise realisation and changes a pixel by at most one grey level where its value sits on a
quantisation step.  numpy's Poisson sampler would not: it is a rejection sampler whose number of
draws depends on the mean, so one changed pixel shifts the random stream for the rest of the
image (measured: 3 to 74 % of the pixels of an 800 x 600 image changed between an AVX2 and an
AVX-512 render whose radiances differ by at most 1e-5 relative).

Shot noise is Poisson in electrons: exactly, by inverting the cumulative distribution at
``Phi(z)``, for means below :data:`EXACT_BELOW_E`; above, by the Cornish-Fisher quantile
``mu + sqrt(mu) z + (z^2 - 1) / 6`` (mean, variance and skewness of the Poisson law; the next term
is below 1/(36 sqrt(mu)) electrons).
"""

from __future__ import annotations

import numpy as np

from ..scene.scene import SensorModel

__all__ = ["apply_sensor", "srgb_encode", "poisson_quantile", "EXACT_BELOW_E", "NOISE_MODEL"]

#: names the way the noise is drawn; part of a dataset's configuration, so that a dataset rendered
#: with another noise model is never resumed with this one
NOISE_MODEL = "normal-draws-2/poisson-quantile"

#: mean (electrons) below which the Poisson quantile is computed exactly
EXACT_BELOW_E = 40.0


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer curve of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def poisson_quantile(mu: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Poisson(``mu``) deviates from standard normal deviates ``z`` (same shape), one per value.

    Monotone in ``z`` and in ``mu``; exact (the ``Phi(z)`` quantile) for ``mu < EXACT_BELOW_E``,
    Cornish-Fisher above (not integer there: the electrons are summed with read noise and
    quantised afterwards).
    """
    from scipy.special import ndtr

    mu = np.asarray(mu, float)
    z = np.asarray(z, float)
    out = np.where(mu > 0.0, mu + np.sqrt(mu) * z + (z * z - 1.0) / 6.0, 0.0)   # no light, no shot noise
    low = (mu > 0.0) & (mu < EXACT_BELOW_E)
    if low.any():
        out[low] = _poisson_quantile_exact(mu[low], z[low])
    return np.maximum(out, 0.0)


def _poisson_quantile_exact(m: np.ndarray, z: np.ndarray) -> np.ndarray:
    """The smallest ``k`` with ``P(K <= k) >= Phi(z)`` for ``K ~ Poisson(m)``, ``m < EXACT_BELOW_E``
    (1-D arrays): the cumulative distribution summed term by term."""
    from scipy.special import ndtr

    u = ndtr(z)
    p = np.exp(-m)        # P(K = 0)
    c = p.copy()          # P(K <= k)
    k = np.zeros_like(m)
    kmax = int(EXACT_BELOW_E + 12.0 * np.sqrt(EXACT_BELOW_E)) + 12   # P(K > kmax) < 1e-20 for every m here
    for j in range(1, kmax + 1):
        above = u > c
        if not above.any():
            break
        k += above
        p = p * m / j
        c = c + p
    return k


def apply_sensor(radiance: np.ndarray, model: SensorModel, seed: int) -> np.ndarray:
    """Digital image (``uint8`` or ``uint16``, same shape) from linear radiance ``(H, W, C)``."""
    e = np.clip(radiance.astype(np.float64), 0.0, None) * (model.exposure * model.full_well_e)
    if model.noise:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E46]))
        z = rng.standard_normal((2,) + e.shape)
        e = poisson_quantile(e, z[0]) + model.read_noise_e * z[1]
    v = np.clip(e / model.full_well_e, 0.0, 1.0)
    if model.response == "srgb":
        v = srgb_encode(v)
    top = (1 << model.bits) - 1
    return np.rint(v * top).astype(np.uint8 if model.bits == 8 else np.uint16)
