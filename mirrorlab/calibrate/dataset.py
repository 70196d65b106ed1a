"""Calibrate a rendered rig dataset (``mirrorlab calibrate TRAIN_DIR --model M --out CALIB.json``).

Reads the dataset's manifest and scene (never its ground truth), detects the board in every
image (:func:`mirrorlab.detect.detect_board`; cached beside ``CALIB.json`` by image checksum),
starts from the CAD design and the nominal rig, and runs :func:`.run.calibrate_observations`.
``CALIB.json`` holds everything needed to redo the solve (the observations, the start state,
options) and what came out.
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, NamedTuple

import numpy as np

from ..dataset import Dataset
from ..errors import InputError
from ..provenance import redo_command
from ..serialize import write_json_atomic as write_json
from .calibration import CALIB_SCHEMA, Calibration, covariance_path
from .models import ModelSpec, parse_model
from .problem import Observations, RigState
from .run import DEFAULT_REG, FitSettings, calibrate_observations
from .setup import start_state
from .solver import SolveOptions, per_point_errors
from .synthetic import board_grid

if TYPE_CHECKING:
    from .uncertainty import UncertaintySummary

__all__ = ["load_dataset", "detect_dataset", "calibrate_dataset", "CalibrateSettings", "PriorWeighting", "nominal_state",
           "rig_pose_prior_sigma", "calibration_dict", "PRIOR_WEIGHTINGS"]


def load_dataset(path: str | Path, max_frames: int | None = None) -> Dataset:
    """The rig dataset in ``path`` (its first ``max_frames`` frames); refuses a pinhole dataset, an experiment's
    dataset (windows, not board images) or one without frames."""
    from ..dataset import open as open_dataset

    return open_dataset(path, kind="rig").require_board_frames().head(max_frames).require_frames()


def _detect_one(args):
    path, pattern = args
    from ..detect.chessboard import detect_board
    from ..io.images import read_png

    try:
        img = read_png(path)
    except Exception as e:  # noqa: BLE001 - an unreadable image is a reject with a reason
        return {"found": False, "reason": f"unreadable image ({e})", "method": "none", "seconds": 0.0, "corners_px": None}
    return detect_board(img, pattern).to_dict()


def detect_dataset(ds: Dataset, cache: Path | None, workers: int = 2,
                   echo: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Per view: frame, camera, image, detection (found, method, reason, corners_px) -- the records of
    the detection cache (keyed by image checksum)."""
    d = ds.folder
    pattern = tuple(ds.manifest.board.pattern)
    old = {}
    if cache is not None and cache.exists():
        try:
            old = {(v["image"], v.get("sha256")): v for v in json.loads(cache.read_text())["views"]}
        except (ValueError, KeyError):
            old = {}
    views, todo = [], []
    for fr, v in ds.views():
        key = (v.image, v.sha256.get("image"))
        rec = {"frame": fr.index, "camera": v.camera, "image": v.image, "sha256": key[1]}
        if key in old and old[key].get("pattern") == list(pattern):
            rec["detection"] = old[key]["detection"]
        else:
            todo.append((len(views), str(d / v.image)))
        rec["pattern"] = list(pattern)
        views.append(rec)
    t0 = time.perf_counter()
    if todo:
        from tqdm import tqdm

        args = [(p, pattern) for _, p in todo]
        if workers > 1 and len(todo) > 1:
            with ProcessPoolExecutor(workers) as ex:
                results = list(tqdm(ex.map(_detect_one, args), total=len(args), desc="detect", unit="img", disable=echo is None))
        else:
            results = [_detect_one(a) for a in tqdm(args, desc="detect", unit="img", disable=echo is None)]
        for (i, _), r in zip(todo, results):
            views[i]["detection"] = r
        if cache is not None:
            cache.parent.mkdir(parents=True, exist_ok=True)
            write_json(cache, {"views": views})
    if echo:
        n_found = sum(1 for v in views if v["detection"]["found"])
        echo(f"detection: {n_found} of {len(views)} images have a board ({len(todo)} detected now in "
             f"{time.perf_counter() - t0:.1f} s, {len(views) - len(todo)} from the cache)")
    return views


