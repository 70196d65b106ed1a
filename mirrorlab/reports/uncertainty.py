"""``mirrorlab report uncertainty``: the predicted uncertainty checked against the truth, and the planner's protocols.

* validation: per seed (assembly, board poses, corner noise), a calibration from synthetic corners
  (exact projection plus the scene's detector noise, whole boards) through the pipeline's own
  :func:`~mirrorlab.calibrate.run.calibrate_observations` (CAD start, pose prior), scored as ``mirrorlab
  score`` scores (heights after the rigid gauge over the test radii, triangulation after one rigid
  alignment, test board fit); the measured error divided by the predicted sigma, RMS over the seeds.
  ``exact``: the true mirrors are in the model (the design's hyperbola): noise and prior only.
  ``deformed``: the scene's manufacturing (objet-sanded): what the model cannot represent shows as bias,
  ``sqrt(measured^2 - predicted^2)``.
* protocols: the planner (``mirrorlab plan``) on named and candidate placements.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..calibrate.uncertainty import assembly_prior_covariance
from ..serialize import DocumentResult

__all__ = ["Validation", "ProtocolPlan", "UncertaintyReport", "validation", "uncertainty_report", "PROTOCOLS"]


def _triangulation_rms(st, obs_t, Tt: np.ndarray, board: np.ndarray) -> tuple[float, np.ndarray]:
    """RMS (mm) of the test corners triangulated through ``st`` against the true ones (boards ``Tt``), after one
    rigid alignment, as ``mirrorlab score`` measures it; and the triangulated points ``(N, 3)``."""
    from ..geometry.align import kabsch
    from ..score.score import triangulate_corners

    X_all = (np.einsum("nij,kj->nki", Tt[:, :3, :3], board) + Tt[:, None, :3, 3]).reshape(-1, 3)
    both, X = triangulate_corners(st, obs_t)
    Xt = X_all[both]
    Ta, _ = kabsch(X, Xt)
    return float(np.sqrt(np.mean(np.sum((X @ Ta[:3, :3].T + Ta[:3, 3] - Xt) ** 2, 1)))), X


def _one_seed(scene: str, seed: int, kind: str, *, model: str, boards: int, test_boards: int, noise_px: float | None,
              spreads: dict):
    """One seed of :func:`validation`: its row (``failed``: the reason, where the calibration failed).
    ``spreads``: the as-built spread of the scene's assembly model (:func:`assembly_prior_covariance`) by scene,
    tolerance and prior, computed once for the seeds of one validation (the same nominal rig for every seed)."""
    from ..calibrate import uncertainty as U
    from ..calibrate.dataset import rig_pose_prior_sigma
    from ..calibrate.models import parse_model
    from ..calibrate.plan import draw_boards
    from ..calibrate.problem import PosePrior
    from ..calibrate.run import DEFAULT_REG, FitSettings, calibrate_observations, model_state
    from ..calibrate.setup import start_state, state_from_rig
    from ..calibrate.synthetic import board_grid, synthetic_observations, whole_boards
    from ..frames import invert_T
    from ..scene.realise import realise
    from ..scene.scene import load_scene
    from ..score.score import align_gauge, fit_test_boards, surface_errors

    sc = load_scene(scene)
    sc = replace(sc, assembly=replace(sc.assembly, seed=seed), deformation=replace(sc.deformation, seed=seed))
    rr = realise(sc, deform=(kind == "deformed"))
    truth = state_from_rig(rr, nominal=False)
    nominal = start_state(rr.model(nominal=True))
    hyp = {i: h for i, h in enumerate(nominal.hyperbolas)}
    if kind == "exact":   # the design's hyperbola is the stereo part of the design: exact in hyperbola:1
        truth = model_state(truth, parse_model("hyperbola:1"), hyperbolas=hyp)
    sigma = float(noise_px if noise_px is not None else sc.calibration.detector_noise_px)
    spec = sc.world.board
    board = board_grid(spec.cols, spec.rows, spec.square_mm)
    Tb, _ = draw_boards(sc, rr, truth, boards, 1000 + seed)
    Tt, _ = draw_boards(sc, rr, truth, test_boards, 2000 + seed)
    g = np.random.default_rng(np.random.SeedSequence([seed, 0x0BC]))
    n_c = len(truth.camera_names)
    obs = whole_boards(synthetic_observations(truth, Tb, board, sigma, g), len(board), n_c)
    obs_t = whole_boards(synthetic_observations(truth, Tt, board, sigma, g), len(board), n_c)
    ps = rig_pose_prior_sigma(sc.assembly.tolerance)   # as calibrate weights it by default
    t0 = time.perf_counter()
    res = calibrate_observations(nominal, obs, (spec.cols, spec.rows), model, hyperbolas=hyp,
                                 settings=FitSettings(prior_sigma=ps))
    t_solve = time.perf_counter() - t0
    if res.result is None or not np.isfinite(res.result.rms_px):
        return {"seed": seed, "failed": res.reason}
    r = res.result
    st = r.state
    prior = PosePrior(nominal.T_ref_mirror, nominal.T_ref_cam, ps[0], ps[1])
    key = (sc.name, repr(sc.assembly.tolerance), ps)    # the same nominal rig and tolerances for every seed
    if key not in spreads:
        spreads[key] = assembly_prior_covariance(rr, nominal, prior)
    spread = spreads[key]
    reg = DEFAULT_REG if parse_model(model).kind == "spline" else 0.0
    cov = U.parameter_covariance(st, r.T_ref_board, r.obs, r.layout, reg, prior, prior_spread=spread)
    # -- measured, as the score measures ----------------------------------------------------------
    rt, obs_t2, _failed, _rms_all, _e = fit_test_boards(st, obs_t, (spec.cols, spec.rows))
    bands = U.used_bands(st, rt.T_ref_board, rt.obs)
    T_true_ref = {m: invert_T(truth.T_ref_mirror[m]) for m in range(len(truth.mirror_names))}
    samples = {m: np.meshgrid(np.linspace(*bands[m], 24), 2 * np.pi * np.arange(96) / 96, indexing="ij") for m in bands}
    G = align_gauge(st, T_true_ref, truth.surfaces, samples)
    se = surface_errors(st, T_true_ref, truth.surfaces, G, bands, n_r=20, n_phi=72)
    su = U.surface_uncertainty(st, cov, bands)
    tri, X = _triangulation_rms(st, obs_t, Tt, board)
    tu = U.triangulation_uncertainty(st, cov, X, (0, 1), max_points=1500)
    rp = U.reprojection_uncertainty(st, cov, rt.T_ref_board, rt.obs, board.mean(0))
    row: dict[str, Any] = {"seed": seed, "solve_s": t_solve, "sigma_px_estimated": cov.sigma_px, "train_px": r.rms_px,
                           "test_px": rt.rms_px, "test_px_predicted": rp.rms_px["total"],
                           "triangulation_mm": tri, "triangulation_predicted_mm": tu.rms_mm["total"],
                           "triangulation_predicted_noise_mm": tu.rms_mm["noise"], "mirrors": {}}
    for m, e in se.items():
        p, pn = su[m]["total"], su[m]["noise"]
        row["mirrors"][truth.mirror_names[m]] = {
            "height_rms_um": e["rms_um"], "height_rms_predicted_um": p["height_rms_um"],
            "piston_um": e["piston_um"], "piston_predicted_um": p["piston_sigma_um"], "piston_predicted_noise_um": pn["piston_sigma_um"],
            "shape_rms_um": e["shape_rms_um"], "shape_rms_predicted_um": p["shape_rms_um"],
            "normal_rms_mrad": e["normal_rms_mrad"], "normal_rms_predicted_mrad": p["normal_rms_mrad"]}
    return row


def _ratios(rows: list[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per figure: RMS over seeds of measured / predicted, and the bias sqrt(mean(meas^2) - mean(pred^2))."""
    ok = [r for r in rows if "failed" not in r]
    pairs: dict[str, list[tuple[float, float]]] = {"test reprojection (px)": [(r["test_px"], r["test_px_predicted"]) for r in ok],
                                                   "triangulation (mm)": [(r["triangulation_mm"], r["triangulation_predicted_mm"]) for r in ok]}
    for n in (ok[0]["mirrors"] if ok else {}):
        for label, a, b in (("height rms", "height_rms_um", "height_rms_predicted_um"), ("piston", "piston_um", "piston_predicted_um"),
                            ("shape rms", "shape_rms_um", "shape_rms_predicted_um"), ("normals", "normal_rms_mrad", "normal_rms_predicted_mrad")):
            unit = "mrad" if label == "normals" else "um"
            pairs[f"{n}: {label} ({unit})"] = [(r["mirrors"][n][a], r["mirrors"][n][b]) for r in ok]
    out = {}
    for k, v in pairs.items():
        m, p = np.array(v).T
        out[k] = {"measured_rms": float(np.sqrt(np.mean(m ** 2))), "predicted_rms": float(np.sqrt(np.mean(p ** 2))),
                  "ratio_rms": float(np.sqrt(np.mean((m / p) ** 2))),
                  "bias": float(np.sqrt(max(np.mean(m ** 2) - np.mean(p ** 2), 0.0)))}
    return out


