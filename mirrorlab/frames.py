"""Frames, units and transform conventions: written once, used everywhere.

Units
    Millimetres and radians everywhere inside mirrorlab.  Pixels only in image
    coordinates.  Anything else (micrometres in reports, degrees in design
    files) is converted at the edge and says so in its name (``_um``, ``_deg``).

Transforms
    ``T_a_b`` is a 4x4 homogeneous matrix that maps coordinates expressed in
    frame ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``.  So ``T_world_cam``
    maps camera coordinates to world coordinates, and
    ``T_a_c = T_a_b @ T_b_c``.  Points carry their frame in their name:
    ``p_mirror`` is a point in the mirror frame, ``d_cam`` a direction in the
    camera frame.

Mirror frame
    Origin on the mirror axis at the vertex: the apex of the profile for a
    central mirror (``r0 = 0``), or the height of the hyperbola's vertex ring
    for a radially offset profile (``r0 > 0``; the origin stays on the axis).
    ``z`` is the mirror axis and points from the mirror towards the camera that
    looks at it; the reflective surface faces ``+z`` and is described as a
    height field ``z = s(r, phi)`` with ``x = r cos(phi)``, ``y = r sin(phi)``.
    The mirror body lies at ``z < s(r, phi)``.

Camera frame
    OpenCV convention: ``x`` right, ``y`` down, ``z`` forward along the optical
    axis; pixel ``(0, 0)`` is the centre of the top-left pixel.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "make_T",
    "invert_T",
    "apply_T",
    "apply_R",
    "rotation_from_rotvec",
    "rotvec_from_rotation",
    "polar_from_xy",
    "xy_from_polar",
]


def make_T(R: np.ndarray | None = None, t: np.ndarray | None = None) -> np.ndarray:
    """Homogeneous ``(4, 4)`` transform from a ``(3, 3)`` rotation and a ``(3,)`` translation (mm)."""
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = np.asarray(R, dtype=float)
    if t is not None:
        T[:3, 3] = np.asarray(t, dtype=float)
    return T


def invert_T(T_a_b: np.ndarray) -> np.ndarray:
    """Return ``T_b_a`` for a rigid ``(4, 4)`` transform ``T_a_b``."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    return make_T(R.T, -R.T @ t)


def apply_T(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Map points ``p_b`` of shape ``(..., 3)`` (mm) from frame b to frame a."""
    p_b = np.asarray(p_b, dtype=float)
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def apply_R(T_a_b: np.ndarray, d_b: np.ndarray) -> np.ndarray:
    """Rotate directions ``d_b`` of shape ``(..., 3)`` from frame b to frame a (no translation)."""
    return np.asarray(d_b, dtype=float) @ T_a_b[:3, :3].T


def rotation_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrix ``(3, 3)`` from an axis-angle vector ``(3,)`` (radians), Rodrigues' formula."""
    w = np.asarray(rotvec, dtype=float)
    theta = float(np.linalg.norm(w))
    K = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-12:
        return np.eye(3) + K
    K = K / theta
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def rotvec_from_rotation(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector ``(3,)`` (radians) of a rotation matrix ``(3, 3)``."""
    R = np.asarray(R, dtype=float)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-9:
        return v / 2.0
    if np.pi - theta < 1e-6:
        # near 180 degrees: axis from the symmetric part
        A = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(A), 0.0, None))
        i = int(np.argmax(axis))
        axis = A[:, i] / np.sqrt(A[i, i])
        return axis * theta
    return v * (theta / (2.0 * np.sin(theta)))


def polar_from_xy(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(r, phi)`` (mm, rad) from mirror-frame ``x, y`` (mm); ``phi`` in ``(-pi, pi]``."""
    return np.hypot(x, y), np.arctan2(y, x)


def xy_from_polar(r: np.ndarray, phi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror-frame ``x, y`` (mm) from ``(r, phi)`` (mm, rad)."""
    return r * np.cos(phi), r * np.sin(phi)