def detection_cache(out: Path, ds: Dataset) -> Path:
    """Where detections of a dataset are cached: beside the output, one file per dataset (its config hash)."""
    return Path(out).parent / f".detections-{str(ds.manifest.config_hash or 'unknown')[:16]}.json"


def nominal_state(ds: Dataset) -> tuple[RigState, dict[int, tuple[float, float, float]]]:
    """The CAD start of a dataset's rig (design surfaces, poses without assembly errors, as the manifest
    stores them) in the calibration's frame, and each mirror's design hyperbola ``(a, b, r0)``."""
    st = start_state(ds.nominal_rig())
    return st, {i: h for i, h in enumerate(st.hyperbolas)}


def observations_from_views(views: list[dict[str, Any]], state: RigState, board_points: np.ndarray) -> Observations:
    frames = sorted({v["frame"] for v in views if v["detection"]["found"]})
    fidx = {f: i for i, f in enumerate(frames)}
    F, C, K, P = [], [], [], []
    for v in views:
        det = v["detection"]
        if not det["found"]:
            continue
        if v["camera"] not in state.camera_names:
            raise InputError(f"camera {v['camera']!r} is not in the rig", field="frames.views.camera")
        px = np.asarray(det["corners_px"], float).reshape(-1, 2)
        F.append(np.full(len(px), fidx[v["frame"]]))
        C.append(np.full(len(px), state.camera_names.index(v["camera"])))
        K.append(np.arange(len(px)))
        P.append(px)
    if not P:
        raise InputError("no board was detected in any image of the dataset", field="corners")
    return Observations(np.concatenate(F), np.concatenate(C), np.concatenate(K), np.concatenate(P), board_points,
                        tuple(f"frame{f:04d}" for f in frames))


#: how ``calibrate`` weights the rig pose prior against the corners.  ``tolerance``: its residuals in
#: units of the tolerance beside pixel residuals in px (as if the corners had 1 px of noise).  ``noise``:
#: Bayes-consistent for the scene's detector noise; the planner's information analysis favours it
#: (about 16x weaker at 0.06 px), but on renders it measured worse (results/calibration/uncertainty.md:
#: the residuals of a rendered calibration are several times the detector noise, and their systematic
#: part drags the rig along the weakly observed camera-distance valley), so it is not the default
PRIOR_WEIGHTINGS = {"tolerance": "in tolerance units beside px (as if the corners had 1 px of noise)",
                    "noise": "against the scene's calibration.detector_noise_px (both terms in units of their own sigma)"}


def rig_pose_prior_sigma(tol, detector_noise_px: float | None = None) -> tuple[float, float]:
    """``(rad, mm)`` of the Gaussian prior holding the rig poses to the CAD rig: sqrt(2) times the largest
    rotational and translational assembly tolerance (``tol``: the scene's ``assembly.tolerance``).

    ``detector_noise_px``: the solver's sigmas instead.  Its cost adds the prior's residuals (pose offset
    over sigma) to pixel residuals in px, which weights the prior as if the corners had 1 px of noise.
    Dividing both terms by their own sigma (Bayes) puts the prior's sigma in the solver at
    ``tolerance / detector_noise_px``: about 16x weaker than the tolerance itself at 0.06 px."""
    s = (float(np.sqrt(2.0) * max(tol.mirror_tilt, tol.mirror_clocking, tol.camera_rotation)),
         float(np.sqrt(2.0) * max(tol.mirror_decentre, tol.mirror_axial, tol.camera_offset)))
    if detector_noise_px is None:
        return s
    if not detector_noise_px > 0:
        raise InputError(f"must be > 0, got {detector_noise_px}", field="calibration.detector_noise_px")
    return (s[0] / float(detector_noise_px), s[1] / float(detector_noise_px))


