"""Where a calibration was supported by data: the image region its corners covered, per camera.

A calibrated mirror model is only as good as the corners it saw: between them it interpolates, beyond them it
extrapolates.  With boards that must be seen whole, the sectors of the image behind and beside an obstacle (the
compact rig's standoffs) get no corner at all, and the model there is unconstrained; a point measured through such a
pixel can be wrong by several percent of its range while the rest of the image is accurate.  :func:`corner_support`
says, for pixels, whether they lie within the calibration corners' radii about the mirror axis's image (with a 5 %
margin) and within ``max_gap_deg`` of a corner's azimuth about it.  The corners are a calibration's own
(:meth:`mirrorlab.calibrate.calibration.Calibration.support`); a calibration without them has no known support.
"""

from __future__ import annotations

import numpy as np

from ..frames import apply_T, invert_T

__all__ = ["corner_support", "axis_pixel", "DEFAULT_MAX_GAP_DEG"]

#: a pixel more than this far in azimuth (about the mirror axis's image) from every corner is unsupported; the compact
#: rig's calibrations leave sectors of 14-24 deg without corners beside its standoffs, and 2-4 deg between boards
DEFAULT_MAX_GAP_DEG = 3.0


def axis_pixel(model, camera: int | str) -> np.ndarray:
    """The pixel ``(2,)`` of the vertex of the mirror ``camera`` views (the mirror axis's image), through ``model``."""
    c = model.camera_index(camera)
    return model.intrinsics[c].project(apply_T(invert_T(model.T_mirror_cam(c)), np.zeros((1, 3))))[0]


def corner_support(corners: np.ndarray | None, model, camera: int | str, px: np.ndarray, *,
                   max_gap_deg: float = DEFAULT_MAX_GAP_DEG) -> np.ndarray | None:
    """Booleans ``(N,)``: pixels ``px`` ``(N, 2)`` of ``camera`` inside the support (see the module) of the
    calibration ``model``'s ``corners`` ``(M, 2)`` in that camera; None when there are none (or fewer than 10).
    NaN pixels are unsupported."""
    if corners is None or len(corners) < 10:
        return None
    c = model.camera_index(camera)
    corners = np.asarray(corners, float).reshape(-1, 2)
    ctr = axis_pixel(model, c)
    rho_c = np.hypot(*(corners - ctr).T)
    az_c = np.sort(np.arctan2(corners[:, 1] - ctr[1], corners[:, 0] - ctr[0]))
    p = np.asarray(px, float).reshape(-1, 2)
    ok = np.all(np.isfinite(p), 1)
    q = np.nan_to_num(p)
    rho = np.hypot(*(q - ctr).T)
    az = np.arctan2(q[:, 1] - ctr[1], q[:, 0] - ctr[0])
    # azimuthal distance to the nearest corner (on the circle)
    i = np.searchsorted(az_c, az) % len(az_c)
    d1 = np.abs((az - az_c[i] + np.pi) % (2 * np.pi) - np.pi)
    d0 = np.abs((az - az_c[i - 1] + np.pi) % (2 * np.pi) - np.pi)
    near = np.minimum(d0, d1) <= np.radians(max_gap_deg)
    return ok & near & (rho >= 0.95 * rho_c.min()) & (rho <= 1.05 * rho_c.max())
