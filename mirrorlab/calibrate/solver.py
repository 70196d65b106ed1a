"""Levenberg-Marquardt over the calibration problem, with a robust loss and outlier rejection.

The normal equations ``(J^T W J + lambda diag(J^T W J)) d = -J^T W r`` are formed from the sparse
Jacobian of :mod:`.problem` (board poses touch only their own rows) and solved densely (a few
hundred unknowns).  Marquardt's diagonal scaling makes the step independent of parameter units
(mm, rad, px, polynomial coefficients).  The loss is Huber on each corner's reprojection distance
(IRLS weights), so a wrong corner pulls linearly, not quadratically.  After convergence,
corners further than ``max(outlier_min_px, outlier_sigmas * sigma)`` from their prediction
(``sigma`` from the median distance, Rayleigh) are rejected with their reason and the solve
is repeated; a calibration that cannot proceed returns a :class:`SolveResult` with
``converged = False`` and a reason, never raises.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, NamedTuple

import numpy as np
import scipy.linalg as sla

from .problem import Evaluation, Layout, Observations, PosePrior, RigState, apply_step, evaluate

__all__ = ["SolveOptions", "SolveResult", "solve", "per_point_errors"]

#: an observation whose corner has no reflection point on the mirror's modelled radii (the stereo part
#: of a rig mirror, the whole mirror of a single-mirror camera) under the fitted model
NO_REFLECTION_REASON = "no reflection point on the mirror under the fitted model"


@dataclass(frozen=True)
class SolveOptions:
    max_iter: int = 100
    huber_px: float = 1.0            # Huber threshold on a corner's distance (at least 3 robust sigmas)
    outlier_sigmas: float = 5.0
    outlier_min_px: float = 2.0      # never reject below this: model misfit is not an outlier
    outlier_rounds: int = 3
    reg_weight: float = 0.0          # spline smoothness (see models.regularisation_rows)
    ftol: float = 1e-6               # relative cost decrease of one accepted step that ends the iterations
    xtol: float = 1e-12
    geodesic: bool = False           # geodesic acceleration (one extra residual evaluation per step)
    pose_clip: float = 1.0           # scale of the per-step pose limits (_POSE_CLIP); 0 disables them
    # RMS (px) of all residual terms below which the fit is at the rounding floor and stops: the
    # reflection solve ends at ~1e-12 mm and noise-free fits bottom out at ~3e-13 px, where the relative
    # cost decrease of a step is rounding noise (a stopping test on it is decided by the CPU's vector
    # units and the BLAS kernel); any real detector is 1e7 times noisier than this
    rms_floor_px: float = 1e-9

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(eq=False)
class SolveResult:
    state: RigState
    T_ref_board: np.ndarray
    obs: Observations                      # the observations kept (inliers)
    converged: bool
    reason: str
    iterations: int
    rms_px: float                          # per-point Euclidean RMS over the kept observations
    errors_px: np.ndarray                  # per kept observation, distance (px)
    residuals_px: np.ndarray               # (N, 2) predicted - observed
    rejected: list[dict[str, Any]] = field(default_factory=list)
    history: list[dict[str, float]] = field(default_factory=list)
    seconds: float = 0.0
    layout: Layout | None = None


def per_point_errors(res: np.ndarray) -> np.ndarray:
    return np.linalg.norm(res.reshape(-1, 2), axis=1)


def _cost(ev, k: float) -> float:
    e = per_point_errors(ev.residual)[ev.valid]
    rho = np.where(e <= k, e * e, 2 * k * e - k * k)
    return float(rho.sum() + np.sum(ev.reg_residual ** 2))


#: largest rotation (rad) and translation (mm) one step may give a pose: a board seen under a wrong
#: start model can ask for a 1 rad turn along its weakly determined direction, far outside the
#: linear range; clipping that board alone keeps one bad board from stalling the whole step
_POSE_CLIP = {"board": (0.05, 20.0), "mirror_pose": (0.02, 2.0), "camera_pose": (0.02, 2.0)}


def _clip_pose_steps(step: np.ndarray, layout: Layout, factor: float = 1.0) -> tuple[np.ndarray, int]:
    """The step with each pose block scaled into its limit, and how many blocks were scaled."""
    step = step.copy()
    n_clipped = 0
    for b in layout.blocks:
        lim = _POSE_CLIP.get(b.kind)
        if lim is None:
            continue
        seg = step[b.start:b.start + b.size]
        full = np.zeros(6)
        full[list(b.mask)] = seg
        f = min(1.0, factor * lim[0] / max(np.linalg.norm(full[:3]), 1e-300),
                factor * lim[1] / max(np.linalg.norm(full[3:]), 1e-300))
        step[b.start:b.start + b.size] = seg * f
        n_clipped += f < 1.0
    return step, n_clipped


#: shared-column density below which ``J^T W J`` is formed as a sparse product: a spline's corner touches
#: 16 of its mirror's coefficients (plus the poses), so a dense product over 1000+ columns is mostly zeros
SPARSE_NORMAL_DENSITY = 0.05


def _normal_matrix(J, W: np.ndarray, n_shared: int) -> np.ndarray:
    """``J^T W J`` (dense ``(n, n)``): a sparse product when the shared columns are sparse (splines), else
    the shared columns dense (BLAS) and the board columns sparse (block diagonal)."""
    import scipy.sparse as sp

    n = J.shape[1]
    if n_shared and J.shape[0] and sp.issparse(J):
        Jr = J.tocsr()
        nnz_shared = int(np.count_nonzero(Jr.indices < n_shared))
        if nnz_shared < SPARSE_NORMAL_DENSITY * J.shape[0] * n_shared:
            return np.asarray((Jr.T @ Jr.multiply(W[:, None]).tocsr()).toarray())
    Js = J[:, :n_shared].toarray()
    Jb = J[:, n_shared:].tocsc()
    A = np.empty((n, n))
    WJs = Js * W[:, None]
    # (scipy's dsyrk, half the flops, measured slower than numpy's matmul here: 0.48 against 0.41 s)
    A[:n_shared, :n_shared] = Js.T @ WJs
    C = (Jb.T @ WJs)                       # (n_board, n_shared)
    A[n_shared:, :n_shared] = C
    A[:n_shared, n_shared:] = C.T
    A[n_shared:, n_shared:] = (Jb.T @ Jb.multiply(W[:, None]).tocsc()).toarray()
    return A


def _geodesic(v: np.ndarray, cf, state, Tb, obs, layout, ev, J, W, opt) -> np.ndarray:
    """Add Transtrum's geodesic acceleration to the LM step ``v`` (curved, narrow valleys).

    ``r''_v ~ (2/h) ((r(x + h v) - r(x)) / h - J v)``; ``a = -(J^T W J + lambda D)^-1 J^T W r''_v``;
    the step becomes ``v + a / 2`` when ``2 |a| / |v| <= 0.75`` (else ``v`` unchanged).
    """
    h = 0.1
    try:
        s2, Tb2 = apply_step(state, Tb, layout, h * v)
        r2 = evaluate(s2, Tb2, obs, None, start_xy=ev.start_xy, reg_weight=0.0).residual
    except (ValueError, FloatingPointError):
        return v
    rpp = (2.0 / h) * ((r2 - ev.residual) / h - J @ v)
    rpp[~np.repeat(ev.valid, 2)] = 0.0
    a = -sla.cho_solve(cf, J.T @ (W * rpp), check_finite=False)
    if 2.0 * np.linalg.norm(a) <= 0.75 * np.linalg.norm(v):
        return v + 0.5 * a
    return v


class _Fit(NamedTuple):
    """What stays fixed through one Levenberg-Marquardt run."""

    obs: Observations
    layout: Layout
    opt: SolveOptions
    prior: PosePrior | None
    log: Callable[[str], None] | None


class _Step(NamedTuple):
    """An accepted step: the increment, the state and board poses it gives, their evaluation (with the
    Jacobian) and cost, and how many pose blocks were limited."""

    step: np.ndarray
    state: RigState
    Tb: np.ndarray
    ev: Evaluation
    cost: float
    n_clip: int


def _huber_threshold(ev: Evaluation, opt: SolveOptions) -> float:
    """The Huber threshold (px): the given one, or 3 robust sigmas when the fit is still far off (a threshold
    below the typical error turns IRLS into a slow, linearly converging iteration)."""
    e0 = per_point_errors(ev.residual)[ev.valid]
    return max(opt.huber_px, 3.0 * float(np.median(e0)) / 1.1774)


def _normal_equations(ev: Evaluation, layout: Layout, k: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(A, g, W)``: ``J^T W J`` plus the regularisation and prior rows' ``J_r^T J_r`` (dense ``(n, n)``),
    the gradient ``J^T W r + J_r^T r_r`` ``(n,)`` and the IRLS weights ``W`` ``(2 N,)`` of the Huber loss at
    threshold ``k`` (px)."""
    e = per_point_errors(ev.residual)
    w = np.where(ev.valid, np.where(e <= k, 1.0, k / np.maximum(e, 1e-300)), 0.0)
    W = np.repeat(w, 2)
    J = ev.J
    A = _normal_matrix(J, W, layout.n_shared)
    g = J.T @ (W * ev.residual)
    if ev.reg_J is not None:
        A += (ev.reg_J.T @ ev.reg_J).toarray()
        g += ev.reg_J.T @ ev.reg_residual
    return A, g, W


