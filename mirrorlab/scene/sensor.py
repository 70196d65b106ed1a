"""Sensor model applied to the linear render (pure numpy): exposure, shot and read noise,
response curve and quantisation.  Seeded: the same seed gives the same image.

The noise is drawn with a fixed number of random numbers per pixel (two standard normals: shot,
read), so the same seed gives the same noise realisation whatever the radiance: a render that
differs in the last bits (drjit compiles for the host CPU's vector width, see README
"Determinism") changes a pixel's electrons by a tiny amount, or by one electron where the exact
branch below sits on a step, and the digital value only where it sits on a quantisation step
(measured, 8 bits: 99.997-99.999 % of the pixels of an 800 x 600 render unchanged, the rest by
one grey level).  numpy's Poisson sampler would not do that: it is a rejection sampler whose
number of draws depends on the mean, so one changed pixel shifts the random stream for the rest
of the image (measured: 3 to 74 % of the pixels of such an image changed between an AVX2 and an
AVX-512 render whose radiances differ by at most 1e-5 relative).

Shot noise is Poisson in electrons: exactly, by inverting the cumulative distribution at
``Phi(z)``, for means below :data:`EXACT_BELOW_E` (``|z|`` capped at 6 there, where ``Phi(z)`` is
still below 1 in double precision: one draw in 5e8 is moved to the 6-sigma quantile); above, by
the Cornish-Fisher quantile ``mu + sqrt(mu) z + (z^2 - 1) / 6`` (mean, variance and skewness of the
Poisson law; the next term, ``(z - z^3) / (72 sqrt(mu))``, is below 0.06 electrons for
``|z| <= 3``).  At the boundary the two branches differ by less than one electron.
Radiance must be finite: a NaN or infinite pixel is a render fault and raises.

A colour camera (``bayer`` of its ``[[rig.cameras]]`` entry) records one colour per pixel through
its colour filter array: the linear RGB render is mosaicked (each pixel keeps the channel its
filter passes), exposed, noised and quantised as one channel, then demosaicked back to RGB by
OpenCV's bilinear Bayer interpolation, as the camera's driver would; downstream code gets an RGB
image of the same shape as before.  The same seed gives the same noise (two normals per pixel of
the mosaic).
"""

from __future__ import annotations

import numpy as np

from .scene import SensorModel

__all__ = ["apply_sensor", "srgb_encode", "poisson_quantile", "mosaic", "demosaic", "EXACT_BELOW_E", "NOISE_MODEL"]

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

    Monotone in ``z``, and in ``mu`` within each branch: exact (the ``Phi(z)`` quantile, ``|z|``
    capped at 6) for ``mu < EXACT_BELOW_E``, Cornish-Fisher above (not integer there: the electrons
    are summed with read noise and quantised afterwards).
    """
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

    u = ndtr(np.clip(z, -6.0, 6.0))   # Phi(z) rounds to 1 above z ~ 8.3, which no partial sum reaches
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


#: OpenCV's conversion code of each colour filter array (OpenCV names a pattern by the 2 x 2 block
#: starting at pixel (1, 1), so a sensor whose top-left block is R G / G B is its ``BayerBG``)
_CV_BAYER = {"RGGB": "COLOR_BayerBG2RGB", "BGGR": "COLOR_BayerRG2RGB", "GRBG": "COLOR_BayerGB2RGB",
             "GBRG": "COLOR_BayerGR2RGB"}


def _channel_map(pattern: str, height: int, width: int) -> np.ndarray:
    """Which RGB channel (0, 1, 2) each pixel's filter passes, ``(height, width)``."""
    from .rig import BAYER_PATTERNS

    if pattern not in BAYER_PATTERNS:
        raise ValueError(f"unknown Bayer pattern {pattern!r} (one of {', '.join(BAYER_PATTERNS)})")
    cell = np.array([["RGB".index(pattern[0]), "RGB".index(pattern[1])],
                     ["RGB".index(pattern[2]), "RGB".index(pattern[3])]])
    return np.tile(cell, (-(-height // 2), -(-width // 2)))[:height, :width]


def mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    """The single-channel image ``(H, W)`` a colour filter array ``pattern`` records of ``rgb`` ``(H, W, 3)``."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"a Bayer mosaic needs an (H, W, 3) image, got shape {rgb.shape}")
    ch = _channel_map(pattern, rgb.shape[0], rgb.shape[1])
    return np.take_along_axis(rgb, ch[..., None], axis=2)[..., 0]


def demosaic(raw: np.ndarray, pattern: str) -> np.ndarray:
    """RGB ``(H, W, 3)`` from a ``uint8``/``uint16`` mosaic ``(H, W)`` by OpenCV's bilinear interpolation."""
    import cv2

    _channel_map(pattern, 2, 2)  # checks the name
    return cv2.cvtColor(np.ascontiguousarray(raw), getattr(cv2, _CV_BAYER[pattern]))


def apply_sensor(radiance: np.ndarray, model: SensorModel, seed: int, bayer: str | None = None) -> np.ndarray:
    """Digital image (``uint8`` or ``uint16``, same shape) from linear radiance ``(H, W, C)``;
    ``bayer`` (a colour camera's filter array, ``C = 3``): recorded as a mosaic and demosaicked."""
    rad = np.asarray(radiance, dtype=np.float64)
    bad = ~np.isfinite(rad)
    if bad.any():
        raise ValueError(f"sensor: {int(bad.sum())} radiance value(s) are NaN or infinite (a render fault)")
    if bayer is not None:
        rad = mosaic(rad, bayer)
    e = np.clip(rad, 0.0, None) * (model.exposure * model.full_well_e)
    if model.noise:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E46]))
        z = rng.standard_normal((2,) + e.shape)
        e = poisson_quantile(e, z[0]) + model.read_noise_e * z[1]
    v = np.clip(e / model.full_well_e, 0.0, 1.0)
    if model.response == "srgb":
        v = srgb_encode(v)
    top = (1 << model.bits) - 1
    out = np.rint(v * top).astype(np.uint8 if model.bits == 8 else np.uint16)
    return demosaic(out, bayer) if bayer is not None else out
