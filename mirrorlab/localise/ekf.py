"""An extended Kalman filter over a ground robot's planar pose, fusing wheel odometry with position fixes.

State ``[x, y, theta]`` (mm, mm, rad; world frame, ``theta`` the heading from ``+x``, wrapped to (-pi, pi]).
Prediction from one odometry increment ``(ds, dtheta)`` (distance travelled, heading change) of a differential
drive (midpoint rule)::

    x' = x + ds cos(theta + dtheta / 2),  y' = y + ds sin(theta + dtheta / 2),  theta' = theta + dtheta

with the odometry's noise (:class:`OdometryNoise`) entering through the Jacobian of that map.  An update with a
position fix ``z = (x, y) + noise`` of covariance ``R`` (the camera robot's localisation: :func:`fix_covariance`
from its bearing and radial sigmas).  The heading is not measured: the filter learns it from where the fixes go
as the robot drives (Jud et al. Sect. 5).  Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["OdometryNoise", "PoseEKF", "wrap_angle", "fix_covariance", "nees"]


def wrap_angle(a):
    """Angle(s) wrapped to (-pi, pi]."""
    w = (np.asarray(a, float) + math.pi) % (2 * math.pi) - math.pi
    return np.where(w <= -math.pi, w + 2 * math.pi, w)


@dataclass(frozen=True)
class OdometryNoise:
    """Wheel odometry's noise: a distance error of ``distance_fraction`` of each increment (1 sigma; a scale
    error per step) and a heading random walk of ``heading_deg_per_m`` degrees after one metre travelled (1 sigma,
    growing with the square root of the distance).  Defaults: 2 % and 1 deg/m (the issue's defaults)."""

    distance_fraction: float = 0.02
    heading_deg_per_m: float = 1.0

    def covariance(self, ds_mm: float) -> np.ndarray:
        """``(2, 2)`` covariance of the increment ``(ds, dtheta)`` for a step of ``ds_mm``."""
        s = abs(float(ds_mm))
        return np.diag([(self.distance_fraction * s) ** 2, math.radians(self.heading_deg_per_m) ** 2 * s / 1000.0])

    def sample(self, ds_mm: float, dtheta: float, rng: np.random.Generator) -> tuple[float, float]:
        """A noisy measurement of the true increment ``(ds_mm, dtheta)``."""
        sd = np.sqrt(np.diag(self.covariance(ds_mm)))
        e = rng.standard_normal(2) * sd
        return float(ds_mm + e[0]), float(dtheta + e[1])


def fix_covariance(p_mm: np.ndarray, origin_mm: np.ndarray, sigma_bearing_rad: float, sigma_radial_mm: float) -> np.ndarray:
    """``(2, 2)`` covariance of a position fix at ``p_mm`` (x, y) measured from ``origin_mm`` (the camera robot)
    with a bearing sigma (rad) and a radial sigma (mm): ``R(b) diag(sr^2, (rho sb)^2) R(b)^T``."""
    d = np.asarray(p_mm, float)[:2] - np.asarray(origin_mm, float)[:2]
    rho = float(np.hypot(*d))
    b = math.atan2(d[1], d[0])
    Rb = np.array([[math.cos(b), -math.sin(b)], [math.sin(b), math.cos(b)]])
    return Rb @ np.diag([sigma_radial_mm ** 2, (rho * sigma_bearing_rad) ** 2]) @ Rb.T


def nees(x_true: np.ndarray, x_est: np.ndarray, P: np.ndarray) -> float:
    """Normalised estimation error squared ``e^T P^-1 e`` of one pose (heading error wrapped)."""
    e = np.asarray(x_est, float) - np.asarray(x_true, float)
    e[2] = wrap_angle(e[2])
    return float(e @ np.linalg.solve(P, e))


class PoseEKF:
    """The filter: ``x`` ``(3,)`` and ``P`` ``(3, 3)``; :meth:`predict` per odometry increment, :meth:`update`
    per position fix."""

    def __init__(self, x0: np.ndarray, P0: np.ndarray, odometry: OdometryNoise = OdometryNoise()):
        self.x = np.asarray(x0, float).copy()
        self.x[2] = wrap_angle(self.x[2])
        self.P = np.asarray(P0, float).copy()
        self.odometry = odometry

    def predict(self, ds_mm: float, dtheta: float) -> None:
        th = self.x[2] + 0.5 * dtheta
        c, s = math.cos(th), math.sin(th)
        F = np.array([[1.0, 0.0, -ds_mm * s], [0.0, 1.0, ds_mm * c], [0.0, 0.0, 1.0]])
        G = np.array([[c, -0.5 * ds_mm * s], [s, 0.5 * ds_mm * c], [0.0, 1.0]])
        self.x = self.x + np.array([ds_mm * c, ds_mm * s, dtheta])
        self.x[2] = float(wrap_angle(self.x[2]))
        self.P = F @ self.P @ F.T + G @ self.odometry.covariance(ds_mm) @ G.T

    def update(self, z_mm: np.ndarray, R: np.ndarray, gate: float | None = None) -> bool:
        """Fuse a position fix ``z_mm`` (x, y) of covariance ``R``; with ``gate``, a fix whose normalised innovation
        squared exceeds it is rejected (False; the state is left as it was).  :attr:`last_nis` keeps its NIS."""
        H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        nu = np.asarray(z_mm, float)[:2] - self.x[:2]
        S = H @ self.P @ H.T + np.asarray(R, float)
        self.last_nis = float(nu @ np.linalg.solve(S, nu))
        if gate is not None and self.last_nis > gate:
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ nu
        self.x[2] = float(wrap_angle(self.x[2]))
        I_KH = np.eye(3) - K @ H
        self.P = I_KH @ self.P @ I_KH.T + K @ R @ K.T          # Joseph form: stays symmetric and positive
        return True
