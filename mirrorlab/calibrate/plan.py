"""The calibration planner: what a protocol can give, predicted without rendering (``mirrorlab plan SCENE``).

For a scene's rig as built (assembly errors; the design surfaces in the calibration model, so the
prediction is the information limit of the protocol, model error aside), board poses are drawn as
``mirrorlab render dataset`` draws them (the scene's placement, its seeds) and kept when every
corner is seen by every camera by the exact non-central projection (occlusion by rig parts is not
tested: the render does that).  The Jacobian of the calibration at the truth, with the detector
noise of each board's protocol band (``detector_noise_px`` of a ``[[world.placements.NAME.bands]]``
entry, measured on full-resolution renders, so used at scale 1 only) or else the scene's
(``[calibration] detector_noise_px``), gives the parameter covariance
(:mod:`.uncertainty`); test boards drawn with the next seed give the predicted test reprojection
and triangulation, as ``mirrorlab score`` measures them.  Seconds, not hours.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from ..errors import InputError
from ..serialize import write_json_atomic
from .models import parse_model
from .problem import Layout, PosePrior, RigState
from .run import DEFAULT_REG, model_state
from .synthetic import board_grid, synthetic_observations, whole_boards
from . import uncertainty as U
from .uncertainty import SurfacePrediction, headline_part

__all__ = ["PlanSettings", "PlanHeadline", "PlanResult", "plan_calibration", "draw_boards", "band_noise", "PLAN_SCHEMA"]

PLAN_SCHEMA = "mirrorlab.plan/1"


@dataclass(frozen=True)
class PlanSettings:
    """The protocol a plan predicts: ``boards`` training board poses (default: the scene's ``pairs``) of its
    placement (``placement``: a named one, default the scene's; ``placement_overrides``: fields of
    :class:`~mirrorlab.scene.world.BoardPlacement` replaced) drawn with ``seed`` (default: the scene's), calibrated
    as ``model`` (default: the scene's ``stereo.calibration_model``) at resolution ``scale``, scored on
    ``test_boards`` (default: as many) drawn with ``test_seed`` (default ``seed + 1``; the seed a rendered test set
    was drawn with, to predict its score).

    ``noise_px``: the corner noise per coordinate of every board (default: each protocol band's measured
    ``detector_noise_px`` at scale 1, else the scene's ``[calibration] detector_noise_px``).  ``prior``: how the
    pose prior is weighted against the corners: ``"tolerance"`` as ``mirrorlab calibrate`` weights it by default
    (prior residuals in units of the assembly tolerance beside pixel residuals in px: as if the corners had 1 px
    of noise), ``"bayes"`` as ``calibrate --prior-weighting noise`` (both terms in units of their own sigma:
    :func:`.dataset.rig_pose_prior_sigma` with the detector noise), ``"none"`` without."""

    placement: str | None = None
    boards: int | None = None
    test_boards: int | None = None
    model: str | None = None
    seed: int | None = None
    test_seed: int | None = None
    noise_px: float | None = None
    placement_overrides: Mapping[str, Any] | None = None
    scale: float = 1.0
    prior: str = "tolerance"


@dataclass(frozen=True)
class PlanHeadline:
    """A plan's headline: the predicted test reprojection RMS (px), triangulation RMS (mm; None when no test
    corner is seen by two cameras) and per mirror its surface figures (the ``total`` part where there is a pose
    prior, else the ``noise`` part).  :meth:`to_dict` is the plan's ``headline`` (``NAME.height_rms_predicted_um``
    etc.)."""

    test_reprojection_rms_predicted_px: float
    triangulation_rms_predicted_mm: float | None
    mirrors: Mapping[str, SurfacePrediction]

    @classmethod
    def of(cls, prediction: Mapping[str, Any]) -> "PlanHeadline":
        p = prediction
        part = headline_part(p["test_reprojection"])
        return cls(p["test_reprojection"][part]["rms_px"], p.get("triangulation", {}).get(part, {}).get("rms_mm"),
                   {n: SurfacePrediction.of(e[part]) for n, e in p["mirrors"].items()})

    def to_dict(self) -> dict[str, Any]:
        out = {"test_reprojection_rms_predicted_px": self.test_reprojection_rms_predicted_px,
               "triangulation_rms_predicted_mm": self.triangulation_rms_predicted_mm}
        for n, e in self.mirrors.items():
            out[f"{n}.height_rms_predicted_um"] = e.height_rms_um
            out[f"{n}.piston_predicted_um"] = e.piston_sigma_um
            out[f"{n}.shape_rms_predicted_um"] = e.shape_rms_um
            out[f"{n}.normal_rms_predicted_mrad"] = e.normal_rms_mrad
        return out


@dataclass(frozen=True)
class PlanResult:
    """A planner's prediction (``to_dict`` is its JSON)."""

    scene: str
    placement: str
    model: str
    boards: int
    test_boards: int
    detector_noise_px: float
    prediction: Mapping[str, Any] = field(repr=False)
    seconds: float = 0.0
    inputs: Mapping[str, Any] = field(repr=False, default_factory=dict)

    def headline(self) -> PlanHeadline:
        return PlanHeadline.of(self.prediction)

    def to_dict(self) -> dict[str, Any]:
        return {"schema": PLAN_SCHEMA, "scene": self.scene, "placement": self.placement, "model": self.model,
                "boards": self.boards, "test_boards": self.test_boards, "detector_noise_px": self.detector_noise_px,
                "headline": self.headline().to_dict(), "prediction": self.prediction, "seconds": self.seconds,
                "inputs": self.inputs}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PlanResult":
        """A plan's JSON (:meth:`to_dict`; its ``headline`` follows from the prediction)."""
        return cls(str(d["scene"]), str(d["placement"]), str(d["model"]), int(d["boards"]), int(d["test_boards"]),
                   float(d["detector_noise_px"]), dict(d["prediction"]), float(d.get("seconds", 0.0)),
                   dict(d.get("inputs", {})))

    def save(self, path: str | Path) -> Path:
        """Write the plan's JSON (:meth:`to_dict`) to ``path`` (``mirrorlab plan --json``)."""
        return write_json_atomic(path, self.to_dict())

    def plot(self, path: str | Path) -> Path:
        """The predicted uncertainty plot (PNG) to ``path`` (``mirrorlab plan --plot``)."""
        from .plots import uncertainty_plot

        return uncertainty_plot(self.prediction, path, f"plan: {self.scene}, {self.placement}, {self.boards} boards, {self.model}")

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab plan`` prints."""
        h = self.headline()
        tri = h.triangulation_rms_predicted_mm
        ms = "; ".join(f"{n}: height {e.height_rms_um:.1f} um (piston {e.piston_sigma_um:.1f}, "
                       f"shape {e.shape_rms_um:.2f}), normals {e.normal_rms_mrad:.3f} mrad" for n, e in h.mirrors.items())
        return [f"{self.model}, {self.boards} boards ({self.placement}): test reprojection "
                f"{h.test_reprojection_rms_predicted_px:.3f} px; triangulation {'n/a' if tri is None else f'{tri:.2f} mm'}; "
                f"{ms} (predicted, {self.seconds:.0f} s)"]


def _min_square_px(px: np.ndarray, cols: int, rows: int) -> float:
    g = px.reshape(rows, cols, 2)
    d = [np.linalg.norm(np.diff(g, axis=a), axis=-1).min() for a in (0, 1) if g.shape[a] > 1]
    return float(min(d)) if d else float("nan")


def band_noise(placement, n: int, default_px: float) -> np.ndarray | None:
    """``(n,)`` corner noise per frame ``0..n-1`` from its band's ``detector_noise_px`` (``default_px`` for
    a band without one), or None when no band of ``placement`` gives one."""
    if not placement.bands or all(b.detector_noise_px is None for b in placement.bands):
        return None
    return np.array([placement.bands[placement.band_index(k)].detector_noise_px or default_px for k in range(n)], float)


def draw_boards(sc, rr, truth: RigState, n: int, seed: int, *, max_tries: int | None = None) -> tuple[np.ndarray, dict[str, int]]:
    """``(n, 4, 4)`` ``T_ref_board`` drawn with the scene's placement and ``seed`` (frame ``k`` from the
    seed sequence the renderer uses), each seen whole by every camera with squares of at least the
    placement's ``min_square_px``; and the reasons of the rejected draws."""
    from ..frames import invert_T

    spec, room = sc.world.board, sc.world.room
    board = board_grid(spec.cols, spec.rows, spec.square_mm)
    T_ref_world = invert_T(rr.mirrors[truth.mirror_names[0]].T_world_mirror)
    tries = max_tries or sc.world.placement.max_tries
    out, why = [], {}
    for k in range(n):
        pl = sc.world.placement.for_frame(k)
        rng = pl.rng(seed, k)
        for _attempt in range(tries):
            T = pl.draw(spec, rng, rr.T_world_rig)
            outline = spec.outline_board() @ T[:3, :3].T + T[:3, 3]
            if not np.all(room.contains(outline, 5.0)):
                why["board outside the room"] = why.get("board outside the room", 0) + 1
                continue
            Tr = T_ref_world @ T
            obs = synthetic_observations(truth, Tr[None], board, margin_px=2.0)
            ok = True
            for c in range(len(truth.camera_names)):
                s = obs.camera == c
                if s.sum() < pl.min_visible_fraction * len(board):
                    why[f"{truth.camera_names[c]}: corners not all seen"] = why.get(f"{truth.camera_names[c]}: corners not all seen", 0) + 1
                    ok = False
                    break
                if s.sum() == len(board):
                    px = np.full((len(board), 2), np.nan)
                    px[obs.corner[s]] = obs.px[s]
                    if not _min_square_px(px, spec.cols, spec.rows) * (1.0 / rr.scale) >= pl.min_square_px:
                        why[f"{truth.camera_names[c]}: squares too small"] = why.get(f"{truth.camera_names[c]}: squares too small", 0) + 1
                        ok = False
                        break
            if ok:
                out.append(Tr)
                break
        else:
            raise InputError(f"board {k}: no pose seen by every camera after {tries} tries "
                             f"({'; '.join(f'{a} ({b}x)' for a, b in why.items())})", field="world.placement", source=sc.source)
    return np.array(out), why


