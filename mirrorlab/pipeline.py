"""The end-to-end job behind ``mirrorlab demo``: a run directory that can be redone.

Run directory layout::

    RUN/design.toml            the design as used (a copy, so the run does not depend on cad/)
    RUN/deformation.toml       the deformation spec with its seed (the demo scene's class, coarser grid)
    RUN/demo-class.toml        that class with a smooth coat: what the demo's renders use
    RUN/cad/<name>.{step,stl,json}
    RUN/deform/<name>.deform<seed>.{json,heightfield.exr,surface.ply,surface.stl,deviation.png}
    RUN/run.json               steps, status, timing, versions, headline numbers

and the later stages' files (render, calibrate, score, plan, depth: see the README).  Each step is a
``step_*`` function returning a typed value (what ``run.json`` records of it and what later steps read);
a step that fails is recorded with its reason in ``run.json``, and what earlier steps wrote stays.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping

from .errors import Failure
from .provenance import redo_command, versions
from .serialize import DocumentResult, write_json_atomic

if TYPE_CHECKING:
    from .cad.export import CadExport
    from .calibrate.calibration import Calibration
    from .dataset.format import Manifest
    from .deform.products import DeformationProducts
    from .design.mirror import MirrorDesign
    from .render.check import RenderCheck
    from .scene.scene import Scene
    from .score.score import ScoreSummary

__all__ = ["run_demo", "DemoRun", "DemoContext", "versions", "step_design", "step_cad", "step_deform", "step_render",
           "step_calibrate", "step_score", "step_plan", "step_depth"]

# demo sizes: small enough to finish in well under a minute on 2 cores
DEMO_TOLERANCE_MM = 0.005
DEMO_GRID = (192, 512)
DEMO_MESH = (128, 512)
DEMO_SCENE = "jud2014-compact"


def _demo_scene(run: Path):
    """The demo's scene: the compact rig rendered clean, with pinhole cameras and a smooth chrome coat
    on the same surface (the scene's manufacturing class with coat roughness 0, written to
    ``RUN/demo-class.toml``), because at the demo's half scale the default f/2.5 lens and rough
    chrome leave too few detectable boards for a calibration (measured: one of four); and a larger
    board (:data:`DEMO_BOARD`), the most corners a render can carry at the demo's size."""
    import dataclasses

    from .deform.manufacturing import write_smooth_coat_copy
    from .scene.scene import load_scene

    sc = load_scene(DEMO_SCENE).with_pinhole_cameras()
    path = write_smooth_coat_copy(sc.deformation_spec_path(), run / "demo-class.toml",
                                  "mirrorlab demo (sharp images at half scale)")
    cols, rows, square = DEMO_BOARD
    board = dataclasses.replace(sc.world.board, cols=cols, rows=rows, square_mm=square)
    return dataclasses.replace(sc, deformation=dataclasses.replace(sc.deformation, spec=str(path.resolve())),
                               world=dataclasses.replace(sc.world, board=board))


# The demo's protocol, chosen with the planner and renders (`mirrorlab plan` on the demo scene, seed 0,
# scale 0.5; measured with `mirrorlab demo`): a spline is needed against the printed surface
# (hyperbola:1 on 4 boards: test 2.33 px, 18.4 % depth), and a spline needs boards all around the
# mirror: 12 pairs of the near-to-far protocol with a 9 x 6 board of 20 mm squares (planned test 0.148 px;
# 7 x 5 squares: 0.173 px; spline:8,32 0.29-0.59 px; measured 0.380 px)
DEMO_PAIRS = 12         # training pairs
DEMO_TEST_PAIRS = 3     # an independent test set for the score
DEMO_MODEL = "spline:8,16"
DEMO_SCALE = 0.5
DEMO_BOARD = (9, 6, 20.0)   # columns, rows, square (mm) of the demo's board (the scene's: 7 x 5)


@dataclass(frozen=True)
class DemoContext:
    """What every step of the demo reads: the run directory, the design asked for, the deformation seed and where
    progress messages go."""

    run: Path
    design: str
    seed: int
    say: Callable[[str], None]