def _damped_step(fit: _Fit, state: RigState, Tb: np.ndarray, ev: Evaluation, A: np.ndarray, g: np.ndarray,
                 W: np.ndarray, k: float, cost: float, lam: float) -> tuple[_Step | None, float]:
    """The first damped step ``(A + lam diag(A)) d = -g`` that lowers the cost, ``lam`` raised until one does
    (tenfold after a failed factorisation or a step out of a model's domain, by Nielsen's growing factor after a
    step that does not lower the cost); ``(None, lam)`` when none does below ``lam = 1e12``."""
    opt, layout = fit.opt, fit.layout
    d = np.diag(A).copy()
    d[d <= 0] = 1.0
    nu = 2.0
    diag = np.arange(len(d))
    while lam < 1e12:
        M = A.copy()
        M[diag, diag] += lam * d
        try:
            cf = sla.cho_factor(M, check_finite=False, overwrite_a=True)
            step = -sla.cho_solve(cf, g, check_finite=False)
        except (np.linalg.LinAlgError, ValueError):
            lam *= 10
            continue
        if opt.geodesic:
            step = _geodesic(step, cf, state, Tb, fit.obs, layout, ev, ev.J, W, opt)
        n_clip = 0
        if opt.pose_clip > 0:
            step, n_clip = _clip_pose_steps(step, layout, opt.pose_clip)
        s2, Tb2 = apply_step(state, Tb, layout, step)
        try:   # a trial step needs the cost only: the Jacobian is formed once a step is accepted
            ev2 = evaluate(s2, Tb2, fit.obs, None, start_xy=ev.start_xy, reg_weight=opt.reg_weight, prior=fit.prior)
        except (ValueError, FloatingPointError) as ex:  # a step that leaves a model's domain
            lam *= 10
            if fit.log:
                fit.log(f"  step refused ({ex})")
            continue
        lost = int(ev.valid.sum() - (ev2.valid & ev.valid).sum())
        cost2 = _cost(ev2, k) if lost == 0 else np.inf
        if cost2 < cost:
            ev2 = evaluate(s2, Tb2, fit.obs, layout, start_xy=ev2.start_xy, reg_weight=opt.reg_weight, prior=fit.prior)
            return _Step(step, s2, Tb2, ev2, _cost(ev2, k), n_clip), lam
        lam *= nu   # Nielsen's update: grow faster after repeated failures
        nu *= 2
    return None, lam