@dataclass(frozen=True)
class CalibrateSettings:
    """How :func:`calibrate_dataset` fits, beyond the model.

    ``candidates``: with model ``"auto"``, the models to choose among (space-separated; None: the default list of
    :mod:`.select`), by ``folds``-fold cross-validation.  ``prior_weighting``: how the rig pose prior is weighted
    against the corners (see :data:`PRIOR_WEIGHTINGS`): ``"tolerance"`` (default), or ``"noise"``, against the
    scene's ``[calibration] detector_noise_px`` (Bayes-consistent for that noise).  ``reg_weight``: the spline
    smoothness weight (1/mm).  ``options``: the solver's.  ``max_rms_px``: the verdict's RMS limit
    (:mod:`.verdict`; None: its MAX_RMS_PX)."""

    candidates: str | None = None
    folds: int = 3
    prior_weighting: str = "tolerance"
    reg_weight: float = DEFAULT_REG
    options: SolveOptions = SolveOptions()
    max_rms_px: float | None = None


class PriorWeighting(NamedTuple):
    """The rig pose prior of a calibration: its ``weighting`` (a key of :data:`PRIOR_WEIGHTINGS`), the assembly
    tolerance's sigma ``(rad, mm)``, the pixel noise (px) it is weighted against and the solver's sigma."""

    weighting: str
    tolerance_sigma: tuple[float, float]
    against_px: float
    solver_sigma: tuple[float, float]

    @classmethod
    def of(cls, scene, weighting: str) -> "PriorWeighting":
        if weighting not in PRIOR_WEIGHTINGS:
            raise InputError(f"unknown prior weighting {weighting!r} ({', '.join(PRIOR_WEIGHTINGS)})", field="--prior-weighting")
        tol = scene.assembly.tolerance
        # the pixel noise the prior is weighted against: 1 px (tolerance) or the scene's detector noise
        noise = float(scene.calibration.detector_noise_px) if weighting == "noise" else 1.0
        return cls(weighting, rig_pose_prior_sigma(tol), noise, rig_pose_prior_sigma(tol, noise))

    def line(self) -> str:
        t = self.tolerance_sigma
        return (f"rig pose prior: the CAD rig, sigma {t[0] * 1e3:.1f} mrad / {t[1]:.2f} mm (assembly tolerance), "
                f"weighted {PRIOR_WEIGHTINGS[self.weighting]}")

    def data_dict(self) -> dict[str, Any]:
        """CALIB.json's ``data.rig_pose_prior_sigma`` and ``data.rig_pose_prior_weighting``."""
        return {"rig_pose_prior_sigma": {"rad": self.tolerance_sigma[0], "mm": self.tolerance_sigma[1]},
                "rig_pose_prior_weighting": {"weighting": self.weighting, "against_px": self.against_px,
                                             "solver_sigma_rad": self.solver_sigma[0],
                                             "solver_sigma_mm": self.solver_sigma[1],
                                             "rule": PRIOR_WEIGHTINGS[self.weighting]}}


def _model_of(model: str, settings: CalibrateSettings) -> tuple[tuple[str, ...] | None, ModelSpec]:
    """``(candidates or None, the model (the first candidate for "auto"))``."""
    if model != "auto":
        return None, parse_model(model)
    from .select import parse_candidates

    cand = parse_candidates(settings.candidates)
    return cand, parse_model(cand[0])


def _start_with_intrinsics(ds: Dataset, intrinsics_dirs, say) -> tuple[RigState, dict, dict[str, Any]]:
    """The CAD start state (:func:`nominal_state`) with each camera found in a pinhole dataset of
    ``intrinsics_dirs`` given its OpenCV-calibrated intrinsics; the mirrors' design hyperbolas; each such camera's
    OpenCV report."""
    st0, hyp = nominal_state(ds)
    pre = {}
    if intrinsics_dirs:
        from .intrinsics import calibrate_pinhole_dataset

        Ks = {}
        for pd in intrinsics_dirs:
            cam, K, rep = calibrate_pinhole_dataset(pd)
            if cam not in st0.camera_names:
                raise InputError(f"pinhole dataset of camera {cam!r}, which is not in the rig", field="camera",
                                 source=str(Path(pd) / "manifest.json"))
            Ks[cam] = K
            pre[cam] = rep
            say(f"intrinsics of {cam} from {pd}: fx {K.fx:.2f} fy {K.fy:.2f} cx {K.cx:.2f} cy {K.cy:.2f} "
                f"(OpenCV rms {rep['rms_px']:.3f} px, {len(rep['images_used'])} images)")
        st0 = st0.with_intrinsics(Ks)
    return st0, hyp, pre