def _planned_scene(scene, settings: PlanSettings):
    """``scene`` (a name, path or Scene) with the settings' placement and its overrides."""
    from ..scene.scene import load_scene

    sc = load_scene(scene).with_placement(settings.placement)
    if settings.placement_overrides:
        try:
            pl = dataclasses.replace(sc.world.placement, **dict(settings.placement_overrides))
        except TypeError as e:
            raise InputError(str(e), field="placement") from e
        sc = dataclasses.replace(sc, world=dataclasses.replace(sc.world, placement=pl))
    return sc


def _model_states(rr, spec) -> tuple[RigState, RigState]:
    """``(calibration model at the as-built rig, nominal start)``: the design surfaces in model ``spec`` (a zero
    spline deviation on the fitted-hyperbola base, or the model fitted to the design) at the as-built poses."""
    from .setup import start_state, state_from_rig

    truth = state_from_rig(rr, nominal=False)
    nominal = start_state(rr.model(nominal=True))
    hyp = {i: h for i, h in enumerate(nominal.hyperbolas)}
    if spec.kind == "spline":
        base = model_state(truth, parse_model("hyperbola:1"), hyperbolas=hyp)
        return model_state(base, spec, bases={m: s for m, s in enumerate(base.surfaces)}), nominal
    return model_state(truth, spec, hyperbolas=hyp, refs={m: s for m, s in enumerate(truth.surfaces)}), nominal


