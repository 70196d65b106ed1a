"""``mirrorlab report calibration``: Jud et al. Table 1 on renders, with the surface errors the paper
could not measure, and the real-image calibrations (results/calibration/).

One command regenerates everything: it renders the train and test sets if they are missing
(resumable), calibrates every model on the train set, scores each on the test set, and writes
``table.md`` / ``table.json`` / plots (:func:`calibration_report`); ``--real`` adds ``real.md`` from the
real image sets (:func:`real_report`).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..calibrate.run import DEFAULT_REG
from ..score.jud_fit import JUD_TABLE1
from ..serialize import DocumentResult

__all__ = ["calibration_report", "real_report", "CalibrationReport", "ModelRow", "RenderedWith", "RealReport", "RealRow",
           "ToolboxComparison", "OcamExportCheck", "REAL_MODELS", "REAL_SETS", "calibration_path", "model_slug",
           "DEFAULT_MODELS", "ocamcalib_reference_model"]

DEFAULT_MODELS = ("hyperbola:1", "hyperbola:2", "hyperbola:4", "hyperbola:8", "poly:2", "poly:4", "poly:6", "poly:8",
                  "poly:10", "polyfourier:4,3", "spline:8,64")


def model_slug(model: str) -> str:
    """``spline:8,64`` -> ``spline-8_64`` (file names of the per-model results)."""
    return model.replace(":", "-").replace(",", "_")


def calibration_path(work: str | Path, scene: str, model: str, scale: float = 1.0) -> Path:
    """Where ``calibration_report`` keeps the CALIB.json of ``model`` on ``scene``'s training set (of
    resolution ``scale``)."""
    return Path(work) / f"{_tag(scene, scale)}.{model_slug(model)}.calib.json"


def _tag(scene: str, scale: float = 1.0) -> str:
    return scene.replace("/", "_") + ("" if scale == 1.0 else f"-s{scale:g}")


def _fmt(v, nd=3):
    return "n/a" if v is None else f"{v:.{nd}f}"


def _command(scene: str, pairs: int, scale: float, work: str | None, models) -> str:
    c = ["mirrorlab report calibration --no-real"]
    if scene != "jud2014-compact":
        c.append(f"--scene {scene}")
    if pairs != 50:
        c.append(f"--pairs {pairs}")
    if scale != 1.0:
        c.append(f"--scale {scale:g}")
    if work is not None and work != "runs/calib":
        c.append(f"--work {work}")
    if models is not None and tuple(models) != tuple(DEFAULT_MODELS):
        c.append("--models '" + ";".join(models) + "'")
    return " ".join(c)


def _pred(v, nd=3) -> str:
    return "" if v is None else f" (pred {v:.{nd}f})"


# -- the rendered table ---------------------------------------------------------------------------------

#: the keys of a table row a score gives (absent when the calibration failed), in the table's order
_SCORE_KEYS = ("test_px", "n_test", "test_all_px", "n_test_all", "test_rejected", "triangulation_mm", "test_px_predicted",
               "triangulation_predicted_mm", "mirrors")


@dataclass(frozen=True)
class ModelRow:
    """One model's row of the rendered table: the calibration's figures (px, s) and, where it converged, the
    score's on the test set (``scored``: test px, triangulation mm, the per-mirror surface errors, by the
    table's keys); ``seconds``: calibration and score."""

    model: str
    paper_px: float | None
    converged: bool
    reason: str | None
    train_px: float | None
    train_all_px: float | None
    rejected: int
    n_train: int | None
    solve_s: float | None
    seconds: float | None
    scored: Mapping[str, Any] | None = None

    @property
    def test_px(self) -> float | None:
        return (self.scored or {}).get("test_px")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ModelRow":
        scored = {k: d[k] for k in _SCORE_KEYS if k in d}
        return cls(d["model"], d.get("paper_px"), d["converged"], d.get("reason"), d.get("train_px"), d.get("train_all_px"),
                   d["rejected"], d.get("n_train"), d.get("solve_s"), d.get("seconds"), scored or None)

    def to_dict(self) -> dict[str, Any]:
        return {"model": self.model, "paper_px": self.paper_px, "converged": self.converged, "reason": self.reason,
                "train_px": self.train_px, "train_all_px": self.train_all_px, "rejected": self.rejected,
                "n_train": self.n_train, "solve_s": self.solve_s, **(self.scored or {}), "seconds": self.seconds}


