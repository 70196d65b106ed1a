"""The calibration problem: rig state, observations, parameter layout, residuals and Jacobian.

Frames (see :mod:`mirrorlab.frames`): everything is expressed in the *reference frame*, the
frame of mirror 0 (``T_ref_mirror[0]`` is the identity).  Mirror ``m`` sits at
``T_ref_mirror[m]``, camera ``c`` at ``T_ref_cam[c]`` and board pose ``f`` at
``T_ref_board[f]``; a board corner ``x_board`` (mm) is seen by camera ``c`` through the mirror it
looks at by the non-central projection of :mod:`mirrorlab.geometry.projection`.

Parameters are *increments* applied to the current state and folded into it after every
accepted step (so every Jacobian is taken at a zero increment):

* mirror ``m >= 1``: ``T_ref_mirror <- T_ref_mirror @ [R(w) | t]`` (in the mirror's own frame);
* camera ``c``: ``T_ref_cam <- [R(w) | t] @ T_ref_cam`` (in the reference frame);
* board ``f``: ``T_ref_board <- T_ref_board @ C [R(w) | t] C^-1`` (in the board frame, turning
  about the board's centre ``C``: about its first corner, rotation and translation would be
  strongly coupled);
* surfaces: ``params <- params + d``; intrinsics: ``fx, fy, cx, cy, k1..k3 <- + d``.

Gauge freedoms that the images cannot observe are removed from the layout, not left to the
damping: the pose of the reference frame itself (mirror 0 is the frame); for a mirror ``m >= 1``
whose model cannot tell a turned mirror from a phase-shifted shape (``roll_freedom`` ``"gauge"``:
symmetric models, ``polyfourier``, ``hyperbola:N`` with odd ``N``) its rotation about its own axis
(``w_z``); for such a mirror 0 the rotation of everything else about its axis (``w_z`` of camera 0).
``hold_weak_rolls`` holds the same components for the ``"weak"`` models too (see
:func:`.models.roll_freedom`).
Units: mm, rad, px.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..frames import invert_T, rotation_from_rotvec
from ..geometry import kernels
from ..geometry.projection import project_points, project_points_jacobian
from ..geometry.rig import RigModel
from ..geometry.camera import PinholeCamera
from ..surfaces.heightfield import HeightField
from .models import is_symmetric, regularisation_rows, roll_freedom, surface_param_derivatives

__all__ = ["RigState", "Observations", "Layout", "Evaluation", "evaluate", "apply_step", "skew", "INTRINSIC_NAMES",
           "PosePrior", "ParamPrior"]

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


#: the Jacobian of :func:`evaluate` by the compiled kernel (:func:`mirrorlab.geometry.kernels.projection_jacobian`)
#: where numba is installed and supports the surface; ``MIRRORLAB_COMPILED=0`` keeps the numpy path
COMPILED = os.environ.get("MIRRORLAB_COMPILED", "1") != "0"


def skew(v: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` cross-product matrices: ``skew(v) @ w = v x w``."""
    v = np.asarray(v, float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def _pose_delta(d: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_from_rotvec(d[:3])
    T[:3, 3] = d[3:]
    return T


# the calibration's state is the pipeline's one rig type, in the frame of its first mirror
RigState = RigModel


@dataclass(frozen=True, eq=False)
class Observations:
    """Detected corners: observation ``i`` is corner ``corner[i]`` of board pose ``frame[i]`` seen by
    camera ``camera[i]`` at pixel ``px[i]`` ``(2,)``; ``board_points`` ``(C, 3)`` (mm, board frame)."""

    frame: np.ndarray
    camera: np.ndarray
    corner: np.ndarray
    px: np.ndarray
    board_points: np.ndarray
    frame_labels: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.frame)

    @property
    def n_frames(self) -> int:
        return len(self.frame_labels)

    def subset(self, keep: np.ndarray) -> "Observations":
        return replace(self, frame=self.frame[keep], camera=self.camera[keep], corner=self.corner[keep], px=self.px[keep])

    def to_dict(self) -> dict[str, Any]:
        return {"frame": self.frame.tolist(), "camera": self.camera.tolist(), "corner": self.corner.tolist(),
                "px": self.px.tolist(), "board_points_mm": self.board_points.tolist(), "frame_labels": list(self.frame_labels)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Observations":
        return cls(np.array(d["frame"], int), np.array(d["camera"], int), np.array(d["corner"], int),
                   np.array(d["px"], float).reshape(-1, 2), np.array(d["board_points_mm"], float).reshape(-1, 3),
                   tuple(d["frame_labels"]))


@dataclass(frozen=True, eq=False)
class PosePrior:
    """A Gaussian prior on the rig poses: the CAD (nominal) poses with the assembly tolerance.

    A near-central catadioptric camera sees almost the same images when its mirror is scaled about
    the pinhole together with its distance (only the small non-centrality changes), so without a
    prior the calibration can slide along that valley: sub-pixel reprojection, millimetres of
    surface position error.  Residuals: mirror ``m >= 1``: ``(rotvec, t)`` of
    ``T_prior^-1 T`` (mirror frame); camera: ``(rotvec(R R_prior^T), c - c_prior)`` (reference
    frame); divided by ``sigma_rad`` and ``sigma_mm``.
    """

    T_ref_mirror: tuple[np.ndarray, ...]
    T_ref_cam: tuple[np.ndarray, ...]
    sigma_rad: float
    sigma_mm: float

    def to_dict(self) -> dict[str, Any]:
        return {"sigma_rad": self.sigma_rad, "sigma_mm": self.sigma_mm,
                "T_ref_mirror": [T.tolist() for T in self.T_ref_mirror], "T_ref_cam": [T.tolist() for T in self.T_ref_cam]}


@dataclass(frozen=True, eq=False)
class ParamPrior:
    """Priors and bounds on single parameters of the state: surface parameters (``kind`` ``"surface"``,
    ``index`` the mirror, ``component`` the parameter's index) and intrinsics (``"intrinsics"``, the
    camera, the index into :data:`INTRINSIC_NAMES`).

    * ``gaussian``: ``(kind, index, component, mean, sigma)``; residual ``(x - mean) / sigma``;
    * ``bounds``: ``(kind, index, component, lo, hi, scale)``; residual ``(x - hi) / scale`` above ``hi``,
      ``(x - lo) / scale`` below ``lo``, zero between (a wall: inside the bounds it pulls nothing).

    Each term is one row (so the number of rows never changes between iterations); the units are those of
    the parameter (mm, px), so ``sigma`` and ``scale`` make the row a px-equivalent residual like the corners'.
    ``why``: one line per term for the calibration's record."""

    gaussian: tuple[tuple[str, int, int, float, float], ...] = ()
    bounds: tuple[tuple[str, int, int, float, float, float], ...] = ()
    why: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {"gaussian": [list(g) for g in self.gaussian], "bounds": [list(b) for b in self.bounds],
                "why": list(self.why),
                "definition": "gaussian: [kind, index, component, mean, sigma]; bounds: [kind, index, component, lo, hi, "
                              "scale] (a wall: zero inside, (x - bound) / scale outside)"}

    def values(self, state: RigState) -> tuple[np.ndarray, np.ndarray]:
        """The present values of the Gaussian and the bounded parameters."""
        def val(kind, i, c):
            return float(state.surfaces[i].params[c] if kind == "surface" else _intrinsics_vector(state.intrinsics[i])[c])
        return (np.array([val(k, i, c) for k, i, c, *_ in self.gaussian]),
                np.array([val(k, i, c) for k, i, c, *_ in self.bounds]))

    def at_bounds(self, state: RigState, rel: float = 1e-3) -> list[str]:
        """The bounded parameters within ``rel`` of the bound range from a bound, in words."""
        _, x = self.values(state)
        out = []
        for (k, i, c, lo, hi, _), v in zip(self.bounds, x):
            tol = rel * (hi - lo)
            if v <= lo + tol or v >= hi - tol:
                name = (state.surfaces[i].param_names[c] if k == "surface" else INTRINSIC_NAMES[c])
                out.append(f"{k} {i} {name} = {v:.6g} at its bound [{lo:.6g}, {hi:.6g}]")
        return out


def _param_prior_rows(state: RigState, prior: ParamPrior, blocks: dict, n: int | None):
    g, b = prior.values(state)
    res = [(g - np.array([t[3] for t in prior.gaussian])) / np.array([t[4] for t in prior.gaussian])] if len(g) else []
    if len(b):
        lo = np.array([t[3] for t in prior.bounds])
        hi = np.array([t[4] for t in prior.bounds])
        sc = np.array([t[5] for t in prior.bounds])
        res.append(np.where(b > hi, (b - hi) / sc, np.where(b < lo, (b - lo) / sc, 0.0)))
    r = np.concatenate(res) if res else np.zeros(0)
    if n is None:
        return r, None
    J = np.zeros((len(r), n))
    terms = [(k, i, c, 1.0 / s) for k, i, c, _, s in prior.gaussian]
    terms += [(k, i, c, (1.0 / sc) if (v > hi or v < lo) else 0.0) for (k, i, c, lo, hi, sc), v in zip(prior.bounds, b)]
    for row, (k, i, c, d) in enumerate(terms):
        blk = blocks.get((k, i))
        if blk is not None and c in blk.mask:
            J[row, blk.start + blk.mask.index(c)] = d
    return r, J


def _any_prior_rows(state: RigState, prior, blocks: dict, n: int | None):
    """Rows of a :class:`PosePrior`, a :class:`ParamPrior` or a tuple of them."""
    parts = prior if isinstance(prior, tuple) else (prior,)
    out = [(_param_prior_rows if isinstance(p, ParamPrior) else _prior_rows)(state, p, blocks, n) for p in parts]
    r = np.concatenate([o[0] for o in out])
    return r, (None if n is None else np.vstack([o[1] for o in out]))


def _prior_rows(state: RigState, prior: PosePrior, blocks: dict, n: int | None):
    from ..frames import rotvec_from_rotation

    res, rows = [], []
    for m in range(1, len(state.T_ref_mirror)):
        D = invert_T(prior.T_ref_mirror[m]) @ state.T_ref_mirror[m]
        res.append(np.concatenate([rotvec_from_rotation(D[:3, :3]) / prior.sigma_rad, D[:3, 3] / prior.sigma_mm]))
        if n is not None:
            J = np.zeros((6, n))
            b = blocks.get(("mirror_pose", m))
            if b is not None:
                full = np.diag([1 / prior.sigma_rad] * 3 + [1 / prior.sigma_mm] * 3)
                full[3:, 3:] = D[:3, :3] / prior.sigma_mm
                J[:, b.start:b.start + b.size] = full[:, list(b.mask)]
            rows.append(J)
    for c in range(len(state.T_ref_cam)):
        T, T0 = state.T_ref_cam[c], prior.T_ref_cam[c]
        res.append(np.concatenate([rotvec_from_rotation(T[:3, :3] @ T0[:3, :3].T) / prior.sigma_rad,
                                   (T[:3, 3] - T0[:3, 3]) / prior.sigma_mm]))
        if n is not None:
            J = np.zeros((6, n))
            b = blocks.get(("camera_pose", c))
            if b is not None:
                full = np.zeros((6, 6))
                full[:3, :3] = np.eye(3) / prior.sigma_rad
                full[3:, :3] = -skew(T[:3, 3]) / prior.sigma_mm
                full[3:, 3:] = np.eye(3) / prior.sigma_mm
                J[:, b.start:b.start + b.size] = full[:, list(b.mask)]
            rows.append(J)
    return np.concatenate(res), (np.vstack(rows) if n is not None else None)


@dataclass(frozen=True)
class Block:
    kind: str          # "surface", "mirror_pose", "camera_pose", "intrinsics", "board"
    index: int
    start: int
    mask: tuple[int, ...]   # which components of the block's full vector are free

    @property
    def size(self) -> int:
        return len(self.mask)


@dataclass(frozen=True, eq=False)
class Layout:
    """Which parameters are free, and where they sit in the increment vector."""

    blocks: tuple[Block, ...]
    n: int
    n_shared: int            # the columns before the first board block
    gauge: tuple[str, ...]   # gauge freedoms removed, in words
    board_centre: tuple[float, float, float] = (0.0, 0.0, 0.0)   # board-frame point boards turn about (mm)

    @classmethod
    def build(cls, state: RigState, n_frames: int, *, surfaces: bool = True, rig: bool = True,
              intrinsics: dict[int, tuple[str, ...]] | None = None, boards: bool = True,
              fixed_surfaces: tuple[int, ...] = (), board_centre=(0.0, 0.0, 0.0),
              camera_fixed: dict[int, tuple[int, ...]] | None = None, hold_weak_rolls: bool = False) -> "Layout":
        """``camera_fixed``: per camera, pose components (0-2 rotation, 3-5 translation) held fixed.
        ``hold_weak_rolls``: hold the rolls of ``"weak"`` models as well as the gauge ones."""
        blocks: list[Block] = []
        gauge = [f"pose of the reference frame (mirror {state.mirror_names[0]!r} defines it)"]
        k = 0
        why = {"gauge": "a turned mirror and a phase-shifted shape are the same surface in this model",
               "weak": "held while the shape forms: only the model's Nyquist term tells it from a phase shift"}

        def roll_held(m: int) -> str | None:
            if is_symmetric(state.surfaces[m]):
                return "symmetric model"
            f = roll_freedom(state.surfaces[m])
            return why[f] if f == "gauge" or (f == "weak" and hold_weak_rolls) else None

        def add(kind, idx, mask):
            nonlocal k
            if mask:
                blocks.append(Block(kind, idx, k, tuple(mask)))
                k += len(mask)

        if surfaces:
            for m, s in enumerate(state.surfaces):
                if m not in fixed_surfaces:
                    add("surface", m, list(range(s.n_params)))
        if rig:
            for m in range(1, len(state.surfaces)):
                mask = [0, 1, 2, 3, 4, 5]
                held = roll_held(m)
                if held:
                    mask.remove(2)
                    gauge.append(f"rotation of mirror {state.mirror_names[m]!r} about its axis ({held})")
                add("mirror_pose", m, mask)
            for c in range(len(state.camera_names)):
                mask = [0, 1, 2, 3, 4, 5]
                held = roll_held(0) if c == 0 else None
                if held:
                    mask.remove(2)
                    gauge.append(f"rotation of the rig about the axis of mirror {state.mirror_names[0]!r} "
                                 f"({held}; camera {state.camera_names[0]!r} roll held)")
                for i in (camera_fixed or {}).get(c, ()):
                    if i in mask:
                        mask.remove(i)
                add("camera_pose", c, mask)
        for c, names in (intrinsics or {}).items():
            add("intrinsics", c, [INTRINSIC_NAMES.index(n) for n in names])
        n_shared = k
        if boards:
            for f in range(n_frames):
                add("board", f, [0, 1, 2, 3, 4, 5])
        return cls(tuple(blocks), k, n_shared, tuple(gauge), tuple(float(v) for v in board_centre))

    def names(self, state: RigState) -> list[str]:
        out = []
        pose = ("wx", "wy", "wz", "tx", "ty", "tz")
        for b in self.blocks:
            if b.kind == "surface":
                pn = state.surfaces[b.index].param_names
                out += [f"mirror:{state.mirror_names[b.index]}.{pn[i]}" for i in b.mask]
            elif b.kind == "mirror_pose":
                out += [f"mirror:{state.mirror_names[b.index]}.pose.{pose[i]}" for i in b.mask]
            elif b.kind == "camera_pose":
                out += [f"camera:{state.camera_names[b.index]}.pose.{pose[i]}" for i in b.mask]
            elif b.kind == "intrinsics":
                out += [f"camera:{state.camera_names[b.index]}.{INTRINSIC_NAMES[i]}" for i in b.mask]
            else:
                out += [f"board{b.index}.{pose[i]}" for i in b.mask]
        return out


@dataclass(eq=False)
class Evaluation:
    residual: np.ndarray          # (2N,) predicted - observed (px)
    valid: np.ndarray             # (N,) a reflection point was found
    J: sp.csr_matrix | None       # (2N, n) or None when only residuals were asked for
    reg_residual: np.ndarray      # regularisation rows (px-equivalent)
    reg_J: Any | None             # (R, n) scipy.sparse CSR: smoothness and prior rows
    start_xy: np.ndarray          # (N, 2) reflection points (mirror frame x, y): the next warm start
    px: np.ndarray                # (N, 2) predicted pixels (NaN where invalid)


def _intrinsics_vector(K: PinholeCamera) -> np.ndarray:
    return np.array([K.fx, K.fy, K.cx, K.cy, *K.dist])


def _with_intrinsics(K: PinholeCamera, v: np.ndarray) -> PinholeCamera:
    return PinholeCamera(K.width, K.height, float(v[0]), float(v[1]), float(v[2]), float(v[3]), tuple(float(x) for x in v[4:9]))


class _Triplets:
    """The sparse Jacobian's entries as they are found: rows, columns and values (summed into CSR at the end)."""

    def __init__(self) -> None:
        self.rows: list[np.ndarray] = []
        self.cols: list[np.ndarray] = []
        self.vals: list[np.ndarray] = []

    def put(self, idx: np.ndarray, block: Block | None, D: np.ndarray) -> None:
        """``D`` ``(n, 2, full_size)``: derivatives of observations ``idx`` by ``block``'s full vector; its free
        components are kept."""
        if block is None:
            return
        D = D[:, :, list(block.mask)]
        r = (2 * idx[:, None, None] + np.arange(2)[None, :, None]) * np.ones((1, 1, block.size), int)
        c = block.start + np.arange(block.size)[None, None, :] * np.ones((len(idx), 2, 1), int)
        self.rows.append(r.ravel())
        self.cols.append(c.ravel())
        self.vals.append(D.ravel())

    def matrix(self, n_rows: int, n_cols: int) -> sp.csr_matrix:
        if self.rows:
            return sp.csr_matrix((np.concatenate(self.vals), (np.concatenate(self.rows), np.concatenate(self.cols))),
                                 shape=(n_rows, n_cols))
        return sp.csr_matrix((n_rows, n_cols))


@dataclass(frozen=True, eq=False)
class _CameraView:
    """The corners ``sel`` seen by camera ``c`` through mirror ``m``: the mirror-frame transforms, the board poses
    ``Tb`` ``(n, 4, 4)`` and corners ``xb`` ``(n, 3)`` (board frame), and the points ``X_m`` ``(n, 3)`` (mirror
    frame)."""

    c: int
    m: int
    sel: np.ndarray
    T_m_ref: np.ndarray
    T_m_c: np.ndarray
    Tb: np.ndarray
    xb: np.ndarray
    X_m: np.ndarray


def _camera_view(state: RigState, T_ref_board: np.ndarray, obs: Observations, c: int, sel: np.ndarray) -> _CameraView:
    m = state.camera_mirror[c]
    T_m_ref = invert_T(state.T_ref_mirror[m])
    T_m_c = T_m_ref @ state.T_ref_cam[c]
    Tb = T_ref_board[obs.frame[sel]]                                   # (n, 4, 4)
    xb = obs.board_points[obs.corner[sel]]                             # (n, 3)
    X_ref = np.einsum("nij,nj->ni", Tb[:, :3, :3], xb) + Tb[:, :3, 3]
    X_m = X_ref @ T_m_ref[:3, :3].T + T_m_ref[:3, 3]
    return _CameraView(c, m, sel, T_m_ref, T_m_c, Tb, xb, X_m)


def _project_view(state: RigState, v: _CameraView, layout: Layout | None, blocks: dict, start_xy: np.ndarray | None):
    """``(px, reflection, jacobian or None)`` of the view's corners: the forward projection alone without a
    ``layout``, else with the Jacobian (compiled where it can be)."""
    surf = state.surfaces[v.m]
    K = state.intrinsics[v.c]
    want_sb = (("surface", v.m) in blocks)
    lo, hi = state.r_ranges[v.m]
    # a cold start searches only where the model is backed by data: a spline deviation continues
    # linearly past its grid, which can make a spurious shortest path there
    slo, shi = (max(lo, surf.r_min), min(hi, surf.r_max)) if isinstance(surf, HeightField) else (lo, hi)
    kw = {"search_range": (slo, shi) if shi > slo else (lo, hi)}
    if start_xy is not None:
        st = start_xy[v.sel]
        if np.all(np.isfinite(st)):
            kw["start_xy"] = st
    span = hi - lo   # the models extend smoothly past the stereo region: a point the start model puts
    r_ext = (max(0.0, lo - 0.15 * span), hi + 0.15 * span)  # just outside it must not flicker in and out
    if layout is None:     # residuals only: the forward projection
        px, refl = project_points(surf, K, v.T_m_c, v.X_m, r_ext, **kw)
        return px, refl, None
    if COMPILED and kernels.supports(surf):     # the numba Jacobian: the numpy one's result to ~1e-11 px
        J = kernels.projection_jacobian(surf, K, v.T_m_c, v.X_m, r_ext, params=want_sb, **kw)
    else:
        J = project_points_jacobian(surf, K, v.T_m_c, v.X_m, r_ext,
                                    param_derivatives=(lambda x, y, s=surf: surface_param_derivatives(s, x, y)) if want_sb else None,
                                    **kw)
    return J.px, J.reflection, J


def _intrinsics_columns(K: PinholeCamera, p_cam: np.ndarray, mask: tuple[int, ...]) -> np.ndarray:
    """``(n, 2, 9)``: d px / d intrinsics of points ``p_cam`` ``(n, 3)`` (camera frame) by central differences,
    for the components in ``mask`` (the others zero)."""
    v0 = _intrinsics_vector(K)
    D = np.zeros((len(p_cam), 2, 9))
    for i in mask:
        h = 1e-6 * max(1.0, abs(v0[i]))
        vp, vm = v0.copy(), v0.copy()
        vp[i] += h
        vm[i] -= h
        D[:, :, i] = (_with_intrinsics(K, vp).project(p_cam) - _with_intrinsics(K, vm).project(p_cam)) / (2 * h)
    return D


def _view_jacobian(jac: _Triplets, state: RigState, obs: Observations, layout: Layout, blocks: dict,
                   v: _CameraView, J, ok: np.ndarray) -> None:
    """The Jacobian entries of the view's corners (zero where a corner has no reflection point ``ok``): its
    mirror's surface and pose, its camera's pose and intrinsics, and each board."""
    m, c, sel = v.m, v.c, v.sel
    z = lambda D: np.where(ok[:, None, None], D, 0.0)  # noqa: E731
    dP, dC, dW = z(J.d_point), z(J.d_centre), z(J.d_rotation)
    R_m_c = v.T_m_c[:3, :3]
    if ("surface", m) in blocks:
        jac.put(sel, blocks[("surface", m)], z(J.d_params))
    if ("mirror_pose", m) in blocks:
        c_m = v.T_m_c[:3, 3]
        d_w = dP @ skew(v.X_m) + dC @ skew(c_m)[None] - dW @ R_m_c.T[None]
        d_t = -(dP + dC)
        jac.put(sel, blocks[("mirror_pose", m)], np.concatenate([d_w, d_t], axis=2))
    if ("camera_pose", c) in blocks:
        c_ref = state.T_ref_cam[c][:3, 3]
        R_ref_c = state.T_ref_cam[c][:3, :3]
        A = dC @ v.T_m_ref[:3, :3][None]
        d_w = A @ (-skew(c_ref))[None] + dW @ R_ref_c.T[None]
        jac.put(sel, blocks[("camera_pose", c)], np.concatenate([d_w, A], axis=2))
    if ("intrinsics", c) in blocks:
        p_cam = (J.reflection.point - v.T_m_c[:3, 3]) @ R_m_c
        jac.put(sel, blocks[("intrinsics", c)], z(_intrinsics_columns(state.intrinsics[c], p_cam,
                                                                      blocks[("intrinsics", c)].mask)))
    B = np.einsum("ij,njk->nik", v.T_m_ref[:3, :3], v.Tb[:, :3, :3])          # R_m_ref R_ref_b
    A = dP @ B
    d_w = A @ (-skew(v.xb - np.array(layout.board_centre)))
    D_board = np.concatenate([d_w, A], axis=2)
    fr = obs.frame[sel]
    for f in np.unique(fr):
        b = blocks.get(("board", int(f)))
        if b is not None:
            i = fr == f
            jac.put(sel[i], b, D_board[i])


def _smoothness_rows(state: RigState, reg_weight: float, layout: Layout | None, blocks: dict):
    """``(residual, Jacobian or None)`` of the spline smoothness rows (:func:`.models.regularisation_rows`)."""
    reg_r, reg_J = np.zeros(0), None
    parts_r, parts_J = [], []
    for m, s in enumerate(state.surfaces):
        rr = regularisation_rows(s, reg_weight)
        if rr is None:
            continue
        A, b0 = rr
        parts_r.append(A @ s.params - b0)
        if layout is not None:
            blk = blocks.get(("surface", m))
            if blk is not None:
                Am = A[:, list(blk.mask)].tocoo()
                parts_J.append(sp.csr_matrix((Am.data, (Am.row, blk.start + Am.col)), shape=(A.shape[0], layout.n)))
            else:
                parts_J.append(sp.csr_matrix((A.shape[0], layout.n)))
    if parts_r:
        reg_r = np.concatenate(parts_r)
        reg_J = sp.vstack(parts_J, format="csr") if parts_J else None
    return reg_r, reg_J


def evaluate(state: RigState, T_ref_board: np.ndarray, obs: Observations, layout: Layout | None, *,
             start_xy: np.ndarray | None = None, reg_weight: float = 0.0, prior=None) -> Evaluation:
    """Residuals (and, with a ``layout``, the sparse Jacobian) at the current state.

    ``prior``: a :class:`PosePrior`, a :class:`ParamPrior` or a tuple of them (their rows follow the
    smoothness rows).
    ``T_ref_board``: ``(F, 4, 4)`` board poses.  ``start_xy``: warm start ``(N, 2)`` for the
    reflection points (NaN rows are searched from scratch).
    """
    N = obs.n
    res = np.zeros((N, 2))
    px_all = np.full((N, 2), np.nan)
    valid = np.zeros(N, bool)
    new_start = np.full((N, 2), np.nan)
    blocks = {} if layout is None else {(b.kind, b.index): b for b in layout.blocks}
    jac = _Triplets()
    for c in range(len(state.camera_names)):
        sel = np.nonzero(obs.camera == c)[0]
        if sel.size == 0:
            continue
        v = _camera_view(state, T_ref_board, obs, c, sel)
        px, refl, J = _project_view(state, v, layout, blocks, start_xy)
        ok = refl.converged & np.all(np.isfinite(px), axis=1)
        valid[sel] = ok
        px_all[sel] = px
        res[sel] = np.where(ok[:, None], px - obs.px[sel], 0.0)
        new_start[sel] = refl.point[:, :2]
        if layout is not None:
            _view_jacobian(jac, state, obs, layout, blocks, v, J, ok)
    Jm = None if layout is None else jac.matrix(2 * N, layout.n)
    reg_r, reg_J = _smoothness_rows(state, reg_weight, layout, blocks) if reg_weight > 0 else (np.zeros(0), None)
    if prior is not None:
        pr, pJ = _any_prior_rows(state, prior, blocks, None if layout is None else layout.n)
        reg_r = np.concatenate([reg_r, pr])
        if pJ is not None:
            pJ = sp.csr_matrix(pJ)
            reg_J = pJ if reg_J is None else sp.vstack([reg_J, pJ], format="csr")
    return Evaluation(res.ravel(), valid, Jm, reg_r, reg_J, new_start, px_all)


def apply_step(state: RigState, T_ref_board: np.ndarray, layout: Layout, delta: np.ndarray) -> tuple[RigState, np.ndarray]:
    """Fold the increment ``delta`` ``(layout.n,)`` into a new state and new board poses."""
    surfaces = list(state.surfaces)
    T_mir = list(state.T_ref_mirror)
    T_cam = list(state.T_ref_cam)
    Ks = list(state.intrinsics)
    Tb = T_ref_board.copy()
    C = np.eye(4)
    C[:3, 3] = layout.board_centre
    Ci = invert_T(C)
    for b in layout.blocks:
        full = np.zeros(9 if b.kind == "intrinsics" else (surfaces[b.index].n_params if b.kind == "surface" else 6))
        full[list(b.mask)] = delta[b.start:b.start + b.size]
        if b.kind == "surface":
            surfaces[b.index] = surfaces[b.index].with_params(surfaces[b.index].params + full)
        elif b.kind == "mirror_pose":
            T_mir[b.index] = T_mir[b.index] @ _pose_delta(full)
        elif b.kind == "camera_pose":
            T_cam[b.index] = _pose_delta(full) @ T_cam[b.index]
        elif b.kind == "intrinsics":
            Ks[b.index] = _with_intrinsics(Ks[b.index], _intrinsics_vector(Ks[b.index]) + full)
        else:
            Tb[b.index] = Tb[b.index] @ C @ _pose_delta(full) @ Ci
    return replace(state, surfaces=tuple(surfaces), T_ref_mirror=tuple(T_mir), T_ref_cam=tuple(T_cam),
                   intrinsics=tuple(Ks)), Tb