class _Noise(NamedTuple):
    """The corner noise of a plan: ``sigma`` (px, the given or the scene's), per board of the training and test
    sets from the protocol bands (``per_band``; None without), each band's figure."""

    sigma: float
    per_band: bool
    train: np.ndarray | None
    test: np.ndarray | None
    bands_px: list[float]

    def line(self) -> str:
        return ("detector noise per band " + " / ".join(f"{v:.3f}" for v in self.bands_px) + " px" if self.per_band
                else f"detector noise {self.sigma:.3f} px")


def _noise(sc, settings: PlanSettings, n_train: int, n_test: int) -> _Noise:
    # a noise per board from its band's measured figure (without noise_px; the bands' figures are measured
    # on the scene's full-resolution renders); the solve weights all alike
    sigma = float(settings.noise_px if settings.noise_px is not None else sc.calibration.detector_noise_px)
    pl = sc.world.placement
    f_train, f_test = band_noise(pl, n_train, sigma), band_noise(pl, n_test, sigma)
    per_band = settings.noise_px is None and f_train is not None and settings.scale == 1.0
    return _Noise(sigma, per_band, f_train, f_test, [float(b.detector_noise_px or sigma) for b in pl.bands])


def _pose_prior(sc, nominal: RigState, prior: str, sigma: float) -> tuple[PosePrior | None, float]:
    """``(prior or None, the pixel noise it is weighted against)`` (calibrate's rule; see :class:`PlanSettings`)."""
    from .dataset import rig_pose_prior_sigma

    if prior not in ("tolerance", "bayes", "none"):
        raise InputError(f"unknown prior weighting {prior!r} (tolerance, bayes, none)", field="--prior")
    k = sigma if prior == "bayes" else 1.0       # the pixel noise the prior is weighted against (calibrate's rule)
    pp = (PosePrior(nominal.T_ref_mirror, nominal.T_ref_cam, *rig_pose_prior_sigma(sc.assembly.tolerance, k))
          if prior != "none" else None)
    return pp, k