def _fit(st0: RigState, obs: Observations, pattern: tuple[int, int], model: tuple[tuple[str, ...] | None, ModelSpec],
         hyp, settings: CalibrateSettings, prior: PriorWeighting, say):
    """``(model choice or None, calibration result, model)``: ``model``'s calibration, or with candidates the one
    :func:`.select.choose_model` chooses."""
    cand, spec = model
    fit = FitSettings(settings.options, settings.reg_weight, prior.solver_sigma)
    if cand is None:
        return None, calibrate_observations(st0, obs, pattern, spec, hyperbolas=hyp, settings=fit, log=say), spec
    from .run import CalibrationResult
    from .select import choose_model

    say(f"model auto: {settings.folds}-fold cross-validation of {len(cand)} candidates, then each on all boards")
    choice, fits = choose_model(st0, obs, pattern, cand, folds=settings.folds, hyperbolas=hyp, settings=fit,
                                prior_spread=prior.against_px, echo=say)
    say(f"model auto: {choice.why}")
    if choice.chosen is None:
        return choice, CalibrationResult("auto", None, reason=choice.why), spec
    return choice, fits[choice.chosen], parse_model(choice.chosen)


def calibrate_dataset(train_dir: str | Path, model: str, out: str | Path, *,
                      settings: CalibrateSettings = CalibrateSettings(), echo: Callable[[str], None] | None = None,
                      workers: int = 2, max_frames: int | None = None, plot: bool = True,
                      intrinsics_dirs: tuple[str | Path, ...] = ()) -> Calibration:
    """Calibrate ``model`` on a rendered dataset and write ``out`` (CALIB.json); returns the
    :class:`~.calibration.Calibration` (a failed calibration too: ``ok`` False and its ``reason``).

    ``model = "auto"``: the model is chosen among ``settings.candidates`` by cross-validation and the
    uncertainty (:mod:`.select`); CALIB.json's ``model_selection`` keeps every candidate's figures and the
    reason.  ``settings``: the prior weighting, smoothness, solver options and the verdict's RMS limit
    (:class:`CalibrateSettings`).  ``converged`` in CALIB.json is the solver's and the verdict's together
    (``solver_converged``: the solver's alone).

    ``workers``: processes for corner detection; ``max_frames``: only the dataset's first frames;
    ``intrinsics_dirs``: pinhole datasets (``mirrorlab render pinhole CAMERA``); each camera found there gets
    OpenCV-calibrated intrinsics instead of the rig file's (held fixed in the solve); ``plot``: the residual and
    uncertainty plots beside ``out``.
    """
    t0 = time.perf_counter()
    chosen = _model_of(model, settings)
    cand, spec = chosen
    ds = load_dataset(train_dir, max_frames)
    out = Path(out)
    say = echo or (lambda m: None)
    cols, rows = ds.manifest.board.pattern
    board = board_grid(cols, rows, ds.manifest.board.square_mm)
    views = detect_dataset(ds, detection_cache(out, ds), workers, echo)
    t_det = time.perf_counter() - t0
    st0, hyp, pre = _start_with_intrinsics(ds, intrinsics_dirs, say)
    obs = observations_from_views(views, st0, board)
    say(f"{obs.n} corners in {obs.n_frames} board poses; model {'auto (' + ' '.join(cand) + ')' if cand else spec.name}")
    t1 = time.perf_counter()
    prior = PriorWeighting.of(ds.scene(), settings.prior_weighting)
    say(prior.line())
    choice, res, spec = _fit(st0, obs, (cols, rows), chosen, hyp, settings, prior, say)
    t_solve = time.perf_counter() - t1
    doc = calibration_dict(res, st0, obs, views, options=settings.options, reg_weight=settings.reg_weight,
                           data=_data_dict(ds, prior, pre, st0),
                           timing={"detection_s": t_det, "solve_s": t_solve, "total_s": time.perf_counter() - t0},
                           max_rms_px=settings.max_rms_px)
    if choice is not None:
        doc["model_selection"] = choice.to_dict()
    unc = None
    if res.result is not None and res.result.layout is not None:
        unc = _uncertainty(res, st0, spec, settings.reg_weight, prior, out, say)
        doc["uncertainty"] = unc.to_dict()
    doc["redo"] = _redo(ds, out, model, cand, spec, settings, workers=workers, max_frames=max_frames,
                        intrinsics_dirs=intrinsics_dirs)
    cal = Calibration.from_dict(doc).save(out)
    if plot and res.result is not None:
        _plots(res, unc, spec, out)
    return cal


