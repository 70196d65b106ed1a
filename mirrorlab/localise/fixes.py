"""Position fixes of a satellite's LED from the camera robot, without rendering: the predicted-noise pipeline.

For a true LED position the as-built rig (:class:`~mirrorlab.scene.realise.RealRig`, exactly what the renders
show) gives its pixel in each camera through the stereo part of the mirror (the exact reflection solve), and the
analytic solids of :mod:`mirrorlab.scene.sight` say whether either leg of the ray is blocked (no fix then).  Each
pixel gets Gaussian centroid noise (``centroid_sigma_px`` per axis: the LED detector's, as the rendered experiment
measures it), and the pair is triangulated through the *calibration* (a :class:`~mirrorlab.geometry.rig.RigModel`
placed in the world), so a fix carries the calibration's own errors as well as the detector's.

:meth:`PixelFixes.noise_profile` measures, by Monte Carlo over positions around the robot, the bearing sigma and the
radial sigma as a function of range (``sigma_r(rho) = sqrt(s0^2 + (k rho^2)^2)``: a triangulation's range error grows
with the square of the range; both robust, 68th percentiles), which is what the filter is told
(:meth:`PixelFixes.covariance`).
Units mm, rad, px; world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..frames import apply_T, invert_T
from ..geometry.projection import project_points
from .ekf import fix_covariance
from .leds import bearing_and_radial_error, triangulate

__all__ = ["PixelFixes", "NoiseProfile"]


@dataclass(frozen=True)
class NoiseProfile:
    """What the fixes' errors are, measured: bearing sigma (rad) and ``sigma_r(rho) = sqrt(s0^2 + (k rho^2)^2)`` (mm)."""

    sigma_bearing_rad: float
    s0_mm: float
    k_per_mm: float
    samples: int

    def sigma_radial_mm(self, rho_mm: float) -> float:
        return math.sqrt(self.s0_mm ** 2 + (self.k_per_mm * rho_mm ** 2) ** 2)

    def to_dict(self) -> dict[str, Any]:
        return {"sigma_bearing_rad": self.sigma_bearing_rad, "sigma_radial": "sqrt(s0^2 + (k rho^2)^2)",
                "s0_mm": self.s0_mm, "k_per_mm": self.k_per_mm, "samples": self.samples,
                "sigma_radial_pct_at_1600mm": 100.0 * self.sigma_radial_mm(1600.0) / 1600.0}


