"""Tracking a satellite robot with wheel odometry and the camera robot's position fixes (Jud et al. Sect. 5).

:func:`simulate_tracking` drives a differential-drive satellite along waypoints at a set speed (a unicycle with a
saturated heading controller, the truth), measures its wheel odometry at ``odometry_hz`` with
:class:`~mirrorlab.localise.ekf.OdometryNoise`, takes a position fix at ``fix_hz`` from ``fix_model`` (what the
camera robot's localisation gives: a noisy position and its covariance; ``None`` for the position when the LED is
not seen), and runs :class:`~mirrorlab.localise.ekf.PoseEKF`, optionally gating fixes by their innovation
(``gate_nis``).  The filter starts once the robot has driven ``init_s`` seconds, from a straight line fitted to the
fixes so far (:func:`_start_filter`).
Everything is in the world frame, mm and rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from .ekf import OdometryNoise, PoseEKF, fix_covariance, nees, wrap_angle

__all__ = ["TrackSettings", "TrackResult", "simulate_tracking", "polar_fix_model", "consistency", "DEFAULT_WAYPOINTS_MM"]

#: a loop around the camera robot (at the origin) at 1.2-1.5 m
DEFAULT_WAYPOINTS_MM = ((1200.0, 0.0), (0.0, 1300.0), (-1400.0, 0.0), (0.0, -1500.0), (1200.0, 0.0))


@dataclass(frozen=True)
class TrackSettings:
    waypoints_mm: tuple[tuple[float, float], ...] = DEFAULT_WAYPOINTS_MM
    speed_mm_s: float = 100.0
    max_turn_rad_s: float = 0.5
    odometry_hz: float = 40.0
    fix_hz: float = 5.0
    odometry: OdometryNoise = field(default_factory=OdometryNoise)
    filter_odometry: OdometryNoise | None = None     # what the filter assumes (None: the odometry's true noise)
    init_s: float = 2.0
    gate_nis: float | None = None      # fixes whose innovation's NIS exceeds it are rejected (None: every fix is used)
    restart_after: int = 10            # with a gate: this many fixes rejected in a row restart the filter from the fixes
    reach_mm: float = 50.0
    max_s: float = 600.0


@dataclass(frozen=True)
class TrackResult:
    """Time series (``t`` s at each fix, after the start), truth and estimate ``(N, 3)``, the raw fixes ``(N, 2)``,
    the filter's covariance ``(N, 3, 3)`` and NEES ``(N,)``, the distances from the camera robot ``(N,)``."""

    t: np.ndarray
    truth: np.ndarray
    estimate: np.ndarray
    fixes: np.ndarray
    P: np.ndarray
    nees: np.ndarray
    range_mm: np.ndarray
    start_s: float
    rejected: int = 0
    restarts: int = 0

    def summary(self, band_mm: tuple[float, float] = (1000.0, 1600.0)) -> dict[str, Any]:
        """Heading RMSE (deg), position RMSE of the filter and of the raw fixes (mm, all and within ``band_mm`` of
        the camera robot), the mean NEES (3 for a consistent filter; one run's samples are correlated in time, so its
        bounds come from several runs: :func:`consistency`)."""
        eh = np.degrees(wrap_angle(self.estimate[:, 2] - self.truth[:, 2]))
        ep = np.linalg.norm(self.estimate[:, :2] - self.truth[:, :2], axis=1)
        er = np.linalg.norm(self.fixes - self.truth[:, :2], axis=1)
        inb = (self.range_mm >= band_mm[0]) & (self.range_mm <= band_mm[1])
        n = len(self.nees)
        rms = lambda a: float(np.sqrt(np.mean(np.square(a)))) if len(a) else None  # noqa: E731
        return {"fixes": n, "rejected_fixes": self.rejected, "restarts": self.restarts, "start_s": self.start_s, "heading_rmse_deg": rms(eh),
                "position_rmse_mm": rms(ep), "raw_fix_rmse_mm": rms(er),
                "band_mm": list(band_mm), "position_rmse_band_mm": rms(ep[inb]), "raw_fix_rmse_band_mm": rms(er[inb]),
                "nees_mean": float(np.mean(self.nees))}


def consistency(results: Sequence[TrackResult]) -> dict[str, Any]:
    """Monte Carlo consistency of the filter over ``M`` runs of the same trajectory (different noise): the average
    NEES across the runs at each fix, its two-sided 95 % bounds ``chi2(3M) / M``, and the fraction of fixes inside
    them (about 0.95 for a consistent filter); and the grand mean (3)."""
    from scipy.stats import chi2

    n = min(len(r.nees) for r in results)
    M = len(results)
    A = np.mean([r.nees[:n] for r in results], axis=0)
    lo, hi = chi2.ppf(0.025, 3 * M) / M, chi2.ppf(0.975, 3 * M) / M
    return {"runs": M, "fixes": n, "anees_mean": float(A.mean()), "bounds_95": [float(lo), float(hi)],
            "fraction_inside": float(np.mean((A >= lo) & (A <= hi)))}