def _data_dict(ds: Dataset, prior: PriorWeighting, pre: dict[str, Any], st0: RigState) -> dict[str, Any]:
    """CALIB.json's ``data``: the dataset, its board and scale, the rig pose prior, where each camera's
    intrinsics came from."""
    cols, rows = ds.manifest.board.pattern
    return {"dataset": str(ds.folder), "scene": ds.scene_name, "pattern": [cols, rows],
            "square_mm": ds.manifest.board.square_mm, "scale": ds.scale, "frames": len(ds.frames), **prior.data_dict(),
            "intrinsics": {c: (pre[c] if c in pre else "rig file") for c in st0.camera_names}}


def _redo(ds: Dataset, out: Path, model: str, cand, spec: ModelSpec, settings: CalibrateSettings, *, workers: int,
          max_frames: int | None, intrinsics_dirs) -> str:
    auto = cand is not None
    return redo_command("calibrate", (ds.folder,), {
        "model": "auto" if auto else spec.name, "candidates": " ".join(cand) if auto else None,
        "prior-weighting": settings.prior_weighting,
        "folds": settings.folds if auto else None, "out": out, "reg": settings.reg_weight, "max-frames": max_frames,
        "workers": workers, "intrinsics": [str(p) for p in intrinsics_dirs] or None})


def _plots(res, unc, spec: ModelSpec, out: Path) -> None:
    """The residual map and, with an uncertainty, its plot, beside ``out``."""
    from .plots import residual_maps

    residual_maps(res.result, out.with_name(out.stem + ".residuals.png"))
    if unc is not None and unc.ok:
        from .plots import uncertainty_plot

        uncertainty_plot(unc.document, out.with_name(out.stem + ".uncertainty.png"), f"{spec.name}: predicted uncertainty")


def _uncertainty(res, st0: RigState, spec, reg_weight: float, prior_weighting: PriorWeighting, out: Path,
                 say) -> "UncertaintySummary":
    """The uncertainty section of CALIB.json; the covariance itself goes to :func:`covariance_path`.  The prior's
    spread: the as-built rig's about the CAD in units of the prior's solver sigma (the pixel noise it is weighted
    against, when the tolerance is the spread)."""
    from .problem import PosePrior
    from .uncertainty import for_solve

    prior_sigma = prior_weighting.solver_sigma
    prior = PosePrior(st0.T_ref_mirror, st0.T_ref_cam, float(prior_sigma[0]), float(prior_sigma[1]))
    reg = reg_weight if spec.kind == "spline" else 0.0
    t0 = time.perf_counter()
    cov, desc = for_solve(res.result, reg, prior, prior_spread=prior_weighting.against_px)
    if cov is None:
        say(f"uncertainty: {desc.reason}")
        return desc
    path = covariance_path(out)
    sha = cov.save(path)
    desc = desc.with_covariance_file(path.name, sha, time.perf_counter() - t0)
    for n, (t, noise) in desc.surfaces().items():
        say(f"uncertainty, mirror {n}: height rms {t.height_rms_um:.2f} um predicted (piston sigma "
            f"{t.piston_sigma_um:.2f}, shape {t.shape_rms_um:.2f}; noise alone {noise.height_rms_um:.2f}), "
            f"normals {t.normal_rms_mrad:.3f} mrad")
    say(f"uncertainty: pixel noise {cov.sigma_px:.4f} px per coordinate from the residuals "
        f"({cov.n_eff:.1f} effective parameters), {desc.document['seconds']:.1f} s")
    return desc


def _per_image(views) -> list[dict[str, Any]]:
    """CALIB.json's ``per_image`` rows of the detections (the fit's figures are added by :func:`_fit_dict`)."""
    rows = []
    for v in views:
        det = v["detection"]
        rows.append({"frame": v["frame"], "camera": v["camera"], "image": v["image"], "found": det["found"],
                     "method": det.get("method"), "reason": det.get("reason"),
                     "n_detected": 0 if det.get("corners_px") is None else len(det["corners_px"])})
    return rows


