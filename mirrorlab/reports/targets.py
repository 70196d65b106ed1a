"""``mirrorlab report targets``: the compact rig's default protocol on renders, against the calibration
targets and beside the planner's prediction for the very same board draws (results/calibration/targets.*).

For each protocol run (full resolution, 50 + 50 pairs; half resolution, 16 + 10 pairs) the train and
test sets are rendered with the scene's defaults if missing (resumable, hash-checked), every model is
calibrated on the train set and scored on the test set (and, where given, on the Jud-protocol test set
of ``mirrorlab report calibration``: boards at 0.45-0.9 m, where the triangulation target lies), and
the planner predicts the same figures from the same seeds without rendering.  The table gives each
target, the measured figure and the planned one (total, and noise alone: the information limit).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..calibrate.run import DEFAULT_REG
from ..serialize import DocumentResult

__all__ = ["ProtocolRun", "DEFAULT_RUNS", "TARGET_MODELS", "PlannedFigures", "TargetsReport", "targets_report",
           "replan_targets"]


@dataclass(frozen=True)
class ProtocolRun:
    """One rendered protocol: ``pairs`` train and ``test_pairs`` test pairs at ``scale``."""

    label: str
    scale: float
    pairs: int
    test_pairs: int
    train_seed: int = 101
    test_seed: int = 202

    def folders(self, work: Path, scene: str) -> tuple[Path, Path]:
        tag = "" if self.scale == 1.0 else f"-s{self.scale:g}"
        return work / f"{scene}{tag}-train", work / f"{scene}{tag}-test"


DEFAULT_RUNS = (ProtocolRun("full resolution, 50 + 50 pairs", 1.0, 50, 50),
                ProtocolRun("half resolution, 16 + 10 pairs", 0.5, 16, 10))
#: ``MODEL@noise``: that model with the rig pose prior weighted against the detector noise
#: (``calibrate --prior-weighting noise``, planned with ``--prior bayes``) instead of the default
TARGET_MODELS = ("spline:8,16", "spline:8,32", "spline:8,64", "spline:8,64@noise", "hyperbola:4")

#: the issue's targets (compact rig, default protocol, full resolution)
TARGETS = {"test_px": 0.10, "test_all_px": 0.15, "height_um": 5.0, "normals_mrad": 1.0, "tri_near_mm": 0.5,
           "solve_s": 30.0}


def _band(by_range: list[dict[str, Any]], lo: float, hi: float):
    """The triangulation RMS (mm) of the range band ``lo``-``hi`` mm of a score's ``by_range``, or None."""
    for b in by_range:
        if b["range_mm"][0] == lo and b["range_mm"][1] == hi:
            return b.get("rms_mm")
    return None


def _plan(scene: str, run: ProtocolRun, entry: str, say: Callable[[str], None]):
    """The planner for ``run``'s very board draws and ``entry`` (``MODEL`` or ``MODEL@noise``: the prior
    weighted against the detector noise, planned with ``--prior bayes``); None with the reason said when
    it cannot be made (a row without its plan)."""
    from ..calibrate.plan import PlanSettings, plan_calibration

    model, _, weighting = entry.partition("@")
    say(f"{run.label}: plan {entry}")
    try:
        return plan_calibration(scene, PlanSettings(boards=run.pairs, test_boards=run.test_pairs, model=model,
                                                    seed=run.train_seed, test_seed=run.test_seed, scale=run.scale,
                                                    prior="bayes" if weighting == "noise" else "tolerance"))
    except Exception as e:  # noqa: BLE001 - a plan that cannot be made is a row without it, with the reason
        say(f"  plan failed: {e}")
        return None


@dataclass(frozen=True)
class PlannedFigures:
    """A row's ``planned`` columns, the planner's prediction for the row's board draws: test reprojection RMS
    (px) in total and from the noise alone, triangulation RMS (mm) likewise, per mirror the predicted height RMS,
    piston (um) and normal RMS (mrad), and the planner's time (s)."""

    test_px: float | None
    test_px_noise: float | None
    triangulation_mm: float | None
    triangulation_noise_mm: float | None
    mirrors: Mapping[str, Mapping[str, float | None]]
    seconds: float

    @classmethod
    def of(cls, plan) -> "PlannedFigures":
        """From a :class:`~mirrorlab.calibrate.plan.PlanResult`."""
        h, pn = plan.headline().to_dict(), plan.prediction
        return cls(h["test_reprojection_rms_predicted_px"], pn["test_reprojection"]["noise"]["rms_px"],
                   h["triangulation_rms_predicted_mm"], pn.get("triangulation", {}).get("noise", {}).get("rms_mm"),
                   {n: {"height_rms_um": h[f"{n}.height_rms_predicted_um"], "piston_um": h[f"{n}.piston_predicted_um"],
                        "normal_rms_mrad": h[f"{n}.normal_rms_predicted_mrad"]} for n in pn["mirrors"]},
                   plan.seconds)

    def to_dict(self) -> dict[str, Any]:
        return {"test_px": self.test_px, "test_px_noise": self.test_px_noise, "triangulation_mm": self.triangulation_mm,
                "triangulation_noise_mm": self.triangulation_noise_mm, "mirrors": dict(self.mirrors),
                "seconds": self.seconds}