def _record(history: list, ev: Evaluation, cost: float, lam: float, rho: float, n_clip: int,
            log: Callable[[str], None] | None) -> None:
    """One accepted iteration in the cost history (and the log)."""
    rms = float(np.sqrt(np.mean(per_point_errors(ev.residual)[ev.valid] ** 2)))
    history.append({"iteration": len(history) + 1, "cost": cost, "rms_px": rms, "lambda": lam})
    if log:
        log(f"  iteration {len(history)}: rms {rms:.4f} px, cost {cost:.6g}, lambda {lam:.2g}, "
            f"gain ratio {rho:.3f}" + (f", {n_clip} pose steps limited" if n_clip else ""))


def _lm(state: RigState, Tb: np.ndarray, fit: _Fit, history: list, start_xy: np.ndarray | None = None):
    """Levenberg-Marquardt from ``state`` and board poses ``Tb``: ``(state, Tb, evaluation, converged, reason,
    iterations)``; the accepted iterations are appended to ``history``."""
    opt, layout = fit.opt, fit.layout
    ev = evaluate(state, Tb, fit.obs, layout, start_xy=start_xy, reg_weight=opt.reg_weight, prior=fit.prior)
    if not ev.valid.any():
        return state, Tb, ev, False, "no corner has a reflection point on the mirror under the start model", 0
    k = _huber_threshold(ev, opt)
    cost = _cost(ev, k)
    lam = 1e-3
    reason = "iteration limit"
    conv = False
    it = 0
    floor_cost = (int(ev.valid.sum()) + len(ev.reg_residual)) * opt.rms_floor_px ** 2
    floor_reason = f"converged (residuals at the rounding floor: RMS below {opt.rms_floor_px:g} px)"
    if cost <= floor_cost:   # already there (a start at the solution): no step to take
        return state, Tb, ev, True, floor_reason, 0
    for it in range(1, opt.max_iter + 1):
        A, g, W = _normal_equations(ev, layout, k)
        s, lam = _damped_step(fit, state, Tb, ev, A, g, W, k, cost, lam)
        if s is None:
            conv = True
            reason = "converged (no step decreases the cost)"
            break
        rel = (cost - s.cost) / max(cost, 1e-300)
        pred = -(2.0 * s.step @ g + s.step @ (A @ s.step))     # decrease the (IRLS) quadratic model predicts
        rho = (cost - s.cost) / pred if pred > 0 else 0.0
        state, Tb, ev, cost = s.state, s.Tb, s.ev, s.cost
        lam = max(lam * max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3), 1e-12)
        _record(history, ev, cost, lam, rho, s.n_clip, fit.log)
        if cost <= floor_cost:
            conv = True
            reason = floor_reason
            break
        if rel < opt.ftol or np.linalg.norm(s.step) < opt.xtol:
            conv = True
            reason = "converged (relative cost decrease below ftol)"
            break
    return state, Tb, ev, conv, reason, it