def polar_fix_model(sigma_bearing_rad: float, sigma_radial_frac: float, origin_mm=(0.0, 0.0)) -> Callable:
    """A fix model: bearing and range from ``origin_mm`` with the given sigmas (radial as a fraction of the range),
    Gaussian; returns ``fix(p_true, rng) -> (z, R)``."""
    o = np.asarray(origin_mm, float)

    def fix(p: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        rho = float(np.hypot(*(p[:2] - o)))
        R = fix_covariance(p, o, sigma_bearing_rad, sigma_radial_frac * rho)
        return p[:2] + np.linalg.cholesky(R) @ rng.standard_normal(2), R

    return fix


def _start_filter(init: list[tuple[float, np.ndarray, np.ndarray]], turn: float, odometry: OdometryNoise) -> PoseEKF:
    """The filter's start from the fixes ``(t, z, R)`` of the first seconds: a straight line fitted to them against
    time (position at the last fix, heading along the fitted velocity plus half the odometry's turn meanwhile, so the
    heading now); its covariance from the fixes' noise and the line's length, doubled for the turn's chord error."""
    t = np.array([a[0] for a in init])
    Z = np.array([a[1] for a in init])
    A = np.stack([np.ones_like(t), t - t[-1]], 1)
    coef, *_ = np.linalg.lstsq(A, Z, rcond=None)
    p, v = coef[0], coef[1]
    var = float(np.mean([np.trace(a[2]) for a in init])) / 2.0          # one axis's fix variance
    n, span = len(t), float(t[-1] - t[0])
    sd_v = math.sqrt(12.0 * var / max(n, 2)) / max(span, 1e-9)       # of the fitted velocity, per axis
    sd_h = sd_v / max(float(np.hypot(*v)), 1e-9)
    P0 = np.zeros((3, 3))
    P0[:2, :2] = np.eye(2) * var * 4.0 / n
    P0[2, 2] = (2.0 * sd_h) ** 2 + (0.5 * turn) ** 2
    return PoseEKF(np.array([p[0], p[1], math.atan2(v[1], v[0]) + 0.5 * turn]), P0, odometry)


def simulate_tracking(fix_model: Callable, settings: TrackSettings = TrackSettings(), seed: int = 0,
                      start_heading_rad: float | None = None, origin_mm: Sequence[float] = (0.0, 0.0)) -> TrackResult:
    """Drive, measure and filter (see the module's docstring)."""
    st = settings
    rng = np.random.default_rng(seed)
    wps = [np.asarray(w, float) for w in st.waypoints_mm]
    x = np.array([wps[0][0], wps[0][1], 0.0])
    nxt = 1
    to = wps[nxt] - x[:2]
    x[2] = math.atan2(to[1], to[0]) if start_heading_rad is None else start_heading_rad
    dt = 1.0 / st.odometry_hz
    per_fix = int(round(st.odometry_hz / st.fix_hz))
    ekf: PoseEKF | None = None
    init: list[tuple[float, np.ndarray, np.ndarray]] = []
    rejected = restarts = in_a_row = 0
    turn_since = 0.0
    out: dict[str, list] = {k: [] for k in ("t", "truth", "est", "fix", "P", "nees", "range")}
    step = 0
    start_s = None
    while nxt < len(wps) and step * dt < st.max_s:
        to = wps[nxt] - x[:2]
        if np.hypot(*to) < st.reach_mm:
            nxt += 1
            continue
        err = float(wrap_angle(math.atan2(to[1], to[0]) - x[2]))
        w = float(np.clip(2.0 * err, -st.max_turn_rad_s, st.max_turn_rad_s))
        ds, dth = st.speed_mm_s * dt, w * dt
        x = x + np.array([ds * math.cos(x[2] + dth / 2), ds * math.sin(x[2] + dth / 2), dth])
        x[2] = float(wrap_angle(x[2]))
        ds_m, dth_m = st.odometry.sample(ds, dth, rng)
        step += 1
        if ekf is not None:
            ekf.predict(ds_m, dth_m)
        else:
            turn_since += dth_m
        if step % per_fix:
            continue
        z, R = fix_model(x, rng)
        t = step * dt
        if z is None:                                    # not seen (occluded): no fix, the odometry carries on
            continue
        if ekf is None:
            init.append((t, z, R))
            if t >= st.init_s and len(init) >= 2:
                ekf = _start_filter(init, turn_since, st.filter_odometry or st.odometry)
                start_s = t
            continue
        if not ekf.update(z, R, gate=st.gate_nis):
            rejected += 1
            in_a_row += 1
            if in_a_row >= st.restart_after:               # lost: start again from the fixes
                ekf, init, turn_since, in_a_row = None, [], 0.0, 0
                restarts += 1
            continue
        in_a_row = 0
        out["t"].append(t)
        out["truth"].append(x.copy())
        out["est"].append(ekf.x.copy())
        out["fix"].append(np.asarray(z, float))
        out["P"].append(ekf.P.copy())
        out["nees"].append(nees(x, ekf.x, ekf.P))
        out["range"].append(float(np.hypot(*(x[:2] - np.asarray(origin_mm, float)))))
    if ekf is None:
        raise ValueError("the robot stopped before the filter could start (fewer than init_s seconds of motion)")
    return TrackResult(np.array(out["t"]), np.array(out["truth"]), np.array(out["est"]), np.array(out["fix"]),
                       np.array(out["P"]), np.array(out["nees"]), np.array(out["range"]), float(start_s), rejected, restarts)