class PixelFixes:
    """Fixes through ``calibration`` (world-placed RigModel) of LEDs seen by the as-built ``rr``; see the module."""

    def __init__(self, rr, calibration, centroid_sigma_px: float, led_height_mm: float = 170.0,
                 cameras: tuple[str, str] | None = None, calibration_doc=None, max_gap_deg: float | None = None):
        from ..calibrate.support import DEFAULT_MAX_GAP_DEG
        from ..scene.sight import occluders

        self.rr = rr
        self.calibration = calibration
        self.sigma_px = float(centroid_sigma_px)
        self.height_mm = float(led_height_mm)
        self.cameras = tuple(cameras or tuple(rr.cameras)[:2])
        self.origin_mm = np.asarray(rr.T_world_rig[:3, 3][:2], float)
        self._occ = occluders(rr)
        self.profile: NoiseProfile | None = None
        #: with the Calibration, a pixel outside its corners' support gives no fix
        self.doc = calibration_doc
        self.max_gap_deg = DEFAULT_MAX_GAP_DEG if max_gap_deg is None else float(max_gap_deg)

    def pixels(self, X_world: np.ndarray) -> dict[str, np.ndarray]:
        """True pixels ``(N, 2)`` per camera of world points ``(N, 3)``; NaN where not seen (no reflection point in the
        stereo part, outside the image, or either leg blocked)."""
        from ..scene.sight import legs_blocked

        X = np.asarray(X_world, float).reshape(-1, 3)
        out = {}
        for cam in self.cameras:
            c = self.rr.cameras[cam]
            m = self.rr.mirrors[c.mirror]
            px, refl = project_points(m.surface, c.intrinsics, self.rr.T_mirror_cam(cam),
                                      apply_T(invert_T(m.T_world_mirror), X), m.r_stereo)
            ok = refl.converged & np.all(np.isfinite(px), 1) & c.intrinsics.in_image(np.nan_to_num(px, nan=-1e9), 2.0)
            if ok.any():
                P = apply_T(m.T_world_mirror, refl.point[ok])
                d = X[ok] - P
                L = np.linalg.norm(d, axis=1)
                bi, bo, _ = legs_blocked(self._occ, cam, c.mirror, c.T_world_cam[:3, 3], P, d / L[:, None], L - 5.0)
                ok[np.nonzero(ok)[0]] = (bi < 0) & (bo < 0)
            px[~ok] = np.nan
            out[cam] = px
        return out

    def measure(self, X_world: np.ndarray, rng: np.random.Generator, px: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Measured world points ``(N, 3)`` (NaN where not seen by both cameras, or, with the calibration's document,
        where a pixel lies outside its corners' support: :func:`mirrorlab.calibrate.support.corner_support`)."""
        from ..calibrate.support import corner_support

        px = self.pixels(X_world) if px is None else px
        noisy = {c: p + self.sigma_px * rng.standard_normal(p.shape) for c, p in px.items()}
        if self.doc is not None:
            for c, p in noisy.items():
                ok = corner_support(self.doc.corners(c), self.calibration, c, p, max_gap_deg=self.max_gap_deg)
                if ok is not None:
                    p[~ok] = np.nan
        X, _ = triangulate(self.calibration, noisy, cameras=self.cameras)
        return X

    def noise_profile(self, n: int = 240, draws: int = 8, r_mm: tuple[float, float] = (300.0, 1600.0), seed: int = 0) -> NoiseProfile:
        """Bearing and radial sigmas of the fixes over ``n`` positions (ranges ``r_mm``, all azimuths, the LED height),
        ``draws`` noise draws each; the radial sigma fitted as ``sqrt(s0^2 + (k rho^2)^2)``."""
        rng = np.random.default_rng(seed)
        rho = np.sqrt(rng.uniform(r_mm[0] ** 2, r_mm[1] ** 2, n))
        az = rng.uniform(-math.pi, math.pi, n)
        X = np.stack([self.origin_mm[0] + rho * np.cos(az), self.origin_mm[1] + rho * np.sin(az), np.full(n, self.height_mm)], 1)
        px = self.pixels(X)
        eb, er_mm, rr_ = [], [], []
        for _ in range(draws):
            Xm = self.measure(X, rng, px)
            b, r = bearing_and_radial_error(X, Xm, self.rr.T_world_rig)
            ok = np.isfinite(b) & np.isfinite(r)
            eb.append(b[ok])
            er_mm.append(r[ok] / 100.0 * rho[ok])
            rr_.append(rho[ok])
        eb, er_mm, rr_ = np.concatenate(eb), np.concatenate(er_mm), np.concatenate(rr_)
        if len(eb) < 20:
            raise ValueError(f"only {len(eb)} of {n * draws} simulated fixes were seen by both cameras")
        # robust: the 68th percentile of |error| (1 sigma for a Gaussian, bias included) overall for the bearing and
        # in range bins for the radial error, so the few fixes near the calibration's blind sectors (behind the
        # standoffs, where no corner was seen) do not set the filter's noise; the filter's gate rejects those
        sb = float(np.percentile(np.abs(eb), 68.27))
        edges = np.quantile(rr_, np.linspace(0, 1, 9))
        mid, sr = [], []
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (rr_ >= lo) & (rr_ <= hi)
            if m.sum() >= 5:
                mid.append(float(np.median(rr_[m])))
                sr.append(float(np.percentile(np.abs(er_mm[m]), 68.27)))
        mid, sr = np.array(mid), np.array(sr)
        # sigma_r^2 = s0^2 + k^2 rho^4: linear least squares in (s0^2, k^2), kept non-negative
        A = np.stack([np.ones_like(mid), mid ** 4], 1)
        coef, *_ = np.linalg.lstsq(A, sr ** 2, rcond=None)
        s0sq, ksq = max(coef[0], 0.01), max(coef[1], 0.0)
        self.profile = NoiseProfile(sb, math.sqrt(s0sq), math.sqrt(ksq), int(len(eb)))
        return self.profile

    def covariance(self, p_mm: np.ndarray) -> np.ndarray:
        """The ``(2, 2)`` covariance the filter is told for a fix at ``p_mm`` (needs :meth:`noise_profile`)."""
        if self.profile is None:
            raise RuntimeError("call noise_profile() first")
        rho = float(np.hypot(*(np.asarray(p_mm, float)[:2] - self.origin_mm)))
        return fix_covariance(p_mm, self.origin_mm, self.profile.sigma_bearing_rad, self.profile.sigma_radial_mm(rho))

    def fix_model(self):
        """``fix(p_true (3,), rng) -> (z (2,) or None, R)`` for :func:`~mirrorlab.localise.track.simulate_tracking`:
        the LED at the satellite's position (at the LED height), measured; ``None`` when it is not seen."""
        cache: dict[tuple[int, int], dict[str, np.ndarray]] = {}

        def fix(p: np.ndarray, rng: np.random.Generator):
            X = np.array([[p[0], p[1], self.height_mm]])
            key = (int(round(p[0] * 100)), int(round(p[1] * 100)))
            if key not in cache:                         # the truth is the same in every run of one trajectory
                cache[key] = self.pixels(X)
            Xm = self.measure(X, rng, cache[key])[0]
            z = Xm[:2]
            return (None if not np.all(np.isfinite(z)) else z), self.covariance(z if np.all(np.isfinite(z)) else p)

        return fix