@dataclass(frozen=True)
class Validation:
    """The predicted uncertainty against the truth over seeds (see the module): ``kind`` (``exact`` or
    ``deformed``) truth, ``model``, ``seeds`` seeds of ``boards`` + ``test_boards`` boards; per seed its row,
    per figure the ratios (:func:`_ratios`)."""

    scene: str
    kind: str
    model: str
    seeds: int
    boards: int
    test_boards: int
    rows: tuple[Mapping[str, Any], ...]
    ratios: Mapping[str, Mapping[str, float]]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Validation":
        return cls(d["scene"], d["kind"], d["model"], d["seeds"], d["boards"], d["test_boards"], tuple(d["rows"]),
                   dict(d["ratios"]))

    def to_dict(self) -> dict[str, Any]:
        return {"scene": self.scene, "kind": self.kind, "model": self.model, "seeds": self.seeds, "boards": self.boards,
                "test_boards": self.test_boards, "rows": list(self.rows), "ratios": dict(self.ratios)}


def validation(scene: str = "jud2014-compact", kind: str = "exact", *, model: str = "hyperbola:1", seeds: int = 20,
               boards: int = 20, test_boards: int = 10, noise_px: float | None = None,
               echo: Callable[[str], None] | None = None) -> Validation:
    """Seeds ``1 .. seeds`` of the validation of ``model`` against the ``kind`` truth of ``scene`` (see the
    module); ``noise_px``: the corner noise (default: the scene's detector noise)."""
    say = echo or (lambda m: None)
    rows = []
    spreads: dict = {}
    for k in range(1, seeds + 1):
        row = _one_seed(scene, k, kind, model=model, boards=boards, test_boards=test_boards, noise_px=noise_px,
                        spreads=spreads)
        rows.append(row)
        if "failed" in row:
            say(f"  {kind} seed {k}: failed ({row['failed']})")
            continue
        mt = next(iter(row["mirrors"].values()))
        say(f"  {kind} {model} seed {k}: test {row['test_px']:.3f} px (pred {row['test_px_predicted']:.3f}), tri "
            f"{row['triangulation_mm']:.3f} mm (pred {row['triangulation_predicted_mm']:.3f}), piston {mt['piston_um']:+.1f} um "
            f"(sigma {mt['piston_predicted_um']:.1f}), shape {mt['shape_rms_um']:.2f} (pred {mt['shape_rms_predicted_um']:.2f}) "
            f"[{row['solve_s']:.0f} s]")
    return Validation(scene, kind, model, seeds, boards, test_boards, tuple(rows), _ratios(rows))