@dataclass(frozen=True)
class DesignStep:
    """The design used, saved as ``design.toml``."""

    design: MirrorDesign

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.design.name, "file": "design.toml"}


def step_design(ctx: DemoContext) -> DesignStep:
    from .design import load_design

    d = load_design(ctx.design)
    d.save(ctx.run / "design.toml")
    return DesignStep(d)


@dataclass(frozen=True)
class CadStep:
    """The design's CAD export into ``cad/`` (:class:`~mirrorlab.cad.export.CadExport`)."""

    export: CadExport

    def to_dict(self) -> dict[str, Any]:
        e = self.export
        return {"dir": "cad", "triangles": e.triangles, "watertight": e.watertight,
                "volume_error_percent": e.volume_error_percent, "stl_facet_max_sag_error_um": e.facet_max_sag_error_um,
                "seconds": e.seconds}


def step_cad(ctx: DemoContext, design: DesignStep) -> CadStep:
    from .cad import export_design

    return CadStep(export_design(design.design, ctx.run / "cad", tolerance=DEMO_TOLERANCE_MM, progress=ctx.say))


@dataclass(frozen=True)
class DeformStep:
    """The deformation's files in ``deform/`` (:class:`~mirrorlab.deform.products.DeformationProducts`)."""

    products: DeformationProducts

    def to_dict(self) -> dict[str, Any]:
        p = self.products
        return {"dir": "deform", "files": dict(p.files), "stats": dict(p.stats), "warnings": list(p.warnings)}


def step_deform(ctx: DemoContext, design: DesignStep) -> DeformStep:
    """The demo scene's manufacturing class (the surface its render uses), on the demo's coarser grid."""
    from .deform import Deformation
    from .deform.manufacturing import load_deformation_spec
    from .deform.products import write_deformation_products
    from .scene.scene import load_scene

    spec = load_deformation_spec(str(load_scene(DEMO_SCENE).deformation_spec_path()), ctx.seed,
                                 **{"grid.n_r": DEMO_GRID[0], "grid.n_phi": DEMO_GRID[1]})
    spec.save(ctx.run / "deformation.toml")
    return DeformStep(write_deformation_products(Deformation(design.design, spec), ctx.run / "deform",
                                                 mesh_resolution=DEMO_MESH))


@dataclass(frozen=True)
class RenderStep:
    """The training set rendered into ``render/`` from the demo's ``scene``: its manifest and its corner check."""

    scene: Scene
    manifest: Manifest
    check: RenderCheck

    @property
    def views(self) -> int:
        return sum(len(f.views) for f in self.manifest.frames)

    def to_dict(self) -> dict[str, Any]:
        m = self.manifest
        return {"dir": "render", "scene": DEMO_SCENE, "frames": len(m.frames), "scale": DEMO_SCALE,
                "views": self.views, "variant": m.variant["variant"], "corner_check": self.check.overall.to_dict()}


def step_render(ctx: DemoContext) -> RenderStep:
    from .render.check import check_dataset
    from .render.dataset import render_dataset

    scene = _demo_scene(ctx.run)
    # no depth/region maps for the training set: the calibration needs images and corners only
    m = render_dataset(scene, ctx.run / "render", pairs=DEMO_PAIRS, scale=DEMO_SCALE, deform_seed=ctx.seed,
                       progress=False, echo=ctx.say, maps=False)
    return RenderStep(scene, m, check_dataset(ctx.run / "render"))


@dataclass(frozen=True)
class CalibrateStep:
    """The calibration ``calib.json`` on the training set (and the independent test set rendered for the score)."""

    calibration: Calibration

    def to_dict(self) -> dict[str, Any]:
        c = self.calibration
        return {"file": "calib.json", "model": DEMO_MODEL, "converged": c.converged, "reason": c.reason,
                "train_reprojection_rms_px": c.train_reprojection_rms_px, "test_dataset": "render-test"}