def _row(model: str, run: ProtocolRun, cal, score, score_jud, plan) -> dict[str, Any]:
    """A row of ``targets.json``: ``model``'s calibration on ``run``, its score on the protocol's test set and on
    the Jud-protocol one (None: not scored), and the planner's prediction (None: not made)."""
    row: dict[str, Any] = {"model": model, "run": run.label, "scale": run.scale, "converged": cal.converged,
                           "reason": cal.reason, "solve_s": cal.solve_s, "train_px": cal.train_reprojection_rms_px}
    if score is not None:
        d = score.document
        row.update({"test_px": score.test_reprojection_rms_px, "test_all_px": score.test_reprojection_rms_all_px,
                    "test_px_predicted": d.get("test_reprojection_rms_predicted_px"),
                    "triangulation_mm": score.triangulation_rms_mm,
                    "triangulation_predicted_mm": d.get("triangulation_rms_predicted_mm"),
                    "triangulation_by_range": d["triangulation"].get("by_range", []),
                    "mirrors": {n: {"height_rms_um": e.height_rms_um, "normal_rms_mrad": e.normal_rms_mrad,
                                    "piston_um": d["mirrors"][n].get("piston_um"),
                                    "shape_rms_um": d["mirrors"][n].get("shape_rms_um"),
                                    "height_rms_predicted_um": d["mirrors"][n].get("height_rms_predicted_um")}
                                for n, e in score.mirrors.items()}})
    if score_jud is not None:
        t = score_jud.document["triangulation"]
        row["jud_test"] = {"test_px": score_jud.test_reprojection_rms_px, "test_all_px": score_jud.test_reprojection_rms_all_px,
                           "triangulation_mm": score_jud.triangulation_rms_mm, "by_range": t.get("by_range", [])}
    if plan is not None:
        row["planned"] = PlannedFigures.of(plan).to_dict()
    return row