#: the protocols the planner compares: (named placement, overrides, description); all start from a
#: named placement of the compact rig (overrides of distance and elevation replace a placement's own)
PROTOCOLS = {
    "jud2014": ("jud2014", {}, "Jud et al.: 0.45-0.9 m, +-3 deg"),
    "near": ("jud2014", {"distance_mm": (200.0, 400.0)}, "0.2-0.4 m, +-3 deg"),
    "near-wide": ("jud2014", {"distance_mm": (200.0, 450.0), "elevation_deg": (-10.0, 10.0), "pitch_deg": 30.0, "yaw_deg": 35.0},
                  "0.2-0.45 m, +-10 deg, larger tilts"),
    "wide": ("jud2014", {"elevation_deg": (-10.0, 10.0)}, "0.45-0.9 m, +-10 deg"),
    "near-to-far": ("near-to-far", {}, "the default: thirds at 0.2-0.3 m +-10 deg, 0.3-0.5 m +-8 deg (both larger tilts), "
                    "0.5-0.9 m +-3 deg"),
}


@dataclass(frozen=True)
class ProtocolPlan:
    """The planner on one of :data:`PROTOCOLS` for one model and prior weighting: its headline
    (:meth:`~mirrorlab.calibrate.plan.PlanHeadline.to_dict`), the noise-only test reprojection (px) and
    triangulation (mm), its time (s); or, where the rig cannot see the protocol, why (``failed``)."""

    protocol: str
    what: str
    model: str
    prior: str
    headline: Mapping[str, Any] | None = None
    noise_only: Mapping[str, float] | None = None
    seconds: float | None = None
    failed: str | None = None

    @classmethod
    def made(cls, name: str, model: str, prior: str, noise_px: float) -> "ProtocolPlan":
        """Plan protocol ``name`` (50 boards at ``noise_px``, one detector noise for every protocol, so that they
        compare by their geometry)."""
        from ..calibrate.plan import PlanSettings, plan_calibration

        placement, over, what = PROTOCOLS[name]
        try:
            p = plan_calibration("jud2014-compact", PlanSettings(placement=placement, boards=50, model=model,
                                                                 placement_overrides=over, prior=prior, noise_px=noise_px))
        except Exception as e:  # noqa: BLE001 - a protocol the rig cannot see is a row with its reason
            return cls(name, what, model, prior, failed=str(e))
        return cls(name, what, model, prior, p.headline().to_dict(),
                   {"test_px": p.prediction["test_reprojection"]["noise"]["rms_px"],
                    "triangulation_mm": p.prediction["triangulation"]["noise"]["rms_mm"]}, p.seconds)

    def to_dict(self) -> dict[str, Any]:
        head = {"protocol": self.protocol, "what": self.what, "model": self.model, "prior": self.prior}
        if self.failed is not None:
            return {**head, "failed": self.failed}
        return {**head, "headline": dict(self.headline or {}), "noise_only": dict(self.noise_only or {}),
                "seconds": self.seconds}