def _all_corners(res) -> tuple[float | None, int]:
    """``(RMS (px), count)`` over every detected corner the fitted model maps, rejected ones included (the board
    poses as fitted)."""
    from .problem import evaluate

    r = res.result
    obs_all = res.obs_all if getattr(res, "obs_all", None) is not None else r.obs
    ev = evaluate(r.state, r.T_ref_board, obs_all, None)
    e_all = per_point_errors(ev.residual)[ev.valid]
    return (float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else None), int(ev.valid.sum())


def _fit_dict(r, rms_all: float | None, n_all: int, per_image: list[dict[str, Any]]) -> dict[str, Any]:
    """The fit's sections of CALIB.json (RMS over the kept and over every detected corner, state, board poses,
    rejections, gauge, history) of the solve ``r``; each image's row gets its corners used and their RMS and
    maximum (px)."""
    doc: dict[str, Any] = {"train_reprojection_rms_px": r.rms_px, "n_points": int(r.obs.n),
                           "train_reprojection_rms_all_px": rms_all, "n_points_all": n_all}
    doc["state"] = r.state.to_dict()
    doc["T_ref_board"] = {r.obs.frame_labels[f]: r.T_ref_board[f].tolist() for f in range(r.obs.n_frames)}
    doc["rejected"] = r.rejected
    doc["gauge"] = list(r.layout.gauge) if r.layout is not None else []
    doc["history"] = r.history
    e = per_point_errors(r.residuals_px)
    for pi in per_image:
        lab = f"frame{pi['frame']:04d}"
        if lab not in r.obs.frame_labels or pi["camera"] not in r.state.camera_names:
            continue
        sel = (r.obs.frame == r.obs.frame_labels.index(lab)) & (r.obs.camera == r.state.camera_names.index(pi["camera"]))
        pi["n_used"] = int(sel.sum())
        pi["rms_px"] = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else None
        pi["max_px"] = float(e[sel].max()) if sel.any() else None
    return doc


def _verdict(res, max_rms_px: float | None):
    """The calibration's verdict (:mod:`.verdict`)."""
    from .verdict import MAX_RMS_PX, Verdict, solve_checks

    r = res.result
    v = Verdict()
    if r is None:
        v.check("solver_converged", False, True, False, f"no result: {res.reason}")
        return v
    solve_checks(v, res.converged, res.reason, r.rms_px, int(r.obs.n), int(r.obs.n) + len(r.rejected),
                 max_rms_px=MAX_RMS_PX if max_rms_px is None else max_rms_px)
    finite = all(np.all(np.isfinite(sf.params)) for sf in r.state.surfaces)
    v.check("parameters_finite", finite, True, finite, "a mirror model has non-finite parameters")
    return v


def calibration_dict(res, st0: RigState, obs0: Observations, views, *, options: SolveOptions, reg_weight: float,
                     data: dict[str, Any], timing: dict[str, float], max_rms_px: float | None = None) -> dict[str, Any]:
    """The CALIB.json document of a :class:`.run.CalibrationResult`, with its verdict (:mod:`.verdict`):
    ``st0`` and ``obs0`` the start state and the corners it was solved from, ``views`` the detections."""
    doc: dict[str, Any] = {
        "schema": CALIB_SCHEMA, "model": res.model, "converged": res.converged, "solver_converged": bool(res.converged),
        "reason": res.reason,
        "data": data, "timing_s": timing, "stages": [s.to_dict() for s in res.stages], "failed_frames": res.failed_frames,
    }
    per_image = _per_image(views)
    if res.result is not None:
        doc.update(_fit_dict(res.result, *_all_corners(res), per_image))
    doc["per_image"] = per_image
    doc["solver_inputs"] = {"start_state": st0.to_dict(), "observations": obs0.to_dict(), "options": options.to_dict(),
                            "reg_weight": reg_weight}
    _verdict(res, max_rms_px).settle(doc, res.converged)
    return doc