@dataclass(frozen=True)
class RenderedWith:
    """What a training set was rendered with (from its manifest): its config hash, each mirror's deformation
    spec and manufacturing class, each camera's lens (None: pinhole)."""

    dataset: str
    config_hash: str | None
    mirrors: Mapping[str, Mapping[str, Any]]
    lenses: Mapping[str, Any]

    @classmethod
    def of(cls, train: Path) -> "RenderedWith":
        m = json.loads((train / "manifest.json").read_text())
        rig = m.get("rig") or {}
        return cls(str(train), m.get("config_hash"),
                   {n: {"manufacturing": v.get("manufacturing"), "deformation": v.get("deformation")}
                    for n, v in (rig.get("mirrors") or {}).items()},
                   {n: v.get("lens") for n, v in (rig.get("cameras") or {}).items()})

    def to_dict(self) -> dict[str, Any]:
        return {"dataset": self.dataset, "config_hash": self.config_hash, "mirrors": dict(self.mirrors),
                "lenses": dict(self.lenses)}


@dataclass(frozen=True)
class CalibrationReport(DocumentResult):
    """The rendered table (``SCENE[-sSCALE].table.json`` is :meth:`to_dict`: the rows of this run merged with
    those kept from the previous table); ``rows``: this run's models."""

    scene: str
    pairs: int
    scale: float
    rows: tuple[ModelRow, ...]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CalibrationReport":
        return cls(d["scene"], int(d["pairs"]), float(d.get("scale", 1.0)),
                   tuple(ModelRow.from_dict(r) for r in d.get("rows", [])), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report calibration`` prints for the rendered table: each model's test and train RMS."""
        return [f"{r.model}: test {r.test_px} px, train {r.train_px} px" for r in self.rows]


def calibration_report(out_dir: str | Path = "results/calibration", work_dir: str | Path = "runs/calib", *,
                       scene: str = "jud2014-compact", pairs: int = 50, models: Sequence[str] = DEFAULT_MODELS,
                       train_seed: int = 101, test_seed: int = 202, reg_weight: float = DEFAULT_REG,
                       echo: Callable[[str], None] | None = None, scale: float = 1.0) -> CalibrationReport:
    """Render ``scene``'s train and test sets (``pairs`` each, if missing), calibrate every model on the train
    set and score it on the test set; write ``out_dir/SCENE[-sSCALE].table.{md,json}`` (after each model) and
    each score's plots.  Rows of models not run this time are kept from the previous table of the same scale
    and pairs (one model can be redone alone); another resolution writes its own table, beside."""
    from ..render.dataset import render_dataset
    from ..scene.scene import load_scene

    say = echo or (lambda m: None)
    out, work = Path(out_dir), Path(work_dir)
    out.mkdir(parents=True, exist_ok=True)
    stag = _tag(scene, scale)            # the datasets and calibrations of another resolution sit beside
    train, test = work / f"{stag}-train", work / f"{stag}-test"
    for d, seed in ((train, train_seed), (test, test_seed)):
        say(f"dataset {d} ({pairs} pairs, seed {seed}, scale {scale:g})")
        render_dataset(load_scene(scene).with_reference_placement(), d, pairs=pairs, seed=seed, maps=False, echo=say,
                       scale=scale)
    old = _previous_rows(out / f"{stag}.table.json", pairs, scale)
    order = list(DEFAULT_MODELS) + [m for m in models if m not in DEFAULT_MODELS]
    rows: list[ModelRow] = []
    doc: dict[str, Any] = {}
    for model in models:
        row = _model_row(model, scene, train, test, work=work, out=out, stag=stag, reg_weight=reg_weight, say=say)
        rows.append(row)
        old[model] = row.to_dict()
        merged = sorted(old.values(), key=lambda r: order.index(r["model"]) if r["model"] in order else len(order))
        doc = {"scene": scene, "pairs": pairs, "scale": scale, "rendered_with": RenderedWith.of(train).to_dict(),
               "rows": merged}
        (out / f"{stag}.table.json").write_text(json.dumps(doc, indent=1) + "\n")
        (out / f"{stag}.table.md").write_text(_table_md(doc, reg_weight, _command(scene, pairs, scale, str(work), models)))
    return CalibrationReport(scene, pairs, scale, tuple(rows), doc)


def _previous_rows(path: Path, pairs: int, scale: float) -> dict[str, dict[str, Any]]:
    """The rows of the previous table at ``path`` by model, if it was made with the same pairs and scale."""
    old_doc = json.loads(path.read_text()) if path.exists() else {}
    same = old_doc.get("pairs") == pairs and float(old_doc.get("scale", 1.0)) == scale
    return {r["model"]: r for r in old_doc.get("rows", [])} if same else {}


def _model_row(model: str, scene: str, train: Path, test: Path, *, work: Path, out: Path, stag: str, reg_weight: float,
               say: Callable[[str], None]) -> ModelRow:
    """Calibrate ``model`` on ``train`` into ``work/STAG.MODEL.calib.json`` (:func:`calibration_path`); where it
    converged, score it on ``test`` (the score beside it) and copy the score's plots to ``out/STAG.MODEL.*.png``."""
    from ..calibrate.dataset import CalibrateSettings, calibrate_dataset
    from ..score import score_calibration

    t0 = time.perf_counter()
    safe = model_slug(model)
    cal_p, sc_p = work / f"{stag}.{safe}.calib.json", work / f"{stag}.{safe}.score.json"
    say(f"calibrate {model}")
    cal = calibrate_dataset(train, model, cal_p, settings=CalibrateSettings(reg_weight=reg_weight), echo=say)
    scored = None
    if cal.ok:
        say(f"score {model}")
        s = score_calibration(cal_p, test, sc_p, echo=say)
        sd = s.to_dict()
        scored = {"test_px": s.test_reprojection_rms_px, "n_test": sd["n_test_points"],
                  "test_all_px": s.test_reprojection_rms_all_px, "n_test_all": sd["n_test_points_all"],
                  "test_rejected": sd["test_rejected"], "triangulation_mm": s.triangulation_rms_mm,
                  "test_px_predicted": sd.get("test_reprojection_rms_predicted_px"),
                  "triangulation_predicted_mm": sd.get("triangulation_rms_predicted_mm"), "mirrors": sd["mirrors"]}
        for suffix in (".residuals.png", ".surface.png"):
            src = sc_p.with_name(sc_p.stem + suffix)
            if src.exists():
                shutil.copy(src, out / f"{stag}.{safe}{suffix}")
    paper = JUD_TABLE1.get(model) if scene.startswith("jud2014") else None   # Table 1 is Jud's rig only
    return ModelRow(model, paper, cal.converged, cal.reason, cal.train_reprojection_rms_px, cal.train_reprojection_rms_all_px,
                    cal.n_rejected, cal.n_points, cal.solve_s, time.perf_counter() - t0, scored)


def _mirror_cells(e: Mapping[str, Any] | None) -> list[str]:
    """A row's two cells of one mirror: height rms / max (piston, shape; predicted) and normals."""
    if not e:
        return ["n/a", "n/a"]
    return [f"{e['height_rms_um']:.1f} / {e['height_max_um']:.1f}"
            + (f" (piston {e['piston_um']:+.0f}, shape {e['shape_rms_um']:.1f})" if "piston_um" in e else "")
            + _pred(e.get("height_rms_predicted_um"), 1),
            f"{e['normal_rms_mrad']:.2f}"]


def _table_md(doc: Mapping[str, Any], reg_weight: float, command: str) -> str:
    """``table.md`` from its JSON document, the spline weight and the command that redoes it."""
    scene, pairs, scale, rows = doc["scene"], doc["pairs"], doc["scale"], doc["rows"]
    names = sorted({n for r in rows for n in (r.get("mirrors") or {})})
    res = "full resolution" if scale == 1.0 else f"resolution x {scale:g}"
    lines = [f"# Calibration on renders: {scene}, {pairs} training and {pairs} test image pairs"
             + ("" if scale == 1.0 else f", {res}"),
             "",
             "Regenerate: `" + command + "` (renders the two sets if missing, then "
             "calibrates and scores every model; see mirrorlab/reports/calibration.py).  The scene's deformation (its mirrors' manufacturing classes) and assembly "
             f"errors on, {res}, corners detected (never the renderer's).  `(pred X)`: the calibration's own predicted "
             "figure (its covariance: noise from the residuals and the pose prior's pull; SCORE.json `_predicted`).  Test reprojection: board poses "
             "re-estimated with the calibrated rig held fixed (Jud et al.'s protocol).  Paper: Jud et al. Table 1, "
             "real images of the compact rig (n/a for other rigs).  Surface errors: calibrated minus true height over the radii the test corners use, after "
             "removing one rigid transform of the whole rig (the gauge; see SCORE.json).  `train all` includes the "
             "corners rejected as outliers (`rejected`: train outliers); `test all` likewise on the test set.",
             "",
             "| model | paper test (px) | test (px) | test all (px) | train (px) | train all (px) | rejected | triangulation (mm) | "
             + " | ".join(f"{n} height rms / max (um) | {n} normals (mrad)" for n in names) + " | solve (s) | converged |",
             "|---|---|---|---|---|---|---|---|" + "---|---|" * len(names) + "---|---|"]
    for r in rows:
        ms = r.get("mirrors") or {}
        cells = [c for n in names for c in _mirror_cells(ms.get(n))]
        lines.append(f"| {r['model']} | {_fmt(r['paper_px'], 2)} | {_fmt(r.get('test_px'))}{_pred(r.get('test_px_predicted'))} | "
                     f"{_fmt(r.get('test_all_px'))} | {_fmt(r.get('train_px'))} | "
                     f"{_fmt(r.get('train_all_px'))} | {r['rejected']} | {_fmt(r.get('triangulation_mm'))}"
                     f"{_pred(r.get('triangulation_predicted_mm'))} | "
                     + " | ".join(cells) + f" | {r['solve_s']:.0f} | {'yes' if r['converged'] else 'no: ' + r['reason']} |")
    lines += ["", f"Spline smoothness weight: {reg_weight} (1/mm).  Rig pose prior: the CAD rig with the scene's assembly "
              "tolerance (see CALIB.json data.rig_pose_prior_sigma)."]
    return "\n".join(lines) + "\n"


# -- the real image sets ------------------------------------------------------------------------------

REAL_MODELS = ("hyperbola:1", "hyperbola:4", "poly:4", "poly:6", "polyfourier:4,2", "spline:8,16")

#: the shared real sets: (name, pattern, square (mm), corners file or None for mirrorlab's detection, reference)
REAL_SETS = (("ocamcalib_VMRImage", (6, 7), 30.0, "corners_ocam_subpixel.npz", "ocam"),
             ("ocamcalib_VMRImage", (6, 7), 30.0, None, "ocam"),
             ("opencv_gsoc_omnidir_images", (6, 9), 80.0, None, "opencv"))


@dataclass(frozen=True)
class RealRow:
    """One single-mirror calibration of a real set (``image_set``, on ``corners``: a corners file or
    ``detected``): RMS (px) over all corners and over those kept, their counts, the images used, the held focal
    length (px), the verdict of its plausibility check, its time (s)."""

    image_set: str
    corners: str
    model: str
    rms_all_px: float | None
    rms_px: float | None
    n_all: int | None
    n: int | None
    images: int
    converged: bool
    reason: str | None
    verdict: str
    focal_px: float | None
    seconds: float

    @classmethod
    def of(cls, image_set: str, corners: str, model: str, r, seconds: float) -> "RealRow":
        """The row of calibration ``r`` (a single-mirror :class:`~mirrorlab.calibrate.calibration.Calibration`)."""
        from ..calibrate.verdict import verdict_line

        return cls(image_set, corners, model, r.rms_all_px, r.rms_px, r.n_points_all, r.n_points, len(r.images_used),
                   r.converged, r.reason, verdict_line(r.document.get("plausibility"), implausible="implausible"),
                   (r.document.get("held_fixed") or {}).get("focal_px"), seconds)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RealRow":
        return cls(d["set"], *(d[f.name] for f in dataclasses.fields(cls)[1:]))

    def to_dict(self) -> dict[str, Any]:
        return {"set": self.image_set, **{f.name: getattr(self, f.name) for f in dataclasses.fields(self)[1:]}}

    def summary_line(self) -> str:
        return (f"{self.image_set} ({self.corners}) {self.model}: rms all "
                + (f"{self.rms_all_px:.4f} px ({self.n_all} corners)" if self.rms_all_px is not None else "n/a")
                + f"; {self.verdict}")


@dataclass(frozen=True)
class ToolboxComparison:
    """mirrorlab's detected corners of VMRImage against the toolbox's (nearest neighbour per toolbox corner,
    image by image: px), the best model's RMS on each (px) and the best own-corner model held fixed on the
    toolbox's corners (px, None where it could not be fitted)."""

    own_model_on_toolbox_corners_px: float | None
    n_matched: int
    median_px: float
    rms_px: float
    max_px: float
    best_own: str | None
    best_own_rms: float
    best_toolbox: str | None
    best_toolbox_rms: float
    ratio_pct: float

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class OcamExportCheck:
    """An OCamCalib export (``file``, of ``calib``; its fit residual against the non-central model, px) against
    OCamCalib's published model at the toolbox corners, after the best rotation between the frames (deg):
    direction RMS (mrad), pixel RMS and max through the exported world2cam, and the direction RMS with the
    reference's centre row and column swapped (mrad); ``model``: the calibration's model, where known."""

    calib: str
    file: str
    fit_rms_px: float
    rotation_deg: float
    angle_rms_mrad: float
    px_rms: float
    px_max: float
    swapped_angle_rms_mrad: float
    model: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class RealReport(DocumentResult):
    """The real-image calibrations (``real.json`` is :meth:`to_dict`): every set and model, the peer (OpenCV's
    omnidir) on the same corners, the own detection against the toolbox's and the OCamCalib export check."""

    rows: tuple[RealRow, ...]
    peers: tuple[Mapping[str, Any], ...]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "RealReport":
        return cls(tuple(RealRow.from_dict(r) for r in d["rows"]), tuple(dict(p) for p in d["peer"]), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report calibration`` prints for the real sets: each calibration, then each peer."""
        return [r.summary_line() for r in self.rows] + [
            f"{p['set']} ({p['corners']}) {p['method']}: " + (f"{p['rms_px']:.4f} px ({p['n_points']} corners)"
                                                             if p["ok"] else p["reason"]) for p in self.peers]


def _real_dir(real_dir: str | Path | None) -> Path:
    from ..errors import InputError

    real = Path(real_dir) if real_dir else Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"
    if not real.exists():
        raise InputError("real image sets not found (expected ../shared/data/real beside the checkout)", source=str(real))
    return real


def real_report(out_dir: str | Path = "results/calibration", real_dir: str | Path | None = None, *,
                models: Sequence[str] = REAL_MODELS, echo: Callable[[str], None] | None = None) -> RealReport:
    """Single-mirror calibrations of the shared real image sets, every model, beside the toolbox references
    and, on the same corners, OpenCV's omnidir calibration (:mod:`mirrorlab.calibrate.peer`); writes
    ``real.md`` and ``real.json``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    real = _real_dir(real_dir)
    say = echo or (lambda m: None)
    ref = json.loads((real / "ocamcalib_VMRImage" / "REFERENCE_ocamcalib_urban.json").read_text())["cases"]
    rows: list[RealRow] = []
    peers: list[dict[str, Any]] = []
    docs: dict[tuple[str, str, str], Any] = {}
    for entry in REAL_SETS:
        peer = _calibrate_set(real, entry, models, out, rows, docs, say)
        if peer is not None:
            peers.append(peer)
    cross = _detection_against_toolbox(real / "ocamcalib_VMRImage", docs, models)
    exp = _export_check(real, out, rows, say)
    lines = _real_rows_md(rows, ref) + _peers_md(rows, peers) + _cross_md(cross) + _export_md(exp)
    (out / "real.md").write_text("\n".join(lines) + "\n")
    doc = {"rows": [r.to_dict() for r in rows], "peer": peers, "detection_vs_toolbox": None if cross is None else cross.to_dict(),
           "ocamcalib_export": None if exp is None else exp.to_dict()}
    (out / "real.json").write_text(json.dumps(doc, indent=1) + "\n")
    return RealReport(tuple(rows), tuple(peers), doc)


def _calibrate_set(real: Path, entry: tuple, models: Sequence[str], out: Path, rows: list[RealRow],
                   docs: dict[tuple[str, str, str], Any], say: Callable[[str], None]) -> dict[str, Any] | None:
    """Every model on one of :data:`REAL_SETS` (into ``rows`` and ``docs``); the peer's row on the corners the
    calibrations used (the first model's: every model gets the same ones), None where there is none."""
    from ..calibrate.peer import omnidir_peer
    from ..calibrate.single import calibrate_single

    name, pattern, square, corners, kind = entry
    d = real / name
    src = corners or "detected"
    tag = "opencv" if kind == "opencv" else ("ocamcalib" if corners else "ocamcalib.detected")
    for model in models:
        t0 = time.perf_counter()
        r = calibrate_single(d, pattern, square, model, out / f"real.{tag}.{model_slug(model)}.json",
                             corners=None if corners is None else d / corners)
        row = RealRow.of(name, src, model, r, time.perf_counter() - t0)
        rows.append(row)
        docs[(name, src, model)] = r
        say(f"{name} ({src}) {model}: {_fmt(row.rms_all_px)} px, {row.verdict}")
    cal = docs[(name, src, models[0])]
    o = cal.observations()
    if o is None or not cal.ok:
        return None
    K = cal.rig.intrinsics[0]
    pr = omnidir_peer(o, (K.width, K.height))
    say(f"{name} ({src}) cv2.omnidir: {_fmt(pr.rms_px)} px over {pr.n_points} of {pr.n_points_given}")
    return {"set": name, "corners": src, **pr.to_dict()}


def _export_check(real: Path, out: Path, rows: Sequence[RealRow], say: Callable[[str], None]) -> OcamExportCheck | None:
    """The OCamCalib export of the best converged model on the toolbox's corners, against OCamCalib's own
    calibration; None (said) where it cannot be made."""
    import numpy as np

    from ..errors import InputError

    tool_rows = [r for r in rows if r.image_set == "ocamcalib_VMRImage" and r.corners != "detected" and r.converged]
    if not tool_rows:
        return None
    b = min(tool_rows, key=lambda r: r.rms_all_px)
    try:
        exp = _export_against_ocamcalib(real / "ocamcalib_VMRImage", out / f"real.ocamcalib.{model_slug(b.model)}.json",
                                        out / f"real.ocamcalib.{model_slug(b.model)}.calib_results.txt")
    except (InputError, ValueError, np.linalg.LinAlgError) as e:
        say(f"OCamCalib export check not made: {e}")
        return None
    return dataclasses.replace(exp, model=b.model)


def _real_rows_md(rows: Sequence[RealRow], ref: Mapping[str, Any]) -> list[str]:
    lines = ["# Real single-mirror catadioptric cameras", "",
             "Regenerate: `mirrorlab report calibration --real-only`.  Same non-central model and solver as the rig "
             "calibration (one mirror, camera tilt and decentre, principal point; camera distance held, focal length "
             "chosen by the start search and held, see mirrorlab/calibrate/single.py).  RMS: per-point Euclidean over "
             "all corners (`all`) and over the corners kept after outlier rejection (`kept`).  `verdict`: the "
             "calibration's plausibility check (converged = the solver converged and the result is plausible).  "
             "The peer: OpenCV's omnidir calibration (`cv2.omnidir.calibrate`, Mei's unified model, default start, no "
             "flags) on the same corners, RMS per point over the images it kept.  Times on this machine (2 cores, "
             "shared); mirrorlab's include its start search and every stage.", "",
             "| set | corners | model | rms all (px) | rms kept (px) | points (all / kept) | images | f (px) | verdict | s | reference |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        refs = (f"OCamCalib {ref['ocamcalib_subpixel']['rms_per_point_px']:.3f}; Urban BA "
                f"{ref['urban_BA_subpixel']['rms_per_point_px']:.3f}" if r.image_set.startswith("ocam") and
                r.corners != "detected" else "-")
        lines.append(f"| {r.image_set} | {r.corners} | {r.model} | {_fmt(r.rms_all_px)} | {_fmt(r.rms_px)} | "
                     f"{r.n_all} / {r.n} | {r.images} | {_fmt(r.focal_px, 0)} | {r.verdict} | "
                     f"{r.seconds:.0f} | {refs} |")
    return lines


def _peers_md(rows: Sequence[RealRow], peers: Sequence[Mapping[str, Any]]) -> list[str]:
    lines = ["", "## The peer on the same corners", "",
             "| set | corners | method | rms (px) | points (used / given) | images (used / given) | s | best mirrorlab model (rms all px) |",
             "|---|---|---|---|---|---|---|---|"]
    for p in peers:
        mine = [r for r in rows if r.image_set == p["set"] and r.corners == p["corners"] and r.converged]
        best = min(mine, key=lambda r: r.rms_all_px) if mine else None
        lines.append(f"| {p['set']} | {p['corners']} | {p['method']} | {_fmt(p['rms_px'])} | {p['n_points']} / "
                     f"{p['n_points_given']} | {p['n_images']} / {p['n_images_given']} | {p['seconds']:.2f} | "
                     + (f"{best.model} ({best.rms_all_px:.3f})" if best else "none converged") + " |")
    return lines


def _cross_md(cross: ToolboxComparison | None) -> list[str]:
    if not cross:
        return []
    return ["", "## Own detection against the toolbox's corners (VMRImage)", "",
            f"mirrorlab's detection (findChessboardCornersSB) against the toolbox's sub-pixel corners: "
            f"{cross.n_matched} corners matched, distance median {cross.median_px:.3f} px, rms "
            f"{cross.rms_px:.3f} px, max {cross.max_px:.3f} px.  Best model on each: own corners "
            f"{cross.best_own} {cross.best_own_rms:.3f} px, toolbox corners {cross.best_toolbox} "
            f"{cross.best_toolbox_rms:.3f} px ({cross.ratio_pct:+.1f} %): the own corners are the less "
            f"noisy, so a model fits them closer.  The own-corner {cross.best_own} held fixed on the "
            f"toolbox's corners (board poses re-estimated): "
            + (f"{cross.own_model_on_toolbox_corners_px:.3f} px" if cross.own_model_on_toolbox_corners_px
               is not None else "n/a") + ".", ""]


def _export_md(exp: OcamExportCheck | None) -> list[str]:
    if not exp:
        return []
    return ["## The OCamCalib export against OCamCalib's own calibration (VMRImage)", "",
            f"`mirrorlab export {exp.calib} --format ocamcalib` ({exp.model}, toolbox corners) gives "
            f"`{exp.file}`; its fit residual against the non-central model: {exp.fit_rms_px:.3f} px rms "
            f"at infinity over the corners' radii.  Its cam2world against OCamCalib's published model "
            f"(REFERENCE_ocamcalib_urban.json, subpixel run) at the 420 toolbox corners, after the best rotation "
            f"between the two frames ({exp.rotation_deg:.2f} deg): {exp.angle_rms_mrad:.1f} mrad rms, "
            f"{exp.px_rms:.2f} px rms (max {exp.px_max:.2f}) through the exported world2cam.  Two "
            f"calibrations of the same corners, each within 0.4 px of them, differ by this much where the "
            f"board poses absorb the difference; with the centre's row and column swapped (a wrong reading of "
            f"the format) the same comparison gives {exp.swapped_angle_rms_mrad:.0f} mrad.", ""]


def ocamcalib_reference_model(d: Path):
    """OCamCalib's published calibration of VMRImage (subpixel corners) as an :class:`OcamModel`."""
    from ..calibrate.export import OcamModel

    ref = json.loads((d / "REFERENCE_ocamcalib_urban.json").read_text())["cases"]["ocamcalib_subpixel"]
    c, dd, e = ref["affine_c_d_e"]
    return OcamModel(tuple(ref["ss_taylor_coeffs"]), (0.0,), ref["center_row_0based"], ref["center_col_0based"], c, dd, e,
                     768, 1024)


def _export_against_ocamcalib(d: Path, calib: Path, out_file: Path) -> OcamExportCheck:
    """Export ``calib`` as OCamCalib and compare its cam2world with OCamCalib's published model at the toolbox
    corners, after the best rotation between the frames (Kabsch); also with the reference's centre swapped."""
    import numpy as np

    from ..calibrate.export import OcamModel, export_calibration, ocam_cam2world, ocam_world2cam, read_ocamcalib
    from ..calibrate.single import load_corners_npz

    rep, = export_calibration(calib, "ocamcalib", out_file)
    ours = read_ocamcalib(out_file)
    theirs = ocamcalib_reference_model(d)
    _, cxy, _ = load_corners_npz(d / "corners_ocam_subpixel.npz")
    px = cxy.reshape(-1, 2)
    B = ocam_cam2world(ours, px)

    def aligned(m):
        A = ocam_cam2world(m, px)
        U, _, Vt = np.linalg.svd(B.T @ A)
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
        Ar = A @ R.T
        return Ar, R, np.arccos(np.clip((Ar * B).sum(1), -1, 1))

    Ar, R, ang = aligned(theirs)
    e = np.linalg.norm(ocam_world2cam(ours, Ar) - px, axis=1)
    sw = OcamModel(theirs.ss, (0.0,), theirs.yc_col, theirs.xc_row, theirs.c, theirs.d, theirs.e, 768, 1024)
    _, _, ang_sw = aligned(sw)
    return OcamExportCheck(str(calib), str(out_file), rep.residual["infinity"].rms_px,
                           float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))),
                           float(1e3 * np.sqrt(np.mean(ang ** 2))), float(np.sqrt(np.mean(e ** 2))), float(e.max()),
                           float(1e3 * np.sqrt(np.mean(ang_sw ** 2))))


