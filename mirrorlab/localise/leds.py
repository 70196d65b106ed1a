"""Coloured LEDs: triangulation through a rig, and the errors Jud et al. report (their detection in an image is
:func:`mirrorlab.detect.leds.detect_led`).

* :func:`triangulate`: the two cameras' rays of a pixel pair through any :class:`~mirrorlab.geometry.rig.RigModel`
  (the truth, or a calibration), their closest approach (the midpoint).
* :func:`bearing_and_radial_error`: as Jud et al. (Sect. 4): the bearing error (rad) of the horizontal direction
  from the rig axis, and the radial (horizontal distance) error in percent.
* :func:`spiral_positions`: a spiral around the camera robot, from 0.2 to 1.6 m by default (Jud et al. Fig. 11).
"""

from __future__ import annotations

import math

import numpy as np

from ..frames import apply_T
from ..geometry.projection import backproject
from ..geometry.rays import ray_midpoints

__all__ = ["triangulate", "bearing_and_radial_error", "spiral_positions"]


def triangulate(model, px_by_camera: dict[str, np.ndarray], cameras: tuple[str, str] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World points ``(N, 3)`` (mm) from pixel pairs (``px_by_camera[name]`` ``(N, 2)``, NaN where missing) through
    ``model`` (a :class:`~mirrorlab.geometry.rig.RigModel`), and the rays' closest distance ``(N,)`` (mm)."""
    names = cameras or tuple(model.camera_names[:2])
    rays = []
    for name in names:
        c = model.camera_index(name)
        m = model.mirror_of(c)
        px = np.asarray(px_by_camera[name], float).reshape(-1, 2)
        bp = backproject(model.surfaces[m], model.intrinsics[c], model.T_mirror_cam(c), np.nan_to_num(px))
        T = model.T_world_mirror(m)
        o = apply_T(T, bp.origin)
        d = bp.direction @ T[:3, :3].T
        bad = ~(np.asarray(bp.hit, bool) & np.all(np.isfinite(px), 1))
        o[bad] = np.nan
        rays.append((o, d))
    X, t1, t2 = ray_midpoints(rays[0][0], rays[0][1], rays[1][0], rays[1][1])
    gap = np.linalg.norm((rays[0][0] + t1[:, None] * rays[0][1]) - (rays[1][0] + t2[:, None] * rays[1][1]), axis=1)
    return X, gap


def bearing_and_radial_error(X_true: np.ndarray, X_meas: np.ndarray, T_world_rig: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bearing error (rad, wrapped) of the horizontal direction from the rig axis, and the radial error (percent
    of the true horizontal distance), of points ``(N, 3)`` (world, mm)."""
    Tinv = np.linalg.inv(T_world_rig)
    a, b = apply_T(Tinv, np.asarray(X_true, float)), apply_T(Tinv, np.asarray(X_meas, float))
    bt, bm = np.arctan2(a[:, 1], a[:, 0]), np.arctan2(b[:, 1], b[:, 0])
    err_b = (bm - bt + math.pi) % (2 * math.pi) - math.pi
    rt, rm = np.hypot(a[:, 0], a[:, 1]), np.hypot(b[:, 0], b[:, 1])
    return err_b, 100.0 * (rm - rt) / rt


def spiral_positions(n: int = 200, r_min_mm: float = 200.0, r_max_mm: float = 1600.0, turns: float = 3.0,
                     height_mm: float = 170.0, centre_xy_mm=(0.0, 0.0)) -> np.ndarray:
    """``n`` points ``(n, 3)`` (world, mm) on an Archimedean spiral around ``centre_xy_mm`` (the camera robot),
    from ``r_min_mm`` to ``r_max_mm`` over ``turns`` turns, at ``height_mm`` above the floor (default: an LED on
    top of Jud et al.'s 160 mm satellite sphere, 10 mm above it: an assumption)."""
    if n < 2:
        raise ValueError("need at least 2 positions")
    u = np.linspace(0.0, 1.0, n)
    r = r_min_mm + (r_max_mm - r_min_mm) * u
    a = 2 * math.pi * turns * u
    return np.stack([centre_xy_mm[0] + r * np.cos(a), centre_xy_mm[1] + r * np.sin(a), np.full(n, height_mm)], 1)