@dataclass(frozen=True)
class UncertaintyReport(DocumentResult):
    """The uncertainty report (``uncertainty.json`` is :meth:`to_dict`): the planner's protocols and the two
    validations; ``markdown``: the ``uncertainty.md`` written beside."""

    validations: tuple[Validation, ...]
    markdown: Path
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], markdown: str | Path = "uncertainty.md") -> "UncertaintyReport":
        return cls(tuple(Validation.from_dict(v) for v in d["validation"]), Path(markdown), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report uncertainty`` prints."""
        return [f"wrote {self.markdown} and uncertainty.json"]


def uncertainty_report(out_dir: str | Path, *, seeds: int = 20, models: Sequence[str] = ("spline:8,64", "spline:8,16", "hyperbola:4"),
                       echo: Callable[[str], None] | None = None) -> UncertaintyReport:
    """The planner on every protocol of :data:`PROTOCOLS` for ``models`` (both prior weightings on Jud's and the
    default protocol), and the validations over ``seeds`` seeds; writes ``uncertainty.md`` / ``.json``."""
    from ..scene.scene import load_scene
    from ..serialize import write_json_atomic

    say = echo or (lambda m: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    noise = load_scene("jud2014-compact").calibration.detector_noise_px
    plans = []
    for model in models:
        for name in PROTOCOLS:
            # both weightings on Jud's protocol and the default one; the others as calibrate weights by default
            for prior in (("tolerance", "bayes") if name in ("jud2014", "near-to-far") else ("tolerance",)):
                p = ProtocolPlan.made(name, model, prior, noise)
                plans.append(p.to_dict())
                if p.failed is None:
                    say(f"  plan {model} {name} ({prior}): " + ", ".join(f"{k} {v:.3g}" for k, v in p.headline.items()
                                                                       if v is not None))
    val = [validation(kind="exact", seeds=seeds, echo=say), validation(kind="deformed", seeds=seeds, echo=say)]
    doc = {"plans": plans, "validation": [v.to_dict() for v in val], "seconds": time.perf_counter() - t0,
           "command": f"mirrorlab report uncertainty --out {out_dir} --seeds {seeds}"}
    write_json_atomic(out / "uncertainty.json", doc)
    (out / "uncertainty.md").write_text(_markdown(doc))
    return UncertaintyReport.from_dict(doc, out / "uncertainty.md")


def _markdown(doc: Mapping[str, Any]) -> str:
    """``uncertainty.md`` from its JSON document."""
    L = ["# Calibration uncertainty: predicted against the truth, and the planner's protocols", "",
         f"Regenerate: `{doc['command']}` ({doc['seconds'] / 60:.0f} min on 2 cores).", "",
         "## Predicted against measured over seeds (synthetic corners)", "",
         "Per seed k = 1..N: assembly errors and (deformed) manufacturing of seed k, board poses drawn by the scene's placement "
         "(20 train, 10 test), corners by the exact projection plus the scene's detector noise (0.062 px per coordinate); "
         "calibrated by the pipeline (CAD start, pose prior as `mirrorlab calibrate` weights it); measured as `mirrorlab score` "
         "measures; predicted: the covariance at the solution (noise from the residuals, plus the prior's pull with the "
         "as-built spread of the scene's assembly model: the covariance of the prior's residual over 400 drawn rigs, "
         "`assembly_prior_covariance`). Ratio: RMS over seeds of measured / predicted (target 0.75-1.25). "
         "Bias: sqrt(mean measured^2 - mean predicted^2), the part the uncertainty does not explain (model error).", ""]
    for v in doc["validation"]:
        L += [f"### {v['kind']} truth, {v['model']}, {v['seeds']} seeds", "",
              "| figure | measured (RMS over seeds) | predicted | ratio | bias |", "|---|---|---|---|---|"]
        for k, e in v["ratios"].items():
            L.append(f"| {k} | {e['measured_rms']:.4g} | {e['predicted_rms']:.4g} | {e['ratio_rms']:.2f} | {e['bias']:.3g} |")
        L.append("")
    L += ["## The planner's protocols (compact rig, 50 + 50 boards, design surfaces: the information limit)", "",
          "`mirrorlab plan jud2014-compact --boards 50 --model M [--distance ..] [--elevation ..] [--tilt ..] --prior P`. "
          "tolerance: the pose prior weighted as `mirrorlab calibrate` does by default (residual per tolerance sigma beside px: "
          "as if the corners had 1 px of noise), with the as-built rig off the CAD by the prior's sigma; bayes: weighted against the "
          "detector noise (`calibrate --prior-weighting noise`), which these predictions favour but renders did not "
          "(targets.md, the `@noise` row). Test boards are drawn by the same protocol (seed + 1). The default protocol "
          "of the compact rig (`near-to-far`) was chosen from a sweep with the bayes weighting (it had the lowest spline test "
          "reprojection of the banded protocols tried); with the tolerance weighting `near` alone predicts lower, but has no "
          "boards at the ranges the rig is used at. No protocol tried brings a spline's piston near 5 um (about 35-45 um at "
          "50 boards). All protocols are planned with the scene's 0.062 px for every board, so they compare by their "
          "geometry; on renders the near boards' corners are noisier (0.132, 0.103, 0.079 px per coordinate in the "
          "near-to-far bands, `mirrorlab render check runs/protocol/jud2014-compact-train`), which targets.md's plans take.", "",
          "| model | protocol | prior | test px | (noise only) | triangulation mm | (noise only) | height um (top) | piston um | shape um | normals mrad |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for p in doc["plans"]:
        if "failed" in p:
            L.append(f"| {p['model']} | {p['protocol']}: {p['what']} | {p['prior']} | failed: {p['failed']} |")
            continue
        h = p["headline"]
        L.append(f"| {p['model']} | {p['protocol']}: {p['what']} | {p['prior']} | {h['test_reprojection_rms_predicted_px']:.3f} | "
                 f"{p['noise_only']['test_px']:.3f} | {h['triangulation_rms_predicted_mm']:.2f} | {p['noise_only']['triangulation_mm']:.2f} | "
                 f"{h['top.height_rms_predicted_um']:.1f} | {h['top.piston_predicted_um']:.1f} | {h['top.shape_rms_predicted_um']:.2f} | "
                 f"{h['top.normal_rms_predicted_mrad']:.3f} |")
    return "\n".join(L) + "\n"