def _detection_against_toolbox(d: Path, docs: dict, models) -> ToolboxComparison | None:
    """How far mirrorlab's detected corners are from the toolbox's (nearest neighbour per toolbox corner,
    image by image), and the best model's RMS on each."""
    import numpy as np

    from ..calibrate.single import load_corners_npz

    own = [docs.get(("ocamcalib_VMRImage", "detected", m)) for m in models]
    tool = [docs.get(("ocamcalib_VMRImage", "corners_ocam_subpixel.npz", m)) for m in models]
    o = own[0].observations() if own[0] is not None else None
    if o is None:
        return None
    names, cxy, board_xy = load_corners_npz(d / "corners_ocam_subpixel.npz")
    dist = []
    for i, n in enumerate(names):
        if n not in o.frame_labels:
            continue
        mine = o.px[o.frame == o.frame_labels.index(n)]
        dist.append(np.linalg.norm(cxy[i][:, None, :] - mine[None], axis=2).min(1))
    if not dist:
        return None
    dist = np.concatenate(dist)

    def best(ds):
        ok = [(m, x.rms_all_px) for m, x in zip(models, ds) if x is not None and x.converged and x.rms_all_px]
        return min(ok, key=lambda t: t[1]) if ok else (None, float("nan"))
    bo, bt = best(own), best(tool)
    on_tool = _model_on_corners(own[list(models).index(bo[0])], names, cxy, board_xy) if bo[0] else None
    return ToolboxComparison(on_tool, int(dist.size), float(np.median(dist)), float(np.sqrt(np.mean(dist ** 2))),
                             float(dist.max()), bo[0], bo[1], bt[0], bt[1], 100.0 * (bo[1] / bt[1] - 1.0))