class _Prediction(NamedTuple):
    """What a plan predicts for its test boards: the uncertainty summary over the test corners' radii, the test
    reprojection and, where both cameras see test corners, their triangulation and horizontal range (mm)."""

    summary: U.UncertaintySummary
    test_reprojection: U.ReprojectionUncertainty
    triangulation: U.TriangulationUncertainty | None
    test_range_mm: list[float] | None

    def to_dict(self) -> dict[str, Any]:
        pred = self.summary.to_dict()
        pred["test_reprojection"] = self.test_reprojection.to_dict()
        if self.triangulation is not None:
            pred["triangulation"] = {**self.triangulation.to_dict(), "test_range_mm": self.test_range_mm}
        return pred


def _predict(st: RigState, cov, Tt: np.ndarray, obs_t, board: np.ndarray, s_test: float) -> _Prediction:
    """The prediction for the test boards ``Tt`` at corner noise ``s_test`` (px)."""
    # the score's radii: those of the test corners' reflection points
    bands = U.used_bands(st, Tt, obs_t)
    summary = U.describe(st, cov, bands, obs_t, sigma_px=s_test)
    reproj = U.reprojection_uncertainty(st, cov, Tt, obs_t, board.mean(0), sigma_px=s_test)
    X = np.einsum("fij,kj->fki", Tt[:, :3, :3], board) + Tt[:, None, :3, 3]
    key = obs_t.frame * len(board) + obs_t.corner
    both = np.intersect1d(key[obs_t.camera == 0], key[obs_t.camera == 1]) if len(st.camera_names) > 1 else np.zeros(0, int)
    if not both.size:
        return _Prediction(summary, reproj, None, None)
    tri = U.triangulation_uncertainty(st, cov, X.reshape(-1, 3)[both], sigma_px=s_test)
    d = np.linalg.norm((X.reshape(-1, 3)[both] - U.rig_centre_axis(st)[0])[:, :2], axis=1)
    return _Prediction(summary, reproj, tri, [float(d.min()), float(d.max())])


