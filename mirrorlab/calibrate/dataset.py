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
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from ..serialize import write_json_atomic as write_json
from .models import parse_model
from .problem import Observations, RigState
from .run import DEFAULT_REG, calibrate_observations
from .setup import state_from_rig
from .solver import SolveOptions, per_point_errors
from .synthetic import board_grid

__all__ = ["load_dataset", "detect_dataset", "calibrate_dataset", "CALIB_SCHEMA", "nominal_state"]

CALIB_SCHEMA = "mirrorlab.calibration/1"


def load_dataset(path: str | Path) -> tuple[Path, dict[str, Any]]:
    from ..render.dataset import read_manifest

    m, man = read_manifest(path)
    d = m.parent
    if man.get("kind") == "pinhole":
        raise InputError("this is a pinhole (intrinsics) dataset, not a rig dataset", field="kind", source=str(m))
    if not man.get("frames"):
        raise InputError("the dataset has no frames", field="frames", source=str(m))
    return d, man


def _detect_one(args):
    path, pattern = args
    from ..detect.chessboard import detect_board
    from ..io.images import read_png

    try:
        img = read_png(path)
    except Exception as e:  # noqa: BLE001 - an unreadable image is a reject with a reason
        return {"found": False, "reason": f"unreadable image ({e})", "method": "none", "seconds": 0.0, "corners_px": None}
    return detect_board(img, pattern).to_dict()


def detect_dataset(d: Path, man: dict[str, Any], cache: Path | None, workers: int = 2,
                   echo: Callable[[str], None] | None = None) -> list[dict[str, Any]]:
    """Per view: frame, camera, image, detection (found, method, reason, corners_px)."""
    pattern = tuple(man["board"]["pattern"])
    old = {}
    if cache is not None and cache.exists():
        try:
            old = {(v["image"], v.get("sha256")): v for v in json.loads(cache.read_text())["views"]}
        except (ValueError, KeyError):
            old = {}
    views, todo = [], []
    for fr in man["frames"]:
        for v in fr.get("views", []):
            key = (v["image"], v.get("sha256", {}).get("image"))
            rec = {"frame": int(fr["index"]), "camera": v["camera"], "image": v["image"], "sha256": key[1]}
            if key in old and old[key].get("pattern") == list(pattern):
                rec["detection"] = old[key]["detection"]
            else:
                todo.append((len(views), str(d / v["image"])))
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


def detection_cache(out: Path, man: dict[str, Any]) -> Path:
    """Where detections of a dataset are cached: beside the output, one file per dataset (its config hash)."""
    return Path(out).parent / f".detections-{str(man.get('config_hash', 'unknown'))[:16]}.json"


def nominal_state(d: Path, man: dict[str, Any]):
    """The CAD start (design surfaces, nominal rig) and the realised nominal rig of a dataset."""
    from ..scene.realise import realise
    from ..scene.scene import load_scene
    from ..surfaces.design import DesignSurface

    sc = load_scene(d / man.get("scene_file", "scene.json"))
    scale = float(man["settings"]["scale"])
    rn = realise(sc, scale=scale, deform=False, assembly=False)
    st = state_from_rig(rn, surfaces={n: DesignSurface.of(m.design) for n, m in rn.mirrors.items()}, nominal=True)
    hyp = {i: (rn.mirrors[n].design.profile.a, rn.mirrors[n].design.profile.b, rn.mirrors[n].design.profile.r0)
           for i, n in enumerate(st.mirror_names)}
    return st, hyp, sc, rn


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


