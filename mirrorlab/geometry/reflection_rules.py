"""The rules of the reflection-point solve, written once for the numpy path (:mod:`.projection`) and
the compiled one (:mod:`.kernels`): where the start search looks, which start it takes, how far a
Newton step may go, when it stops, and when a point is accepted.  Pure numpy; imports nothing of
the two solves, so neither depends on the other."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Reflection", "ProjectionJacobian", "search_radii", "start_index", "newton_step_limit", "newton_stop_length", "GRADIENT_TOL",
           "RANGE_SLACK_MM"]

# acceptance of a reflection point: |grad of the path length| below this (dimensionless) ...
GRADIENT_TOL = 1e-6
# ... and its radius within the accepted range widened by this (mm: rounding at the range's ends)
RANGE_SLACK_MM = 1e-9


def search_radii(r_range: tuple[float, float], search_range: tuple[float, float] | None, n_search: int) -> np.ndarray:
    """The ``n_search`` radii (mm) of the start search: evenly spaced over ``search_range``, or over
    ``r_range`` without one."""
    return np.linspace(*(search_range or (float(r_range[0]), float(r_range[1]))), n_search)


def start_index(L: np.ndarray) -> np.ndarray:
    """Which radius of the search starts Newton, for path lengths ``L`` ``(N, n_search)``: ``(N,)`` indices.

    The best *interior* local minimum (``L[k] < L[k-1]`` and ``L[k] <= L[k+1]``; the first of equal
    ones), else the global minimum (``np.argmin``: the first NaN if any, else the first smallest).  A
    minimum at the end of the range is usually the slope of a neighbouring basin (e.g. a model
    continued past the region it was fitted on).
    """
    interior = np.full(L.shape, np.inf)
    if L.shape[1] >= 3:
        loc = (L[:, 1:-1] < L[:, :-2]) & (L[:, 1:-1] <= L[:, 2:])
        interior[:, 1:-1] = np.where(loc, L[:, 1:-1], np.inf)
    return np.where(np.isfinite(interior).any(axis=1), np.argmin(interior, axis=1), np.argmin(L, axis=1))


def newton_step_limit(r_hi: float) -> float:
    """Longest Newton step (mm): small enough not to jump into another basin of a wavy model."""
    return max(1.0, 0.05 * r_hi)


def newton_stop_length(tol: float, r_hi: float) -> float:
    """Newton stops after a step shorter than this (mm), or a step that is not finite."""
    return tol * max(1.0, r_hi)


class Reflection(NamedTuple):
    """Solution of the reflection-point problem; all ``(...,)`` or ``(..., 3)``."""

    point: np.ndarray       # p_mirror of the reflection point (mm)
    normal: np.ndarray      # unit normal there
    converged: np.ndarray   # bool: Newton stopped, inside the radius range, both points in front, gradient ~0
    gradient: np.ndarray    # |grad of the path length| at the solution (dimensionless)
    iterations: int


class ProjectionJacobian(NamedTuple):
    """Pixels and their derivatives; ``(N, 2)`` and ``(N, 2, 3)``, mirror frame, mm and rad."""

    px: np.ndarray
    d_point: np.ndarray      # d px / d x_mirror (world point)
    d_centre: np.ndarray     # d px / d c_mirror (pinhole position; camera orientation fixed)
    d_rotation: np.ndarray   # d px / d omega, camera turned by exp([omega]x) in its own frame
    reflection: Reflection
    d_params: np.ndarray | None = None   # d px / d surface parameters (N, 2, P), when asked for