def step_calibrate(ctx: DemoContext, render: RenderStep) -> CalibrateStep:
    from .calibrate.dataset import calibrate_dataset
    from .render.dataset import render_dataset

    sc_seed = render.manifest.settings.seed
    render_dataset(render.scene, ctx.run / "render-test", pairs=DEMO_TEST_PAIRS, scale=DEMO_SCALE, deform_seed=ctx.seed,
                   seed=sc_seed + 1000, progress=False, echo=ctx.say)
    return CalibrateStep(calibrate_dataset(ctx.run / "render", DEMO_MODEL, ctx.run / "calib.json", echo=ctx.say, plot=True))


@dataclass(frozen=True)
class ScoreStep:
    """The calibration's score ``score.json`` on the test set, beside what its covariance predicts."""

    score: ScoreSummary

    def to_dict(self) -> dict[str, Any]:
        s = self.score
        return {"file": "score.json", "test_reprojection_rms_px": s.test_reprojection_rms_px,
                "triangulation_rms_mm": s.triangulation_rms_mm,
                "height_rms_um": {n: e.height_rms_um for n, e in s.mirrors.items()},
                # what the calibration's own covariance predicts for the same figures (model error not included)
                "test_reprojection_rms_predicted_px": s.document.get("test_reprojection_rms_predicted_px"),
                "triangulation_rms_predicted_mm": s.document.get("triangulation_rms_predicted_mm"),
                "height_rms_predicted_um": {n: e.get("height_rms_predicted_um") for n, e in s.document["mirrors"].items()}}


def step_score(ctx: DemoContext) -> ScoreStep:
    from .score import score_calibration

    return ScoreStep(score_calibration(ctx.run / "calib.json", ctx.run / "render-test", ctx.run / "score.json",
                                       echo=ctx.say))


@dataclass(frozen=True)
class Measured:
    """A figure the render gave beside the one the planner predicted for the same protocol."""

    measured: float | None
    planned: float | None

    def to_dict(self) -> dict[str, float | None]:
        return {"measured": self.measured, "planned": self.planned}


@dataclass(frozen=True)
class PlanStep:
    """The planner's prediction ``plan.json`` for the demo's own protocol, each figure beside the render's."""

    seconds: float
    against_render: Mapping[str, Measured]

    def to_dict(self) -> dict[str, Any]:
        return {"file": "plan.json", "seconds": self.seconds,
                "against_render": {k: m.to_dict() for k, m in self.against_render.items()}}


def step_plan(ctx: DemoContext, render: RenderStep, score: ScoreStep) -> PlanStep:
    """What the planner predicts for this very protocol (same board draws, model, scale), beside what the render
    gave: the difference is model error and what the render adds to the detector noise."""
    from .calibrate.plan import PlanSettings, plan_calibration

    sc_seed = render.manifest.settings.seed
    p = plan_calibration(render.scene, PlanSettings(boards=DEMO_PAIRS, test_boards=DEMO_TEST_PAIRS, model=DEMO_MODEL,
                                                    seed=sc_seed, test_seed=sc_seed + 1000, scale=DEMO_SCALE))
    write_json_atomic(ctx.run / "plan.json", p.to_dict())
    h, s = p.headline(), score.score
    rows = {"test_reprojection_rms_px": Measured(s.test_reprojection_rms_px, h.test_reprojection_rms_predicted_px),
            "triangulation_rms_mm": Measured(s.triangulation_rms_mm, h.triangulation_rms_predicted_mm)}
    for n, e in s.mirrors.items():
        rows[f"{n}.height_rms_um"] = Measured(e.height_rms_um, h.mirrors[n].height_rms_um)
    for k, r in rows.items():
        m, pr = r.measured, r.planned
        ctx.say(f"planner against the render: {k} measured {m:.4g}, planned {pr:.4g}" if m is not None and pr is not None
                else f"planner against the render: {k} measured {m}, planned {pr}")
    return PlanStep(p.seconds, rows)


@dataclass(frozen=True)
class DepthFigures:
    """The depth of one test frame through one geometry, against the renderer's depth."""

    dir: str
    matched_fraction: float | None
    median_rel_error_pct: float | None
    p90_rel_error_pct: float | None
    time_per_frame_s: float

    def to_dict(self) -> dict[str, Any]:
        return {"dir": self.dir, "matched_fraction": self.matched_fraction,
                "median_rel_error_pct": self.median_rel_error_pct, "p90_rel_error_pct": self.p90_rel_error_pct,
                "time_per_frame_s": self.time_per_frame_s}


