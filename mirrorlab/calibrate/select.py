"""Choosing the calibration model: held-out error by cross-validation, then the uncertainty (``--model auto``).

For each candidate model the boards are split into ``folds`` folds (frame ``f`` in fold ``f % folds``);
the model is calibrated on the other folds and judged on each held-out fold as ``mirrorlab score``
judges test boards: their poses fitted with the calibrated rig held, RMS over *every* corner (a model
that extrapolates badly where its training boards did not reach is not excused by outlier rejection).
Then every candidate is calibrated on all boards.

Rule: the candidates whose held-out RMS is within one standard error of the best one's (paired over
the folds: the folds share their boards) are statistically tied; among them the one with the lowest
predicted reprojection uncertainty (:func:`.uncertainty.reprojection_uncertainty` of its full fit at
the training boards: fewer or better-observed parameters) wins.  A candidate that fails or does not
converge on any fold is not chosen, and the reason is kept.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from .models import parse_model
from .problem import Observations, RigState
from .run import CalibrationResult, FitSettings, calibrate_observations, fit_boards_to_rig

__all__ = ["DEFAULT_CANDIDATES", "CandidateScore", "ModelChoice", "choose_model", "frames_subset", "parse_candidates"]

#: ``--model auto`` without ``--candidates``: from the symmetric hyperbola to the finest spline
DEFAULT_CANDIDATES = ("hyperbola:1", "hyperbola:4", "polyfourier:6,4", "spline:8,32", "spline:8,64")


def parse_candidates(text: str | None) -> tuple[str, ...]:
    """Candidate model names from a space-separated list (None or empty: :data:`DEFAULT_CANDIDATES`)."""
    names = tuple(text.split()) if text else DEFAULT_CANDIDATES
    for n in names:
        parse_model(n)       # raises InputError naming the bad one
    if len(set(names)) < 2:
        raise InputError(f"need at least two different candidate models, got {' '.join(names)!r}", field="--candidates")
    return names


def frames_subset(obs: Observations, frames: np.ndarray) -> Observations:
    """The observations of board poses ``frames`` (indices), renumbered ``0..len(frames)-1``."""
    frames = np.asarray(frames, int)
    new = np.full(obs.n_frames, -1, int)
    new[frames] = np.arange(len(frames))
    keep = new[obs.frame] >= 0
    o = obs.subset(keep)
    return Observations(new[o.frame], o.camera, o.corner, o.px, o.board_points,
                        tuple(obs.frame_labels[f] for f in frames))


@dataclass(frozen=True)
class CandidateScore:
    """One candidate's cross-validation (per fold: held-out RMS over every corner, px) and full fit.
    ``converged``: the fit on all boards converged and every fold gave a held-out figure (it may be
    chosen); ``reason``: why not, and folds whose fit stopped unconverged (their figure is kept)."""

    model: str
    fold_rms_px: tuple[float | None, ...]
    heldout_rms_px: float | None            # RMS over the folds' corners together
    train_rms_px: float | None              # full fit, kept corners
    predicted_px: float | None              # full fit's predicted reprojection uncertainty (total)
    n_params: int | None
    converged: bool
    reason: str = ""
    seconds: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "fold_rms_px": list(self.fold_rms_px), "heldout_rms_px": self.heldout_rms_px,
                "train_rms_px": self.train_rms_px, "predicted_px": self.predicted_px, "n_params": self.n_params,
                "converged": self.converged, "reason": self.reason, "seconds": self.seconds}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CandidateScore":
        return cls(str(d["model"]), tuple(d["fold_rms_px"]), d.get("heldout_rms_px"), d.get("train_rms_px"),
                   d.get("predicted_px"), d.get("n_params"), bool(d["converged"]), str(d.get("reason", "")),
                   float(d.get("seconds", 0.0)))


@dataclass(frozen=True)
class ModelChoice:
    """The outcome of :func:`choose_model` (``chosen`` None: no candidate could be used; ``why`` says so)."""

    chosen: str | None
    why: str
    folds: int
    candidates: tuple[CandidateScore, ...]
    tied: tuple[str, ...] = ()
    rule: str = ("held-out RMS over every corner (k-fold by frame); candidates within one paired standard error of the best "
                 "are tied; among them the lowest predicted reprojection uncertainty wins")

    def to_dict(self) -> dict[str, Any]:
        return {"chosen": self.chosen, "why": self.why, "folds": self.folds, "rule": self.rule, "tied": list(self.tied),
                "candidates": [c.to_dict() for c in self.candidates]}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ModelChoice":
        return cls(d.get("chosen"), str(d["why"]), int(d["folds"]), tuple(CandidateScore.from_dict(c) for c in d["candidates"]),
                   tuple(d.get("tied", ())), str(d.get("rule", cls.rule)))


def _predicted_px(res: CalibrationResult, state0: RigState, reg_weight: float, prior_sigma,
                  prior_spread: float) -> float | None:
    from .problem import PosePrior
    from .uncertainty import parameter_covariance, reprojection_uncertainty

    r = res.result
    prior = (None if prior_sigma is None else
             PosePrior(state0.T_ref_mirror, state0.T_ref_cam, float(prior_sigma[0]), float(prior_sigma[1])))
    try:
        cov = parameter_covariance(r.state, r.T_ref_board, r.obs, r.layout, reg_weight, prior, prior_spread=prior_spread)
    except (np.linalg.LinAlgError, ValueError):
        return None
    rp = reprojection_uncertainty(r.state, cov, r.T_ref_board, r.obs, r.obs.board_points.mean(0))
    return rp.rms_px.get("total", rp.rms_px.get("noise"))


def _joined(why: str, more: str) -> str:
    """``why`` with ``more`` added (``; `` between)."""
    return f"{why}; {more}" if why else more


def choose_model(state0: RigState, obs: Observations, pattern: tuple[int, int], candidates=DEFAULT_CANDIDATES, *,
                 folds: int = 3, hyperbolas: dict[int, tuple[float, float, float]] | None = None,
                 settings: FitSettings = FitSettings(), prior_spread: float = 1.0,
                 echo: Callable[[str], None] | None = None) -> tuple[ModelChoice, dict[str, CalibrationResult]]:
    """Cross-validate ``candidates`` (model names) on ``obs`` and pick one (see the module's rule).

    Returns the choice and every candidate's calibration on all boards (by model name), so the chosen
    one need not be solved again.  ``settings``: how each candidate is fitted (:class:`.run.FitSettings`, its
    pose prior among them); ``prior_spread``: the as-built spread of the rig about that prior in its units
    (uncertainty)."""
    say = echo or (lambda m: None)
    frames = np.unique(obs.frame)
    if folds < 2:
        raise InputError(f"need at least 2 folds, got {folds}", field="--folds")
    if len(frames) < 2 * folds:
        raise InputError(f"{len(frames)} board poses are too few for {folds}-fold cross-validation "
                         f"(need {2 * folds})", field="--folds")
    fold_of = {int(f): i % folds for i, f in enumerate(frames)}
    scores, full = [], {}
    for name in candidates:
        spec = parse_model(name)
        t0 = time.perf_counter()
        reg = settings.reg_weight if spec.kind == "spline" else 0.0
        fold_rms: list[float | None] = []
        sq, cnt, ok, why = 0.0, 0, True, ""
        for k in range(folds):
            test_f = np.array([f for f in frames if fold_of[int(f)] == k])
            train_f = np.array([f for f in frames if fold_of[int(f)] != k])
            res = calibrate_observations(state0, frames_subset(obs, train_f), pattern, spec, hyperbolas=hyperbolas,
                                         settings=settings)
            if res.result is None or not np.isfinite(res.result.rms_px):
                fold_rms.append(None)
                ok, why = False, _joined(why, f"fold {k + 1}: {res.reason or 'no result'}")
                continue
            if not res.converged:      # its held-out error is still what that fit gives: kept, and noted
                why = _joined(why, f"fold {k + 1} not converged ({res.reason})")
            _r, _o, _failed, rms_all, e_all = fit_boards_to_rig(res.result.state, frames_subset(obs, test_f), pattern)
            fold_rms.append(rms_all)
            if rms_all is None:        # no held-out corner projects under this fit: a fold without a figure
                ok, why = False, _joined(why, f"fold {k + 1}: no held-out corner projects")
                continue
            if e_all is not None and e_all.size:
                sq += float(np.sum(e_all ** 2))
                cnt += int(e_all.size)
            say(f"  {name}, fold {k + 1}/{folds}: train {res.result.rms_px:.4f} px, held-out {rms_all:.4f} px "
                f"({len(test_f)} boards)")
        res = calibrate_observations(state0, obs, pattern, spec, hyperbolas=hyperbolas, settings=settings)
        full[name] = res
        pred = n_par = train = None
        if res.result is not None and np.isfinite(res.result.rms_px) and res.result.layout is not None:
            train = float(res.result.rms_px)
            n_par = int(res.result.layout.n_shared)
            pred = _predicted_px(res, state0, reg, settings.prior_sigma, prior_spread)
        else:
            ok, why = False, _joined(why, f"all boards: {res.reason or 'no result'}")
        if ok and not res.converged:     # the model that is chosen is the one fitted here: it must converge
            ok, why = False, _joined(why, f"all boards: not converged ({res.reason})")
        c = CandidateScore(name, tuple(fold_rms), float(np.sqrt(sq / cnt)) if cnt else None, train, pred, n_par, ok, why,
                           time.perf_counter() - t0)
        scores.append(c)
        say(f"{name}: held-out {c.heldout_rms_px if c.heldout_rms_px is None else round(c.heldout_rms_px, 4)} px over "
            f"{folds} folds, train {train if train is None else round(train, 4)} px, predicted "
            f"{pred if pred is None else round(pred, 4)} px{'' if ok else f'; not eligible: {why}'} [{c.seconds:.0f} s]")
    return _decide(tuple(scores), folds), full


def _decide(scores: tuple[CandidateScore, ...], folds: int) -> ModelChoice:
    usable = [c for c in scores if c.converged and c.heldout_rms_px is not None and all(v is not None for v in c.fold_rms_px)]
    if not usable:
        return ModelChoice(None, "no candidate converged on every fold: " +
                           "; ".join(f"{c.model}: {c.reason}" for c in scores), folds, scores)
    best = min(usable, key=lambda c: c.heldout_rms_px)
    tied = []
    for c in usable:
        d = np.array(c.fold_rms_px, float) - np.array(best.fold_rms_px, float)
        se = float(np.std(d, ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
        if c is best or float(np.mean(d)) <= se:
            tied.append(c)
    win = min(tied, key=lambda c: (np.inf if c.predicted_px is None else c.predicted_px, c.n_params or 0))
    others = [c for c in usable if c not in tied]
    why = f"{win.model}: held-out {win.heldout_rms_px:.4f} px"
    if win is best:
        why += " (the lowest)"
    else:
        why += f", within one paired standard error of the lowest ({best.model}, {best.heldout_rms_px:.4f} px)"
    if len(tied) > 1:
        why += ("; of the tied " + ", ".join(c.model for c in tied) + " it has the lowest predicted reprojection "
                f"uncertainty ({win.predicted_px:.4f} px against "
                + ", ".join(f"{c.predicted_px:.4f}" if c.predicted_px is not None else "n/a" for c in tied if c is not win) + ")")
    if others:
        why += "; worse on held-out boards: " + ", ".join(f"{c.model} {c.heldout_rms_px:.4f} px" for c in others)
    bad = [c for c in scores if c not in usable]
    if bad:
        why += "; not eligible: " + "; ".join(f"{c.model} ({c.reason})" for c in bad)
    return ModelChoice(win.model, why, folds, scores, tuple(c.model for c in tied))