def solve(state: RigState, T_ref_board: np.ndarray, obs: Observations, layout: Layout,
          options: SolveOptions | None = None, *, log: Callable[[str], None] | None = None,
          prior: PosePrior | None = None) -> SolveResult:
    """Minimise the robust reprojection cost; reject outliers between rounds (each with its reason)."""
    opt = options or SolveOptions()
    t0 = time.perf_counter()
    history: list[dict[str, float]] = []
    rejected: list[dict[str, Any]] = []
    Tb = np.array(T_ref_board, float)
    conv, reason, its = False, "", 0
    start = None   # warm start of the reflection points, kept across rounds (a cold search could pick
    #               another stationary point of a model far outside the data, e.g. a spline's extension)
    for rnd in range(opt.outlier_rounds + 1):
        try:
            state, Tb, ev, conv, reason, it = _lm(state, Tb, _Fit(obs, layout, opt, prior, log), history, start)
        except (np.linalg.LinAlgError, FloatingPointError, ValueError) as ex:
            return SolveResult(state, Tb, obs, False, f"solver failed: {ex}", its, float("nan"), np.zeros(0),
                               np.zeros((0, 2)), rejected, history, time.perf_counter() - t0, layout)
        its += it
        e = per_point_errors(ev.residual)
        bad_refl = ~ev.valid
        ev_ok = e[ev.valid]
        if ev_ok.size == 0:
            return SolveResult(state, Tb, obs, False, reason, its, float("nan"), np.zeros(0), np.zeros((0, 2)),
                               rejected, history, time.perf_counter() - t0, layout)
        sigma = float(np.median(ev_ok)) / 1.1774
        thr = max(opt.outlier_min_px, opt.outlier_sigmas * sigma)
        out = ev.valid & (e > thr)
        drop = out | bad_refl
        if not drop.any() or rnd == opt.outlier_rounds:
            break
        for i in np.nonzero(drop)[0]:
            rejected.append({"frame": obs.frame_labels[obs.frame[i]], "camera": int(obs.camera[i]),
                             "corner": int(obs.corner[i]), "px": obs.px[i].tolist(), "round": rnd + 1,
                             "reason": (NO_REFLECTION_REASON if bad_refl[i]
                                        else f"reprojection error {e[i]:.3f} px > {thr:.3f} px "
                                             f"({opt.outlier_sigmas:g} sigma, sigma {sigma:.3f} px)")})
        if log:
            log(f"round {rnd + 1}: rejected {int(drop.sum())} observations (threshold {thr:.3f} px)")
        obs = obs.subset(~drop)
        start = ev.start_xy[~drop]
    keep = ev.valid
    e = per_point_errors(ev.residual)[keep]
    res = ev.residual.reshape(-1, 2)[keep]
    if (~keep).any():
        for i in np.nonzero(~keep)[0]:
            rejected.append({"frame": obs.frame_labels[obs.frame[i]], "camera": int(obs.camera[i]), "corner": int(obs.corner[i]),
                             "px": obs.px[i].tolist(), "round": "final",
                             "reason": NO_REFLECTION_REASON})
        obs = obs.subset(keep)
    rms = float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")
    if not np.isfinite(rms):
        conv, reason = False, "non-finite residuals"
    return SolveResult(state, Tb, obs, conv, reason, its, rms, e, res, rejected, history, time.perf_counter() - t0, layout)