@dataclass(frozen=True)
class DepthStep:
    """Panoramas and vertical-disparity depth of the first test frame, through the calibration and the truth."""

    geometries: Mapping[str, DepthFigures]

    def to_dict(self) -> dict[str, Any]:
        return {n: d.to_dict() for n, d in self.geometries.items()}


def step_depth(ctx: DemoContext) -> DepthStep:
    from .dataset import open as open_dataset
    from .stereo.geometry import from_calibration, from_dataset
    from .stereo.run import default_spec, depth_frame

    run = ctx.run
    fdir = run / "render-test" / "frames" / "0000"
    out: dict[str, DepthFigures] = {}
    for name, g in (("calibration", from_calibration(run / "calib.json", run / "render-test" / "scene.json")),
                    ("truth", from_dataset(open_dataset(run / "render-test"), "truth"))):
        d = depth_frame([str(fdir)], run / "depth" / name, g, default_spec(g, 1024), echo=ctx.say)
        q = d.quality
        out[name] = DepthFigures(f"depth/{name}", q.matched_fraction if q else None,
                                 q.median_rel_error_pct if q else None, q.p90_rel_error_pct if q else None,
                                 d.timing_s["total"])
    return DepthStep(out)


def _r(v: float | None, nd: int) -> float | None:
    return None if v is None else round(v, nd)


@dataclass(frozen=True)
class DemoHeadline:
    """The headline numbers of a finished demo (``run.json``'s ``headline`` is :meth:`to_dict`), from its steps."""

    seed: int
    design: DesignStep
    cad: CadStep
    deform: DeformStep
    render: RenderStep
    calibrate: CalibrateStep
    score: ScoreStep
    plan: PlanStep
    depth: DepthStep

    def to_dict(self) -> dict[str, Any]:
        cad, st, s = self.cad.export, self.deform.products.stats, self.score.score
        check, depth = self.render.check.overall, self.depth.geometries
        return {
            "design": self.design.design.name,
            "stl_triangles": cad.triangles,
            "stl_watertight": cad.watertight,
            "stl_volume_error_percent": round(cad.volume_error_percent, 5),
            "stl_facet_max_sag_error_um": round(cad.facet_max_sag_error_um, 3),
            "deformation_seed": self.seed,
            "deviation_from_rotational_average_max_um": round(st["asym_max_abs_mm"] * 1000, 2),
            "deviation_plot": f"deform/{self.deform.products.files['deviation_plot']}",
            "render_dataset": "render/manifest.json",
            "render_views": self.render.views,
            "render_corner_check_mean_px": round(check.mean_px or float("nan"), 4),
            "render_corner_check_max_px": round(check.max_px or float("nan"), 4),
            "calibration_model": DEMO_MODEL,
            "train_reprojection_rms_px": round(self.calibrate.calibration.train_reprojection_rms_px, 4),
            "test_reprojection_rms_px": round(s.test_reprojection_rms_px, 4),
            "triangulation_rms_mm": _r(s.triangulation_rms_mm, 3),
            "height_rms_um": {n: round(e.height_rms_um, 2) for n, e in s.mirrors.items()},
            "planner_against_render": {k: {"measured": _r(m.measured, 4), "planned": _r(m.planned, 4)}
                                       for k, m in self.plan.against_render.items()},
            "depth_median_rel_error_pct": {n: _r(d.median_rel_error_pct, 2) for n, d in depth.items()},
            "depth_matched_fraction": {n: _r(d.matched_fraction, 3) for n, d in depth.items()},
        }


