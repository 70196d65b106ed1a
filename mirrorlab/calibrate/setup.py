"""Start values for a calibration: the nominal rig in a model, and board poses from the detections.

* :func:`state_from_rig` turns a realised rig (:mod:`mirrorlab.scene.realise`) into a
  :class:`~.problem.RigState` in the reference frame (mirror 0's frame); with the nominal rig
  and design surfaces this is the CAD start Jud et al. used; with the as-built rig and the
  ground-truth surfaces it is the truth (tests and scoring).
* :func:`init_board_poses` gives each board pose from the detected corners under the start
  model: back-project the corners, treat the rays as central around their closest common
  point, solve a planar PnP (IPPE) in a virtual pinhole looking along the mean ray, and pick the
  corner numbering (OpenCV may start from any end of the board, and a mirror flips handedness)
  that fits best; the other cameras of the same frame take the numbering that fits that pose.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..detect.chessboard import board_orderings
from ..geometry.align import kabsch
from ..geometry.projection import backproject
from ..geometry.rays import ray_midpoints
from .problem import Observations, RigState

__all__ = ["state_from_rig", "start_state", "init_board_poses", "numberings"]


def state_from_rig(rr, surfaces: dict | None = None, nominal: bool = True, intrinsics: dict | None = None) -> RigState:
    """Calibration state (reference frame: the first mirror) of a
    :class:`~mirrorlab.scene.realise.RealRig`, through its :meth:`~mirrorlab.scene.realise.RealRig.model`.

    ``nominal``: the poses without assembly errors (the CAD start); else as built.
    ``surfaces``: per mirror name the surface to use (default: each mirror's ground truth).
    """
    truth = {n: m.surface for n, m in rr.mirrors.items()}
    return start_state(rr.model(nominal=nominal, surfaces={**truth, **(surfaces or {})}), intrinsics)


def start_state(rig: RigState, intrinsics: dict | None = None) -> RigState:
    """``rig`` in the calibration's frame (its first mirror), not placed in the world (a calibration
    does not observe where the rig is), with ``intrinsics`` (camera name -> intrinsics) replaced."""
    return replace(rig.in_mirror_frame(0).with_intrinsics(intrinsics or {}), T_world_ref=None, source="calibration")


def numberings(cols: int, rows: int) -> list[np.ndarray]:
    """Index maps ``detected k -> board corner`` for the ways a ``cols x rows`` grid can be numbered
    (:func:`mirrorlab.detect.board_orderings`: as is, reversed, rows or columns flipped; transposed too
    for a square grid)."""
    return list(board_orderings((cols, rows)).values())


def _rays_ref(state: RigState, c: int, px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = state.camera_mirror[c]
    bp = backproject(state.surfaces[m], state.intrinsics[c], state.T_mirror_cam(c), px)
    T = state.T_ref_mirror[m]
    o = bp.origin @ T[:3, :3].T + T[:3, 3]
    d = bp.direction @ T[:3, :3].T
    return o, d, bp.hit


def _central_pnp(o: np.ndarray, d: np.ndarray, X_board: np.ndarray, perms: list[np.ndarray]):
    """Best (error, perm index, T_ref_board) of a planar PnP on nearly central rays."""
    import cv2

    M = np.zeros((3, 3))
    b = np.zeros(3)
    for oi, di in zip(o, d):
        P = np.eye(3) - np.outer(di, di)
        M += P
        b += P @ oi
    centre = np.linalg.lstsq(M, b, rcond=None)[0]
    z = d.mean(0)
    z /= np.linalg.norm(z)
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    Rv = np.stack([x, y, z])
    dv = d @ Rv.T
    if np.any(dv[:, 2] <= 1e-6):
        return None
    u = dv[:, :2] / dv[:, 2:3]
    best = None
    for k, perm in enumerate(perms):
        obj = X_board[perm].astype(np.float64)
        try:
            ok, rvec, tvec = cv2.solvePnP(obj, u.astype(np.float64), np.eye(3), None, flags=cv2.SOLVEPNP_IPPE)
        except cv2.error:
            ok = False
        if not ok:
            continue
        R, _ = cv2.Rodrigues(rvec)
        proj = obj @ R.T + tvec.ravel()
        if np.any(proj[:, 2] <= 0):
            continue
        err = float(np.sqrt(np.mean(np.sum((proj[:, :2] / proj[:, 2:3] - u) ** 2, axis=1))))
        if best is None or err < best[0]:
            T = np.eye(4)
            T[:3, :3] = Rv.T @ R
            T[:3, 3] = Rv.T @ tvec.ravel() + centre
            best = (err, k, T)
    return best


def _triangulate_common(ra, lab_a, rb, lab_b):
    """Midpoints of closest approach of rays of two cameras that see the same board corners."""
    oa, da = ra[1], ra[2]
    ob, db = rb[1], rb[2]
    common, ia, ib = np.intersect1d(lab_a, lab_b, return_indices=True)
    if len(common) < 4:
        return None
    X, t1, t2 = ray_midpoints(oa[ia], da[ia], ob[ib], db[ib])
    if not (np.all(t1 > 0) and np.all(t2 > 0)):   # also False for parallel rays (NaN)
        return None
    return X, common


def init_board_poses(state: RigState, obs: Observations, pattern: tuple[int, int],
                     fix_numbering: bool = True) -> tuple[np.ndarray, Observations, dict[int, str]]:
    """Board poses ``(F, 4, 4)`` from the detections, the observations renumbered to board corners,
    and the frames that could not be initialised (index -> reason; their observations are dropped)."""
    cols, rows = pattern
    perms = numberings(cols, rows) if fix_numbering else [np.arange(cols * rows)]
    X_board = obs.board_points
    F = obs.n_frames
    T = np.tile(np.eye(4), (F, 1, 1))
    corner = obs.corner.copy()
    failed: dict[int, str] = {}
    for f in range(F):
        sel_f = np.nonzero(obs.frame == f)[0]
        cams = sorted(set(obs.camera[sel_f].tolist()), key=lambda c: -np.sum(obs.camera[sel_f] == c))
        rays = {}
        for c in cams:
            s = sel_f[obs.camera[sel_f] == c]
            o, d, hit = _rays_ref(state, c, obs.px[s])
            rays[c] = (s, o, d, hit)
        best = None
        why = []
        for c in cams:
            s, o, d, hit = rays[c]
            if hit.sum() < 6 or not hit.all():
                why.append(f"camera {state.camera_names[c]}: {int((~hit).sum())} of {len(hit)} corners do not "
                           "back-project onto the mirror under the start model")
                continue
            # detections carry full boards in detection order: corner[s] = 0..n-1
            r = _central_pnp(o, d, X_board, [p[obs.corner[s]] for p in perms])
            if r is not None:
                best = (c, r)
                break
            why.append(f"camera {state.camera_names[c]}: no numbering of the board gives a pose (central PnP "
                       "of the back-projected rays)")
        if best is None:
            failed[f] = "; ".join(why) or "no camera saw the board"
            continue
        c0, (err, k, Tf) = best
        T[f] = Tf
        s0 = rays[c0][0]
        corner[s0] = perms[k][obs.corner[s0]]
        for c in cams:
            if c == c0:
                continue
            s, o, d, hit = rays[c]
            if not hit.all():
                continue
            # numbering of this camera: the one whose corners triangulate with c0's into a rigid board
            best_c = None
            for p in perms:
                lab = p[obs.corner[s]]
                tri = _triangulate_common(rays[c0], corner[s0], (s, o, d), lab)
                if tri is None:
                    continue
                Xr, ids = tri
                Tk, rms = kabsch(X_board[ids], Xr)
                if best_c is None or rms < best_c[0]:
                    best_c = (rms, lab, Tk)
            if best_c is not None:
                corner[s] = best_c[1]
                if best_c[0] < 0.5 * np.ptp(obs.board_points, axis=0).max():   # stereo pose: better depth than one camera's PnP
                    T[f] = best_c[2]
    new = replace(obs, corner=corner)
    if failed:
        keep = ~np.isin(new.frame, list(failed))
        new = new.subset(keep)
    return T, new, failed