def calibrate_dataset(train_dir: str | Path, model: str, out: str | Path, options: SolveOptions | None = None,
                      reg_weight: float = DEFAULT_REG, echo: Callable[[str], None] | None = None,
                      workers: int = 2, max_frames: int | None = None, plot: bool = True,
                      intrinsics_dirs: tuple[str | Path, ...] = ()) -> dict[str, Any]:
    """Calibrate ``model`` on a rendered dataset and write ``out`` (CALIB.json); returns its content.

    ``intrinsics_dirs``: pinhole datasets (``mirrorlab render --pinhole CAMERA``); each camera found
    there gets OpenCV-calibrated intrinsics instead of the rig file's (held fixed in the solve).
    """
    t0 = time.perf_counter()
    spec = parse_model(model)
    d, man = load_dataset(train_dir)
    out = Path(out)
    say = echo or (lambda m: None)
    cols, rows = man["board"]["pattern"]
    sq = float(man["board"]["square_mm"])
    board = board_grid(cols, rows, sq)
    if max_frames is not None:
        man = dict(man, frames=man["frames"][:max_frames])
    views = detect_dataset(d, man, detection_cache(out, man), workers, echo)
    t_det = time.perf_counter() - t0
    st0, hyp, sc, rn = nominal_state(d, man)
    pre = {}
    if intrinsics_dirs:
        from dataclasses import replace as _replace

        from .intrinsics import calibrate_pinhole_dataset

        Ks = list(st0.intrinsics)
        for pd in intrinsics_dirs:
            cam, K, rep = calibrate_pinhole_dataset(pd)
            if cam not in st0.camera_names:
                raise InputError(f"pinhole dataset of camera {cam!r}, which is not in the rig", field="camera",
                                 source=str(Path(pd) / "manifest.json"))
            Ks[st0.camera_names.index(cam)] = K
            pre[cam] = rep
            say(f"intrinsics of {cam} from {pd}: fx {K.fx:.2f} fy {K.fy:.2f} cx {K.cx:.2f} cy {K.cy:.2f} "
                f"(OpenCV rms {rep['rms_px']:.3f} px, {len(rep['images_used'])} images)")
        st0 = _replace(st0, intrinsics=tuple(Ks))
    obs = observations_from_views(views, st0, board)
    say(f"{obs.n} corners in {obs.n_frames} board poses; model {spec.name}")
    t1 = time.perf_counter()
    tol = sc.assembly.tolerance
    prior_sigma = (float(np.sqrt(2.0) * max(tol.mirror_tilt, tol.mirror_clocking, tol.camera_rotation)),
                   float(np.sqrt(2.0) * max(tol.mirror_decentre, tol.mirror_axial, tol.camera_offset)))
    say(f"rig pose prior: the CAD rig, sigma {prior_sigma[0] * 1e3:.1f} mrad / {prior_sigma[1]:.2f} mm (assembly tolerance)")
    res = calibrate_observations(st0, obs, (cols, rows), spec, hyperbolas=hyp, options=options, reg_weight=reg_weight,
                                 log=say, prior_sigma=prior_sigma)
    t_solve = time.perf_counter() - t1
    doc = calibration_document(res, st0, obs, views, options or SolveOptions(), reg_weight,
                               {"dataset": str(d), "scene": man.get("scene_name"), "pattern": [cols, rows], "square_mm": sq,
                                "scale": man["settings"]["scale"], "frames": len(man["frames"]),
                                "rig_pose_prior_sigma": {"rad": prior_sigma[0], "mm": prior_sigma[1]},
                                "intrinsics": {c: (pre[c] if c in pre else "rig file") for c in st0.camera_names}},
                               {"detection_s": t_det, "solve_s": t_solve, "total_s": time.perf_counter() - t0})
    doc["redo"] = f"mirrorlab calibrate {d} --model {spec.name} --out {out}"
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json(out, doc)
    if plot and res.result is not None:
        from .plots import residual_maps

        residual_maps(res.result, out.with_name(out.stem + ".residuals.png"))
    return doc


def calibration_document(res, st0: RigState, obs0: Observations, views, options: SolveOptions, reg_weight: float,
                         data: dict[str, Any], timing: dict[str, float]) -> dict[str, Any]:
    """The CALIB.json content of a :class:`.run.CalibrationResult`."""
    r = res.result
    doc: dict[str, Any] = {
        "schema": CALIB_SCHEMA, "model": res.model, "converged": res.converged, "reason": res.reason,
        "data": data, "timing_s": timing, "stages": res.stages, "failed_frames": res.failed_frames,
    }
    per_image = []
    for v in views:
        det = v["detection"]
        per_image.append({"frame": v["frame"], "camera": v["camera"], "image": v["image"], "found": det["found"],
                          "method": det.get("method"), "reason": det.get("reason"),
                          "n_detected": 0 if det.get("corners_px") is None else len(det["corners_px"])})
    if r is not None:
        from .problem import evaluate

        doc["train_reprojection_rms_px"] = r.rms_px
        doc["n_points"] = int(r.obs.n)
        # the same over every detected corner, rejected ones included (board poses as fitted)
        obs_all = res.obs_all if getattr(res, "obs_all", None) is not None else r.obs
        ev = evaluate(r.state, r.T_ref_board, obs_all, None)
        e_all = per_point_errors(ev.residual)[ev.valid]
        doc["train_reprojection_rms_all_px"] = float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else None
        doc["n_points_all"] = int(ev.valid.sum())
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
    doc["per_image"] = per_image
    doc["solver_inputs"] = {"start_state": st0.to_dict(), "observations": obs0.to_dict(), "options": options.to_dict(),
                            "reg_weight": reg_weight}
    return doc
