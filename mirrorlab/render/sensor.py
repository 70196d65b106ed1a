"""Sensor model applied to the linear render (pure numpy): exposure, shot and read noise,
response curve and quantisation.  Seeded: the same seed gives the same image."""

from __future__ import annotations

import numpy as np

from ..scene.scene import SensorModel

__all__ = ["apply_sensor", "srgb_encode"]


def srgb_encode(x: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 transfer curve of linear values in [0, 1]."""
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def apply_sensor(radiance: np.ndarray, model: SensorModel, seed: int) -> np.ndarray:
    """Digital image (``uint8`` or ``uint16``, same shape) from linear radiance ``(H, W, C)``."""
    e = np.clip(radiance.astype(np.float64), 0.0, None) * (model.exposure * model.full_well_e)
    if model.noise:
        rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x5E45]))
        e = rng.poisson(e).astype(np.float64) + rng.normal(0.0, model.read_noise_e, e.shape)
    v = np.clip(e / model.full_well_e, 0.0, 1.0)
    if model.response == "srgb":
        v = srgb_encode(v)
    top = (1 << model.bits) - 1
    return np.rint(v * top).astype(np.uint8 if model.bits == 8 else np.uint16)