@dataclass(frozen=True)
class TargetsReport(DocumentResult):
    """The targets report (``targets.json`` is :meth:`to_dict`): its rows, the targets, ``markdown`` (the
    ``targets.md`` written beside) and whether only the planner's columns were redone (``replanned``)."""

    scene: str
    markdown: Path
    replanned: bool = False
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], markdown: str | Path = "targets.md") -> "TargetsReport":
        return cls(d["scene"], Path(markdown), d.get("replanned_s") is not None, dict(d))

    @property
    def rows(self) -> list[dict[str, Any]]:
        return list(self.document.get("rows", []))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report targets`` prints."""
        return [f"wrote {self.markdown} and targets.json" + (" (planned columns redone)" if self.replanned else "")]


def targets_report(out_dir: str | Path = "results/calibration", work_dir: str | Path = "runs/protocol", *,
                   scene: str = "jud2014-compact", models: Sequence[str] = TARGET_MODELS,
                   runs: Sequence[ProtocolRun] = DEFAULT_RUNS,
                   jud_test: str | Path | None = "runs/calib-fit2/jud2014-compact-test", reg_weight: float = DEFAULT_REG,
                   echo: Callable[[str], None] | None = None) -> TargetsReport:
    """Render each run's train and test sets (if missing), calibrate every model on the train set, score it on
    the test set (and on ``jud_test``, if it is a dataset, at full resolution), plan the same board draws;
    write ``targets.json`` / ``targets.md`` into ``out_dir`` after each model."""
    from ..render.dataset import render_dataset

    say = echo or (lambda m: None)
    out, work = Path(out_dir), Path(work_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    jud = Path(jud_test) if jud_test is not None and (Path(jud_test) / "manifest.json").is_file() else None
    report = None
    for run in runs:
        train, test = run.folders(work, scene)
        for d, n, seed in ((train, run.pairs, run.train_seed), (test, run.test_pairs, run.test_seed)):
            say(f"{run.label}: dataset {d} ({n} pairs, seed {seed})")
            render_dataset(scene, d, pairs=n, scale=run.scale, seed=seed, maps=False, echo=say)
        for entry in models:
            if run.scale != 1.0 and (entry.partition("@")[2] or "tolerance") != "tolerance":
                continue                 # the weighting comparison is made at full resolution only
            cal, score, score_jud = _calibrate_and_score(run, entry, train, test, jud, reg_weight, say)
            rows.append(_row(entry, run, cal, score, score_jud, _plan(scene, run, entry, say)))
            report = _written(out, rows, scene, time.perf_counter() - t0, jud)
    return report or TargetsReport(scene, out / "targets.md")


def _calibrate_and_score(run: ProtocolRun, entry: str, train: Path, test: Path, jud: Path | None, reg_weight: float,
                         say: Callable[[str], None]) -> tuple[Any, Any, Any]:
    """``entry`` (``MODEL`` or ``MODEL@WEIGHTING``) calibrated on ``train`` (beside it: ``TRAIN.MODEL[.WEIGHTING].*``)
    and, where it converged, scored on ``test`` and at full resolution on ``jud``: the calibration and the two
    scores (None: not made)."""
    from ..calibrate.dataset import CalibrateSettings, calibrate_dataset
    from ..score import score_calibration
    from .calibration import model_slug

    model, _, weighting = entry.partition("@")
    weighting = weighting or "tolerance"
    stem = train.with_name(f"{train.name}.{model_slug(model)}{'' if weighting == 'tolerance' else '.' + weighting}")
    say(f"{run.label}: calibrate {entry}")
    cal = calibrate_dataset(train, model, stem.with_suffix(".calib.json"), echo=say,
                            settings=CalibrateSettings(reg_weight=reg_weight, prior_weighting=weighting))
    score = score_jud = None
    if cal.ok:
        score = score_calibration(stem.with_suffix(".calib.json"), test, stem.with_suffix(".score.json"), echo=say)
        if jud is not None and run.scale == 1.0:
            score_jud = score_calibration(stem.with_suffix(".calib.json"), jud, stem.with_suffix(".score-jud.json"),
                                          echo=say, plot=False)
    return cal, score, score_jud


def replan_targets(out_dir: str | Path = "results/calibration", *, scene: str = "jud2014-compact",
                   runs: Sequence[ProtocolRun] = DEFAULT_RUNS, echo: Callable[[str], None] | None = None) -> TargetsReport:
    """Redo only the planner's columns of an existing ``targets.json`` (the measured figures, the renders'
    and calibrations' outcome, are kept as they are): for a change of the planner alone, in seconds
    instead of the hour of renders and calibrations."""
    import json

    from ..errors import InputError

    say = echo or (lambda m: None)
    out = Path(out_dir)
    path = out / "targets.json"
    if not path.is_file():
        raise InputError("no targets.json to re-plan: run `mirrorlab report targets` first", source=str(path))
    doc = json.loads(path.read_text())
    by_label = {r.label: r for r in runs}
    t0 = time.perf_counter()
    rows = []
    for row in doc["rows"]:
        run = by_label.get(row["run"])
        if run is None:
            raise InputError(f"run {row['run']!r} is not one of this report's runs", field="rows.run", source=str(path))
        plan = _plan(scene, run, row["model"], say)
        rows.append({k: v for k, v in row.items() if k != "planned"}
                    | ({"planned": PlannedFigures.of(plan).to_dict()} if plan else {}))
    return _written(out, rows, scene, float(doc.get("seconds", 0.0)), Path(doc["jud_test"]) if doc.get("jud_test") else None,
                    replanned_s=time.perf_counter() - t0)


def _f(v, nd=3):
    return "n/a" if v is None else f"{v:.{nd}f}"


#: the command that regenerates the report
COMMAND = "mirrorlab report targets --out results/calibration"


def _written(out: Path, rows: list[dict[str, Any]], scene: str, seconds: float, jud: Path | None,
             replanned_s: float | None = None) -> TargetsReport:
    """Write ``targets.json`` and ``targets.md`` of ``rows`` into ``out``."""
    from ..serialize import write_json_atomic

    doc = {"scene": scene, "rows": rows, "targets": TARGETS, "seconds": seconds, "command": COMMAND,
           "jud_test": None if jud is None else str(jud), **({"replanned_s": replanned_s} if replanned_s is not None else {})}
    write_json_atomic(out / "targets.json", doc)
    (out / "targets.md").write_text(_markdown(doc))
    return TargetsReport.from_dict(doc, out / "targets.md")


def _measured_line(r: Mapping[str, Any]) -> str:
    """A row of the main table: measured beside planned, and on the Jud-protocol test set."""
    if "test_px" not in r:
        return f"| {r['run']} | {r['model']} | {_f(r['solve_s'], 0)} | failed: {r['reason']} |"
    ms = r["mirrors"].values()
    hw = max(m["height_rms_um"] for m in ms)
    pw = max(abs(m["piston_um"] or 0) for m in ms)
    nw = max(m["normal_rms_mrad"] for m in ms)
    pl = r.get("planned", {})
    ph = max((m["height_rms_um"] for m in pl.get("mirrors", {}).values()), default=None)
    jt = r.get("jud_test", {})
    near = _band(jt.get("by_range", []), 450.0, 600.0) if jt else None
    return (f"| {r['run']} | {r['model']} | {_f(r['solve_s'], 0)} | {_f(r['train_px'])} | {_f(r['test_px'])} "
            f"({_f(r['test_all_px'])}) | {_f(pl.get('test_px'))} | {_f(hw, 1)} | {_f(pw, 1)} | {_f(ph, 1)} | {_f(nw, 2)} | "
            f"{_f(r['triangulation_mm'], 2)} | {_f(pl.get('triangulation_mm'), 2)} ({_f(pl.get('triangulation_noise_mm'), 2)}) | "
            f"{_f(near, 2)} | {_f(jt.get('test_px'))} |")


def _markdown(doc: Mapping[str, Any]) -> str:
    """``targets.md`` from its JSON document."""
    cmd, seconds, replanned_s, rows = doc["command"], doc["seconds"], doc.get("replanned_s"), doc["rows"]
    L = ["# The compact rig's default protocol on renders: targets, measured, planned", "",
         f"Regenerate: `{cmd}` (renders the sets if missing: about 1 h on 2 cores for 50 + 50 full-resolution pairs; "
         f"then every model; {seconds / 60:.0f} min this time)"
         + (f"; the planned columns alone: `{cmd} --replan` ({replanned_s:.0f} s)" if replanned_s is not None else "") + ".", "",
         "Protocol `near-to-far` (scenes/jud2014-compact.toml; chosen with the planner, see uncertainty.md), scene defaults "
         "(printed-sanded mirrors, f/2.5 lens, chrome roughness, self-lit world), corners detected. Measured: "
         "`mirrorlab calibrate` then `mirrorlab score` on the test set of the same protocol (test px over kept corners / over "
         "all corners; heights over the radii the test corners use, both mirrors' worst; triangulation RMS after one rigid "
         "alignment). Planned: `mirrorlab plan` for the same board draws (train seed 101, test seed 202), the design surfaces "
         "in the model, each board with its band's measured detector noise at full resolution (the scene's near-to-far bands; "
         "the half-resolution rows with the scene's 0.062 px): noise and prior "
         "only, so measured above planned is model error (and render effects beyond the detector noise). Jud test: the same calibration scored on the Jud-protocol test set (0.45-0.9 m, +-3 deg). "
         "`@noise`: the rig pose prior weighted against the detector noise (`calibrate --prior-weighting noise`, planned "
         "with `--prior bayes`) instead of the default tolerance weighting.", ""]
    L += ["| run | model | solve s | train px | test px (all) | planned test px | height um (worst) | piston um | "
          "planned height um | normals mrad | tri mm | planned tri mm (noise) | Jud test: tri 0.45-0.6 m mm | Jud test px |",
          "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    L += [_measured_line(r) for r in rows]
    L += ["", "Targets (full resolution): test <= 0.10 px over kept corners and <= 0.15 px over all; height <= 5 um RMS "
          "including the piston; normals <= 1 mrad; triangulation <= 0.5 mm at 0.45-0.6 m and within 1.3x of the planner's "
          "noise-only prediction; solve <= 30 s. Triangulation by range (test set of the protocol):", ""]
    L += ["| run | model | range m | n | measured mm | predicted mm (calibration's covariance) |", "|---|---|---|---|---|---|"]
    for r in rows:
        for b in r.get("triangulation_by_range", []):
            L.append(f"| {r['run']} | {r['model']} | {b['range_mm'][0] / 1000:g}-{b['range_mm'][1] / 1000:g} | {b['n']} | "
                     f"{_f(b['rms_mm'])} | {_f(b.get('rms_predicted_mm'))} |")
    return "\n".join(L) + "\n"