def _model_on_corners(cal, names, cxy, board_xy) -> float | None:
    """RMS (px, per point, all corners) of a single-mirror calibration's model held fixed on other corners of
    the same images, with only the board poses re-estimated (from the detections, then least squares)."""
    import numpy as np

    from ..calibrate.problem import Layout, Observations
    from ..calibrate.setup import init_board_poses
    from ..calibrate.solver import SolveOptions, solve
    st = cal.require_ok()
    K = cxy.shape[1]
    fr = np.repeat(np.arange(len(names)), K)
    obs = Observations(fr, np.zeros_like(fr), np.tile(np.arange(K), len(names)), cxy.reshape(-1, 2),
                       np.column_stack([board_xy, np.zeros(K)]), tuple(names))
    try:
        Tb, o2, failed = init_board_poses(st, obs, tuple(cal.document["pattern"]), fix_numbering=False)
        lay = Layout.build(st, o2.n_frames, surfaces=False, rig=False, board_centre=obs.board_points.mean(0))
        r = solve(st, Tb, o2, lay, SolveOptions(outlier_rounds=0))
    except (ValueError, np.linalg.LinAlgError):
        return None
    if failed or not np.isfinite(r.rms_px) or r.obs.n != obs.n:
        return None
    return float(r.rms_px)