@dataclass(frozen=True)
class DemoRun(DocumentResult):
    """A demo's run directory (``run.json`` is :meth:`to_dict`): ``ok`` or ``failed``, its headline numbers (or the
    failed step), the command that redoes it, and the folder as the caller named it."""

    status: str
    headline: Mapping[str, Any]
    redo: str
    out_dir: str
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | os.PathLike | None = None) -> "DemoRun":
        """From ``run.json``'s document; ``out_dir``: the folder it is in (None: the one its redo command names)."""
        if out_dir is None:
            redo = shlex.split(str(d["redo"]))
            out_dir = redo[redo.index("--out") + 1]
        return cls(str(d["status"]), dict(d.get("headline") or {}), str(d["redo"]), os.fspath(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab demo`` prints: the headline as indented JSON, then the run directory and its redo command."""
        return json.dumps(dict(self.headline), indent=2).splitlines() + [
            f"run directory: {self.out_dir} (redo with: {self.redo})"]


class _StepFailed(Exception):
    """A step failed; it is recorded in ``run.json``."""


class _Steps:
    """Runs the demo's steps in order, recording each (``ok``, seconds, what it returned, or its failure) in the
    manifest and writing ``run.json`` after each; a failed step raises :class:`_StepFailed`."""

    def __init__(self, run: Path, manifest: dict[str, Any], bar):
        self.run, self.manifest, self.bar = run, manifest, bar

    def __call__(self, name: str, fn: Callable[..., Any], *args: Any) -> Any:
        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        try:
            result = fn(*args)
            self.manifest["steps"].append({"step": name, "ok": True, "seconds": time.perf_counter() - t0,
                                           **result.to_dict()})
        except Exception as e:  # noqa: BLE001 - recorded as a failed step, earlier results kept
            fail = Failure(stage=name, reason=f"{type(e).__name__}: {e}", detail={"traceback": traceback.format_exc(limit=6)})
            self.manifest["steps"].append({"step": name, "ok": False, "seconds": time.perf_counter() - t0, **fail.to_dict()})
            result = None
        write_json_atomic(self.run / "run.json", self.manifest)
        self.bar.update()
        if result is None:
            raise _StepFailed(name)
        return result


#: the steps of the demo, in order (their names in ``run.json``)
STEP_NAMES = ("design", "cad-export", "deformation", "render", "calibrate", "score", "plan", "depth")


def run_demo(out_dir: str | Path, design: str = "jud2014-bottom", seed: int = 1, *,
             echo: Callable[[str], None] | None = None) -> DemoRun:
    """Design -> CAD export -> deformation -> deviation plot -> a small rendered dataset of the compact rig
    (with the fidelity check) -> calibration on it -> score on an independent test set -> panoramas and
    vertical-disparity depth of one test frame (calibrated and as-built geometry), into ``out_dir``;
    returns ``run.json``'s :class:`DemoRun`.  ``echo``: progress on stderr when given (none otherwise)."""
    from tqdm import tqdm

    say = (lambda m: tqdm.write(m, file=sys.stderr)) if echo is not None else (lambda _m: None)
    run = Path(out_dir)
    run.mkdir(parents=True, exist_ok=True)
    manifest: dict[str, Any] = {
        "schema": "mirrorlab.run/1",
        "command": " ".join(["mirrorlab"] + sys.argv[1:]) if sys.argv and sys.argv[0].endswith("mirrorlab") else None,
        "redo": redo_command("demo", (), {"out": run, "design": run / "design.toml", "seed": seed}),
        "versions": versions(),
        "steps": [],
        "status": "running",
    }
    ctx = DemoContext(run, design, seed, say)
    with tqdm(total=len(STEP_NAMES), desc="demo", unit="step", file=sys.stderr, disable=echo is None) as bar:
        step = _Steps(run, manifest, bar)
        try:
            d = step("design", step_design, ctx)
            cad = step("cad-export", step_cad, ctx, d)
            deform = step("deformation", step_deform, ctx, d)
            render = step("render", step_render, ctx)
            calib = step("calibrate", step_calibrate, ctx, render)
            score = step("score", step_score, ctx)
            plan = step("plan", step_plan, ctx, render, score)
            depth = step("depth", step_depth, ctx)
            manifest["status"] = "ok"
            manifest["headline"] = DemoHeadline(seed, d, cad, deform, render, calib, score, plan, depth).to_dict()
        except _StepFailed:
            manifest["status"] = "failed"
            manifest["headline"] = {"failed": manifest["steps"][-1]}
    write_json_atomic(run / "run.json", manifest)
    return DemoRun.from_dict(manifest, out_dir=out_dir)
