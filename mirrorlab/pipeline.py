"""The end-to-end job behind ``mirrorlab demo``: a run directory that can be redone.

Run directory layout::

    RUN/design.toml            the design as used (a copy, so the run does not depend on cad/)
    RUN/deformation.toml       the deformation spec with its seed (the demo scene's class, coarser grid)
    RUN/demo-class.toml        that class with a smooth coat: what the demo's renders use
    RUN/cad/<name>.{step,stl,json}
    RUN/deform/<name>.deform<seed>.{json,heightfield.exr,surface.ply,surface.stl,deviation.png}
    RUN/run.json               steps, status, timing, versions, headline numbers

Later stages (render, calibrate, score) add their steps here.  A step that
fails is recorded with its reason in ``run.json``; what earlier steps wrote
stays.
"""

from __future__ import annotations

import sys
import time
import traceback
from pathlib import Path
from typing import Any, Callable

from .errors import Failure
from .provenance import redo_command, versions
from .serialize import write_json_atomic

__all__ = ["run_demo", "versions"]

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


def run_demo(out_dir: str | Path, design: str = "jud2014-bottom", seed: int = 1,
             echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Design -> CAD export -> deformation -> deviation plot -> a small rendered dataset of the compact rig
    (with the fidelity check) -> calibration on it -> score on an independent test set -> panoramas and
    vertical-disparity depth of one test frame (calibrated and as-built geometry), into ``out_dir``;
    returns ``run.json``'s content."""
    from tqdm import tqdm

    from .cad import export_design
    from .deform import Deformation
    from .deform.products import write_deformation_products
    from .design import load_design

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
    state: dict[str, Any] = {}

    def step_design() -> dict[str, Any]:
        d = load_design(design)
        d.save(run / "design.toml")
        state["design"] = d
        return {"name": d.name, "file": "design.toml"}

    def step_cad() -> dict[str, Any]:
        s = export_design(state["design"], run / "cad", tolerance=DEMO_TOLERANCE_MM, progress=say)
        state["cad"] = s
        return {"dir": "cad", "triangles": s["tessellation"]["triangles"], "watertight": s["watertight"],
                "volume_error_percent": s["volume_mm3"]["stl_error_percent"],
                "stl_facet_max_sag_error_um": s["reflective_surface"]["stl_facet_max_sag_error_um"],
                "seconds": s["timing_s"]["total"]}

    def step_deform() -> dict[str, Any]:
        # the demo scene's manufacturing class (the surface its render uses), on the demo's coarser grid
        from .deform.manufacturing import load_deformation_spec
        from .scene.scene import load_scene

        spec = load_deformation_spec(str(load_scene(DEMO_SCENE).deformation_spec_path()), seed,
                                     **{"grid.n_r": DEMO_GRID[0], "grid.n_phi": DEMO_GRID[1]})
        spec.save(run / "deformation.toml")
        s = write_deformation_products(Deformation(state["design"], spec), run / "deform", mesh_resolution=DEMO_MESH)
        state["deform"] = s
        return {"dir": "deform", "files": s["files"], "stats": s["stats"], "warnings": s["warnings"]}

    def step_render() -> dict[str, Any]:
        from .render.check import check_dataset
        from .render.dataset import render_dataset

        state["scene"] = _demo_scene(run)
        # no depth/region maps for the training set: the calibration needs images and corners only
        m = render_dataset(state["scene"], run / "render", pairs=DEMO_PAIRS, scale=DEMO_SCALE, deform_seed=seed,
                           progress=False, echo=say, maps=False)
        chk = check_dataset(run / "render")
        state["render"] = {"manifest": m, "check": chk}
        return {"dir": "render", "scene": DEMO_SCENE, "frames": len(m.frames), "scale": DEMO_SCALE,
                "views": sum(len(f.views) for f in m.frames), "variant": m.variant["variant"],
                "corner_check": chk.overall.to_dict()}

    def step_calibrate() -> dict[str, Any]:
        from .calibrate.dataset import calibrate_dataset
        from .render.dataset import render_dataset

        sc_seed = state["render"]["manifest"].settings.seed
        render_dataset(state["scene"], run / "render-test", pairs=DEMO_TEST_PAIRS, scale=DEMO_SCALE, deform_seed=seed,
                       seed=sc_seed + 1000, progress=False, echo=say)
        c = calibrate_dataset(run / "render", DEMO_MODEL, run / "calib.json", echo=say, plot=True)
        state["calib"] = c
        return {"file": "calib.json", "model": DEMO_MODEL, "converged": c.converged, "reason": c.reason,
                "train_reprojection_rms_px": c.train_reprojection_rms_px, "test_dataset": "render-test"}

    def step_score() -> dict[str, Any]:
        from .score import score_calibration

        s = score_calibration(run / "calib.json", run / "render-test", run / "score.json", echo=say)
        state["score"] = s
        return {"file": "score.json", "test_reprojection_rms_px": s.test_reprojection_rms_px,
                "triangulation_rms_mm": s.triangulation_rms_mm,
                "height_rms_um": {n: e.height_rms_um for n, e in s.mirrors.items()},
                # what the calibration's own covariance predicts for the same figures (model error not included)
                "test_reprojection_rms_predicted_px": s.document.get("test_reprojection_rms_predicted_px"),
                "triangulation_rms_predicted_mm": s.document.get("triangulation_rms_predicted_mm"),
                "height_rms_predicted_um": {n: e.get("height_rms_predicted_um") for n, e in s.document["mirrors"].items()}}

    def step_plan() -> dict[str, Any]:
        # what the planner predicts for this very protocol (same board draws, model, scale), beside what
        # the render gave: the difference is model error and what the render adds to the detector noise
        from .calibrate.plan import plan_calibration

        sc_seed = state["render"]["manifest"].settings.seed
        p = plan_calibration(state["scene"], boards=DEMO_PAIRS, test_boards=DEMO_TEST_PAIRS, model=DEMO_MODEL,
                             seed=sc_seed, test_seed=sc_seed + 1000, scale=DEMO_SCALE)
        write_json_atomic(run / "plan.json", p.to_dict())
        h, s = p.headline(), state["score"]
        rows = {"test_reprojection_rms_px": (s.test_reprojection_rms_px, h["test_reprojection_rms_predicted_px"]),
                "triangulation_rms_mm": (s.triangulation_rms_mm, h["triangulation_rms_predicted_mm"])}
        for n, e in s.mirrors.items():
            rows[f"{n}.height_rms_um"] = (e.height_rms_um, h[f"{n}.height_rms_predicted_um"])
        for k, (m, pr) in rows.items():
            say(f"planner against the render: {k} measured {m:.4g}, planned {pr:.4g}" if m is not None and pr is not None
                else f"planner against the render: {k} measured {m}, planned {pr}")
        state["plan"] = {k: {"measured": m, "planned": pr} for k, (m, pr) in rows.items()}
        return {"file": "plan.json", "seconds": p.seconds, "against_render": state["plan"]}

    def step_depth() -> dict[str, Any]:
        from .dataset import open as open_dataset
        from .stereo.geometry import from_calibration, from_dataset
        from .stereo.run import default_spec, depth_frame

        fdir = run / "render-test" / "frames" / "0000"
        out: dict[str, Any] = {}
        for name, g in (("calibration", from_calibration(run / "calib.json", run / "render-test" / "scene.json")),
                        ("truth", from_dataset(open_dataset(run / "render-test"), "truth"))):
            d = depth_frame([str(fdir)], run / "depth" / name, g, default_spec(g, 1024), echo=say)
            q = d.quality
            out[name] = {"dir": f"depth/{name}", "matched_fraction": q.matched_fraction if q else None,
                         "median_rel_error_pct": q.median_rel_error_pct if q else None,
                         "p90_rel_error_pct": q.p90_rel_error_pct if q else None, "time_per_frame_s": d.timing_s["total"]}
        state["depth"] = out
        return out

    steps: list[tuple[str, Callable[[], dict[str, Any]]]] = [
        ("design", step_design), ("cad-export", step_cad), ("deformation", step_deform), ("render", step_render),
        ("calibrate", step_calibrate), ("score", step_score), ("plan", step_plan), ("depth", step_depth)]
    ok = True
    with tqdm(total=len(steps), desc="demo", unit="step", file=sys.stderr, disable=echo is None) as bar:
        for name, fn in steps:
            bar.set_postfix_str(name)
            t0 = time.perf_counter()
            try:
                info = fn()
                manifest["steps"].append({"step": name, "ok": True, "seconds": time.perf_counter() - t0, **info})
            except Exception as e:  # noqa: BLE001 - recorded as a failed step, earlier results kept
                fail = Failure(stage=name, reason=f"{type(e).__name__}: {e}",
                               detail={"traceback": traceback.format_exc(limit=6)})
                manifest["steps"].append({"step": name, "ok": False, "seconds": time.perf_counter() - t0, **fail.to_dict()})
                ok = False
            write_json_atomic(run / "run.json", manifest)
            bar.update()
            if not ok:
                break
    manifest["status"] = "ok" if ok else "failed"
    if ok:
        st = state["deform"]["stats"]
        cad = state["cad"]
        manifest["headline"] = {
            "design": state["design"].name,
            "stl_triangles": cad["tessellation"]["triangles"],
            "stl_watertight": cad["watertight"],
            "stl_volume_error_percent": round(cad["volume_mm3"]["stl_error_percent"], 5),
            "stl_facet_max_sag_error_um": round(cad["reflective_surface"]["stl_facet_max_sag_error_um"], 3),
            "deformation_seed": seed,
            "deviation_from_rotational_average_max_um": round(st["asym_max_abs_mm"] * 1000, 2),
            "deviation_plot": f"deform/{state['deform']['files']['deviation_plot']}",
            "render_dataset": "render/manifest.json",
            "render_views": sum(len(f.views) for f in state["render"]["manifest"].frames),
            "render_corner_check_mean_px": round(state["render"]["check"].overall.mean_px or float("nan"), 4),
            "render_corner_check_max_px": round(state["render"]["check"].overall.max_px or float("nan"), 4),
            "calibration_model": DEMO_MODEL,
            "train_reprojection_rms_px": round(state["calib"].train_reprojection_rms_px, 4),
            "test_reprojection_rms_px": round(state["score"].test_reprojection_rms_px, 4),
            "triangulation_rms_mm": (None if state["score"].triangulation_rms_mm is None
                                     else round(state["score"].triangulation_rms_mm, 3)),
            "height_rms_um": {n: round(e.height_rms_um, 2) for n, e in state["score"].mirrors.items()},
            "planner_against_render": {k: {kk: (None if vv is None else round(vv, 4)) for kk, vv in v.items()}
                                       for k, v in state["plan"].items()},
            "depth_median_rel_error_pct": {n: (None if d["median_rel_error_pct"] is None else round(d["median_rel_error_pct"], 2))
                                           for n, d in state["depth"].items()},
            "depth_matched_fraction": {n: (None if d["matched_fraction"] is None else round(d["matched_fraction"], 3))
                                       for n, d in state["depth"].items()},
        }
    else:
        manifest["headline"] = {"failed": manifest["steps"][-1]}
    write_json_atomic(run / "run.json", manifest)
    return manifest