def plan_calibration(scene, settings: PlanSettings = PlanSettings(), *,
                     echo: Callable[[str], None] | None = None) -> PlanResult:
    """Predict what a calibration of ``scene`` (a scene name, file or :class:`~mirrorlab.scene.scene.Scene`) with
    the protocol ``settings`` (:class:`PlanSettings`) gives, as ``mirrorlab score`` would measure it on its test
    boards."""
    from ..scene.realise import realise
    from .dataset import rig_pose_prior_sigma

    t0 = time.perf_counter()
    say = echo or (lambda m: None)
    sc = _planned_scene(scene, settings)
    spec = parse_model(settings.model or sc.stereo.calibration_model)
    n_train = int(settings.boards or sc.pairs)
    n_test = int(settings.test_boards or n_train)
    seed = sc.seed if settings.seed is None else int(settings.seed)
    test_seed = seed + 1 if settings.test_seed is None else int(settings.test_seed)
    noise = _noise(sc, settings, n_train, n_test)
    sigma = noise.sigma
    rr = realise(sc, scale=settings.scale, deform=False)   # the as-built rig; design surfaces (the model's information limit)
    st, nominal = _model_states(rr, spec)
    bspec = sc.world.board
    board = board_grid(bspec.cols, bspec.rows, bspec.square_mm)
    say(f"plan: {sc.name}, placement {sc.world.placement_name or '(inline)'}, {n_train} + {n_test} boards, model {spec.name}, "
        f"{noise.line()}")
    Tb, why_train = draw_boards(sc, rr, st, n_train, seed)
    Tt, why_test = draw_boards(sc, rr, st, n_test, test_seed)
    obs = whole_boards(synthetic_observations(st, Tb, board), len(board), len(st.camera_names))
    obs_t = whole_boards(synthetic_observations(st, Tt, board), len(board), len(st.camera_names))
    lay = Layout.build(st, obs.n_frames, board_centre=board.mean(0))
    ps = rig_pose_prior_sigma(sc.assembly.tolerance)
    pp, k = _pose_prior(sc, nominal, settings.prior, sigma)
    reg = DEFAULT_REG if spec.kind == "spline" else 0.0
    cov = U.parameter_covariance(st, Tb, obs, lay, reg, pp, sigma_px=sigma, prior_spread=k,
                                 obs_sigma_px=noise.train[obs.frame] if noise.per_band else None)
    s_test = float(np.sqrt(np.mean(noise.test[obs_t.frame] ** 2))) if noise.per_band else sigma
    pred = _predict(st, cov, Tt, obs_t, board, s_test).to_dict()
    pred["detector_noise"] = ({"per_band": True, "train_rms_px": cov.sigma_px, "test_rms_px": s_test,
                               "bands_px": noise.bands_px}
                              if noise.per_band else {"per_band": False, "px": sigma})
    pred["n_train_corners"] = int(obs.n)
    pred["n_test_corners"] = int(obs_t.n)
    res = PlanResult(sc.name, sc.world.placement_name or "(inline)", spec.name, n_train, n_test, sigma, pred,
                     time.perf_counter() - t0,
                     {"placement": dataclasses.asdict(sc.world.placement), "seed": seed, "test_seed": test_seed,
                      "scale": settings.scale, "board": {"cols": bspec.cols, "rows": bspec.rows, "square_mm": bspec.square_mm},
                      "rejected_draws": {"train": why_train, "test": why_test}, "reg_weight": reg,
                      "prior_sigma": {"rad": ps[0], "mm": ps[1]}, "prior_weighting": settings.prior,
                      "surfaces": "design surfaces in the model (no model error)"})
    for key, v in res.headline().to_dict().items():
        say(f"  {key}: {v:.4g}" if v is not None else f"  {key}: -")
    say(f"plan: {res.seconds:.1f} s")
    return res
