"""The calibration protocol: start from the CAD design, fit boards, then everything.

Stages (each a Levenberg-Marquardt solve of :mod:`.solver`):

1. board poses alone, rig and mirrors held at the design (start values from :mod:`.setup`);
2. ``hyperbola:1`` mirrors (rotationally symmetric), rig poses (camera-to-mirror,
   mirror-to-mirror), free intrinsics and board poses, from the design;
3. the requested model started from the fitted stage 2 (uniform hyperbolas, a polynomial fitted
   to the fitted hyperbola, Fourier terms at zero, or a zero spline deviation on top of it),
   with outlier rejection; a model whose mirror rolls are only weakly observed (``hyperbola:N``,
   even ``N``: see :func:`.models.roll_freedom`) is fitted with the rolls held, then once more
   with them free from there (:func:`solve_model`).

:func:`calibrate_observations` is the pure core (arrays in, result out); the dataset and CLI
front ends are in :mod:`.dataset` and :mod:`.single`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from .models import ModelSpec, initial_surface, parse_model, roll_freedom
from .problem import Layout, Observations, PosePrior, RigState
from .setup import init_board_poses
from .solver import SolveOptions, SolveResult, solve

__all__ = ["CalibrationResult", "FitSettings", "StageRecord", "calibrate_observations", "model_state", "solve_model",
           "fit_boards_to_rig", "DEFAULT_REG"]

#: spline smoothness weight (1/mm), see models.regularisation_rows: a 1 um kink per grid step
#: costs as much as 0.02 px of reprojection error
# spline smoothness weight (1/mm): the lowest held-out test reprojection error on the compact rig over
# W = 0.5 .. 50 (results/calibration/spline_smoothness.md)
DEFAULT_REG = 2.0


@dataclass(frozen=True)
class StageRecord:
    """One solve of the protocol (an entry of CALIB.json's ``stages``): its name, outcome, iterations, RMS over
    the kept corners (px), how many corners it kept and rejected, and its time (s)."""

    stage: str
    converged: bool
    reason: str
    iterations: int
    rms_px: float
    n_obs: int
    rejected: int
    seconds: float

    @classmethod
    def of(cls, name: str, r: SolveResult) -> "StageRecord":
        return cls(name, r.converged, r.reason, r.iterations, r.rms_px, int(r.obs.n), len(r.rejected), r.seconds)

    def to_dict(self) -> dict[str, Any]:
        return {"stage": self.stage, "converged": self.converged, "reason": self.reason, "iterations": self.iterations,
                "rms_px": self.rms_px, "n_obs": self.n_obs, "rejected": self.rejected, "seconds": self.seconds}


@dataclass(frozen=True)
class FitSettings:
    """How :func:`calibrate_observations` fits: the solver's ``options``, the spline smoothness weight
    ``reg_weight`` (1/mm; spline models only), ``prior_sigma = (rad, mm)`` of the Gaussian prior holding the rig
    poses near the start state's (the CAD rig, see :class:`.problem.PosePrior`; None: no prior) and the fewest
    board poses with corners, ``min_frames``."""

    options: SolveOptions = SolveOptions()
    reg_weight: float = DEFAULT_REG
    prior_sigma: tuple[float, float] | None = None
    min_frames: int = 3


@dataclass(eq=False)
class CalibrationResult:
    model: str
    result: SolveResult | None
    stages: list[StageRecord] = field(default_factory=list)
    failed_frames: dict[str, str] = field(default_factory=dict)
    obs_all: Observations | None = None      # every detected corner, numbered as the boards were initialised
    converged: bool = False
    reason: str = ""
    seconds: float = 0.0

    @property
    def state(self) -> RigState | None:
        return None if self.result is None else self.result.state


def model_state(state: RigState, spec: ModelSpec, *, refs: dict[int, Any] | None = None,
                hyperbolas: dict[int, tuple[float, float, float]] | None = None,
                bases: dict[int, Any] | None = None) -> RigState:
    """``state`` with every mirror's surface replaced by the start surface of model ``spec``."""
    surfs = []
    for m, s in enumerate(state.surfaces):
        ref = (refs or {}).get(m, s)
        surfs.append(initial_surface(spec, ref, state.r_ranges[m], hyperbola=(hyperbolas or {}).get(m),
                                     base=(bases or {}).get(m)))
    return replace(state, surfaces=tuple(surfs))


def _spline_on_band(surf, r: SolveResult, m: int, margin: float = 0.25):
    """Put a (zero) spline deviation's grid on the radii mirror ``m``'s observations actually use
    (plus ``margin`` of that band each side), so its nodes sit where the data are; beyond the grid
    the deviation continues linearly (see HeightField)."""
    from ..surfaces.heightfield import HeightField
    from .problem import evaluate

    ev = evaluate(r.state, r.T_ref_board, r.obs, None)
    cams = [c for c, mm in enumerate(r.state.camera_mirror) if mm == m]
    sel = np.isin(r.obs.camera, cams) & ev.valid
    if not sel.any() or not isinstance(surf, HeightField):
        return surf
    rad = np.hypot(ev.start_xy[sel, 0], ev.start_xy[sel, 1])
    lo, hi = float(rad.min()), float(rad.max())
    span = max(hi - lo, 1e-3)
    lo, hi = max(0.0, lo - margin * span), hi + margin * span
    return HeightField(np.zeros(surf.shape), lo, hi, surf.base)


def solve_model(state: RigState, T_ref_board: np.ndarray, obs: Observations, options: SolveOptions, name: str, *,
                log: Callable[[str], None] | None = None, prior: PosePrior | None = None,
                **layout_kw: Any) -> tuple[SolveResult, list[StageRecord]]:
    """One stage: solve ``state``'s models with every freedom the images observe.

    A model whose roll is ``"weak"`` (:func:`.models.roll_freedom`) starts (nearly) symmetric, where
    its roll is a gauge: left free, the first steps turn the mirror by an arbitrary angle (measured:
    0.68 rad on a noise-free ``hyperbola:4`` problem), and the solve then crawls back along the
    weakly observed roll -- or ends in the solution turned by ``2 pi / N``.  So such a stage is
    solved with the rolls held (the shape's phase carries them), then with them free from close to
    the solution, outliers as found by the first solve.  ``layout_kw`` go to :meth:`.Layout.build`.
    Returns the final result and one stage record per solve.
    """
    weak = any(roll_freedom(s) == "weak" for s in state.surfaces)
    lay = Layout.build(state, obs.n_frames, hold_weak_rolls=weak, **layout_kw)
    r = solve(state, T_ref_board, obs, lay, options, log=log, prior=prior)
    stages = [StageRecord.of(f"{name} (rolls held)" if weak else name, r)]
    if not weak or not np.isfinite(r.rms_px):
        return r, stages
    if log:
        log(f"{name}: the mirror rolls freed")
    lay = Layout.build(r.state, r.obs.n_frames, **layout_kw)
    r2 = solve(r.state, r.T_ref_board, r.obs, lay, replace(options, outlier_rounds=0), log=log, prior=prior)
    stages.append(StageRecord.of(name, r2))      # each stage record counts its own solve
    if not np.isfinite(r2.rms_px):       # the free solve failed: keep the held one, and say so
        r.reason = f"{r.reason}; with the rolls freed: {r2.reason}"
        return r, stages
    # the result carries both solves: outliers, the cost history, iterations and time
    r2.rejected = r.rejected + r2.rejected
    r2.history = r.history + [{**h, "iteration": len(r.history) + h["iteration"]} for h in r2.history]
    r2.iterations += r.iterations
    r2.seconds += r.seconds
    return r2, stages


def _check_corners(obs: Observations, min_frames: int) -> None:
    if obs.n == 0:
        raise InputError("no corners were detected in any image", field="corners")
    n_frames_used = len(set(obs.frame.tolist()))
    if n_frames_used < min_frames:
        raise InputError(f"{n_frames_used} board pose(s) with detected corners; at least {min_frames} are needed",
                         field="corners")
    if not np.all(np.isfinite(obs.px)):
        raise InputError("corner pixels contain NaN or infinite values", field="corners")


def _symmetric_stages(out: CalibrationResult, state: RigState, Tb: np.ndarray, obs: Observations, final: bool,
                      settings: FitSettings, intrinsics, prior: PosePrior | None, say) -> SolveResult:
    """Stages 1 and 2 (see the module): the board poses alone, then ``hyperbola:1`` mirrors, rig and boards;
    converged to the end when it is the ``final`` model, else only as far as a start needs."""
    opt = settings.options
    centre = obs.board_points.mean(0)
    stage_opt = replace(opt, outlier_rounds=0, max_iter=8)
    say("stage 1: board poses at the design")
    lay = Layout.build(state, obs.n_frames, surfaces=False, rig=False, board_centre=centre)
    r = solve(state, Tb, obs, lay, stage_opt, log=say)
    out.stages.append(StageRecord.of("boards", r))
    say("stage 2: hyperbola:1 mirrors, rig and boards")
    lay = Layout.build(state, obs.n_frames, intrinsics=intrinsics, board_centre=centre)
    # as a start for a richer model the symmetric fit need not be converged to the last digit: its
    # (a, b, camera distance) valley is long and flat and costs hundreds of iterations to crawl along
    r = solve(r.state, r.T_ref_board, obs, lay, replace(opt, reg_weight=0.0) if final else
              replace(opt, reg_weight=0.0, outlier_rounds=0, max_iter=40), log=say, prior=prior)
    out.stages.append(StageRecord.of("hyperbola:1", r))
    return r


def _richer_start(r: SolveResult, spec: ModelSpec) -> RigState:
    """The start of model ``spec`` from the fitted ``hyperbola:1`` ``r``: a zero spline deviation on the fitted
    surfaces (its grid on the radii the corners use), or the model fitted to them."""
    fitted = {m: s for m, s in enumerate(r.state.surfaces)}
    hyp = {m: (s.a[0], s.b[0], s.r0) for m, s in fitted.items()}
    if spec.kind == "spline":
        st = model_state(r.state, spec, bases=fitted)
        return replace(st, surfaces=tuple(_spline_on_band(s, r, m) for m, s in enumerate(st.surfaces)))
    return model_state(r.state, spec, refs=fitted, hyperbolas=hyp)


def calibrate_observations(state0: RigState, obs: Observations, pattern: tuple[int, int], model: str | ModelSpec, *,
                           hyperbolas: dict[int, tuple[float, float, float]] | None = None,
                           intrinsics: dict[int, tuple[str, ...]] | None = None,
                           settings: FitSettings = FitSettings(), T_ref_board0: np.ndarray | None = None,
                           log: Callable[[str], None] | None = None) -> CalibrationResult:
    """Calibrate ``model`` from detected corners; ``state0`` holds the design (start) surfaces and poses.

    ``hyperbolas``: per mirror ``(a, b, r0)`` of the design's main part (exact hyperbola start).
    ``intrinsics``: per camera index, the intrinsic names to estimate (default: none, fixed).
    ``settings``: the solver options, smoothness weight, pose prior (held near ``state0``'s poses) and the
    fewest board poses (:class:`FitSettings`).  ``T_ref_board0``: start board poses (default: initialised
    from the corners).  Never raises on a calibration that fails: the result says why.
    """
    t0 = time.perf_counter()
    spec = parse_model(model) if isinstance(model, str) else model
    say = log or (lambda m: None)
    min_frames = settings.min_frames
    _check_corners(obs, min_frames)
    out = CalibrationResult(spec.name, None)
    # coarse to fine: every model starts from a fitted rotationally symmetric hyperbola (hyperbola:1),
    # which has few parameters, converges from the CAD start and leaves fewer local minima to the
    # richer model that follows
    base_spec = parse_model("hyperbola:1")
    state = model_state(state0, base_spec, hyperbolas=hyperbolas)
    if T_ref_board0 is None:
        Tb, obs, failed = init_board_poses(state, obs, pattern)
    else:
        Tb, failed = np.array(T_ref_board0, float), {}
    out.failed_frames = {obs.frame_labels[f]: why for f, why in failed.items()}
    out.obs_all = obs
    for f, why in failed.items():
        say(f"board pose {obs.frame_labels[f]}: not initialised ({why})")
    if len(set(obs.frame.tolist())) < min_frames:
        out.reason = f"only {len(set(obs.frame.tolist()))} board poses could be initialised (need {min_frames})"
        out.seconds = time.perf_counter() - t0
        return out
    ps = settings.prior_sigma
    prior = PosePrior(state0.T_ref_mirror, state0.T_ref_cam, float(ps[0]), float(ps[1])) if ps is not None else None
    final_base = spec == base_spec
    r = _symmetric_stages(out, state, Tb, obs, final_base, settings, intrinsics, prior, say)
    if not final_base:
        st = _richer_start(r, spec)
        say(f"stage 3: {spec.name} from the fitted {base_spec.name}")
        opt = replace(settings.options, reg_weight=settings.reg_weight if spec.kind == "spline" else 0.0)
        r, stages = solve_model(st, r.T_ref_board, obs, opt, spec.name, log=say, prior=prior, intrinsics=intrinsics,
                                board_centre=obs.board_points.mean(0))
        out.stages += stages
    out.result = r
    out.converged = bool(r.converged)
    out.reason = r.reason
    out.seconds = time.perf_counter() - t0
    return out


def fit_boards_to_rig(state: RigState, obs: Observations, pattern: tuple[int, int]):
    """Board poses of ``obs`` (detection numbering) estimated with the rig ``state`` held fixed (every
    camera): how a calibration is judged on boards it was not fitted to (``mirrorlab score``'s test
    boards, the held-out folds of :mod:`.select`).

    Returns ``(result, obs, failed, rms_all_px, errors_all_px)``: the solve (``result.rms_px``: over the
    corners kept after outlier rejection), the observations renumbered as the boards were initialised,
    the frames that could not be initialised, and the RMS and per-corner errors over every corner of
    the initialised boards."""
    from .problem import evaluate
    from .solver import per_point_errors

    Tb, obs, failed = init_board_poses(state, obs, pattern)
    lay = Layout.build(state, obs.n_frames, surfaces=False, rig=False, board_centre=obs.board_points.mean(0))
    r = solve(state, Tb, obs, lay, SolveOptions(), log=None)
    ev_all = evaluate(r.state, r.T_ref_board, obs, None)
    e_all = per_point_errors(ev_all.residual)[ev_all.valid]
    rms_all = float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else None
    return r, obs, failed, rms_all, e_all
