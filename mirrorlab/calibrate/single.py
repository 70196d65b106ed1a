"""Calibrate a real single-mirror catadioptric camera (one camera, one convex mirror) from board images.

The same non-central model and solver as the rig calibration, with one mirror (the reference
frame) and one camera whose intrinsics are unknown.  Degeneracies and how they are handled:

* scale: a mirror scaled by ``s`` seen from ``s`` times the distance gives the same image up to
  the (small) non-centrality, so the pinhole-to-vertex distance is held at ``distance_mm``
  (default 100 mm) and the mirror's size follows from the images;
* focal length against mirror shape: a different focal length is matched by a different
  mirror profile, so ``f`` is chosen once by a search over central hyperbolic starts (the one
  whose board fits are best) and then held; the principal point is estimated;
* rotation of the camera about the mirror axis: held where the model cannot tell it from a turn
  of the mirror's shape (symmetric models, ``polyfourier``, ``hyperbola:N`` with odd ``N``); for
  ``hyperbola:N`` with even ``N`` held first and freed for a final solve (see
  :func:`.models.roll_freedom` and :func:`.run.solve_model`).

Start: for each candidate (focal length, hyperbola eccentricity) with the camera at the outer
focus, board poses from the detections (:func:`.setup.init_board_poses`) and a few board-only
iterations; the best candidate starts the full solve (mirror model, camera tilt and decentre,
principal point, boards).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from ..serialize import write_json_atomic
from ..surfaces.hyperbolas import InterpolatedHyperbolas
from .models import parse_model
from .problem import Layout, Observations, RigState
from .setup import init_board_poses
from .solver import SolveOptions, solve
from .synthetic import board_grid

__all__ = ["calibrate_single", "load_corners_npz", "detect_images"]

_IMAGE_EXT = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def load_corners_npz(path: str | Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """``image_names`` (n,), ``corners_xy`` (n, k, 2) px, ``board_xy_mm`` (k, 2) from a corners file."""
    path = Path(path)
    try:
        z = np.load(path, allow_pickle=False)
    except Exception as e:  # noqa: BLE001
        raise InputError(f"cannot read corners file ({e})", source=str(path)) from e
    for k in ("image_names", "corners_xy", "board_xy_mm"):
        if k not in z:
            raise InputError(f"missing array {k!r}", field=k, source=str(path))
    names = [str(n) for n in z["image_names"]]
    c = np.asarray(z["corners_xy"], float)
    b = np.asarray(z["board_xy_mm"], float)
    if c.ndim != 3 or c.shape[0] != len(names) or c.shape[2] != 2 or b.shape != (c.shape[1], 2):
        raise InputError(f"corners_xy must be (images, corners, 2) and board_xy_mm (corners, 2); got {c.shape}, {b.shape}",
                         field="corners_xy", source=str(path))
    return names, c, b


def detect_images(images: list[Path], pattern: tuple[int, int], workers: int = 2) -> list[dict[str, Any]]:
    from concurrent.futures import ProcessPoolExecutor

    from .dataset import _detect_one

    args = [(str(p), pattern) for p in images]
    if workers > 1 and len(args) > 1:
        with ProcessPoolExecutor(workers) as ex:
            return list(ex.map(_detect_one, args))
    return [_detect_one(a) for a in args]


def _start_state(W: int, H: int, f: float, ecc: float, D: float, cx: float, cy: float, r_max: float) -> RigState:
    # hyperbola with its outer focus at z = D: b + c = D, a = ecc * b
    b = D / (1.0 + np.sqrt(1.0 + ecc * ecc))
    a = ecc * b
    surf = InterpolatedHyperbolas.uniform(1, a, b, 0.0)
    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # camera z (forward) along the mirror's -z
    T[:3, 3] = [0.0, 0.0, D]
    K = PinholeCamera(W, H, f, f, cx, cy)
    return RigState(("mirror",), (surf,), ((0.0, r_max),), (np.eye(4),), ("camera",), (0,), (K,), (T,))


def calibrate_single(images_dir: str | Path, pattern: tuple[int, int], square_mm: float, model: str, out: str | Path,
                     corners: str | Path | None = None, distance_mm: float = 100.0, workers: int = 2,
                     echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    t0 = time.perf_counter()
    say = echo or (lambda m: None)
    spec = parse_model(model)
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise InputError("not a folder", source=str(images_dir))
    cols, rows = pattern
    per_image: list[dict[str, Any]] = []
    if corners is not None:
        names, cxy, bxy = load_corners_npz(corners)
        board = np.column_stack([bxy, np.zeros(len(bxy))])
        dets = [{"found": bool(np.all(np.isfinite(c))), "corners_px": c, "method": "file",
                 "reason": None if np.all(np.isfinite(c)) else "NaN corners in the corners file"} for c in cxy]
        numbering = False
    else:
        files = sorted(p for p in images_dir.iterdir() if p.suffix.lower() in _IMAGE_EXT)
        names = [p.name for p in files]
        if not files:
            raise InputError("no images (png, jpg, bmp, tif) in the folder", source=str(images_dir))
        board = board_grid(cols, rows, square_mm)
        dets = detect_images(files, (cols, rows), workers)
        numbering = True
    import cv2

    first = images_dir / names[0]
    img = cv2.imread(str(first), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise InputError("cannot read the first image", source=str(first))
    H, W = img.shape
    F, K_, P = [], [], []
    labels = []
    for n, dt in zip(names, dets):
        per_image.append({"image": n, "found": dt["found"], "method": dt.get("method"), "reason": dt.get("reason")})
        if not dt["found"]:
            continue
        px = np.asarray(dt["corners_px"], float).reshape(-1, 2)
        F.append(np.full(len(px), len(labels)))
        K_.append(np.arange(len(px)))
        P.append(px)
        labels.append(n)
    if len(labels) < 3:
        raise InputError(f"boards found in {len(labels)} image(s); at least 3 are needed", field="corners")
    obs = Observations(np.concatenate(F), np.zeros(sum(len(p) for p in P), int), np.concatenate(K_), np.concatenate(P),
                       board, tuple(labels))
    # -- start: the best central hyperbola (focal length, eccentricity) --------------------------
    allpx = obs.px
    cx0, cy0 = (W - 1) / 2.0, (H - 1) / 2.0
    rho_max = float(np.max(np.hypot(allpx[:, 0] - cx0, allpx[:, 1] - cy0)))
    best = None
    for f in (0.3 * W, 0.5 * W, 0.8 * W, 1.2 * W):
        for ecc in (0.6, 1.0, 1.5, 2.5):
            D = distance_mm
            r_max = 1.3 * rho_max / f * D   # mirror radius that covers the corners (small-angle estimate)
            st = _start_state(W, H, f, ecc, D, cx0, cy0, r_max)
            try:
                Tb, o2, failed = init_board_poses(st, obs, (cols, rows), fix_numbering=numbering)
                if len(failed) > len(labels) // 2:
                    continue
                lay = Layout.build(st, o2.n_frames, surfaces=False, rig=False, board_centre=board.mean(0))
                r = solve(st, Tb, o2, lay, SolveOptions(max_iter=6, outlier_rounds=0))
            except (ValueError, np.linalg.LinAlgError):
                continue
            if r.obs.n < 0.8 * obs.n or not np.isfinite(r.rms_px):
                continue
            if best is None or r.rms_px < best[0]:
                best = (r.rms_px, f, ecc, st, r)
    if best is None:
        doc = {"schema": "mirrorlab.calibration-single/1", "converged": False,
               "reason": "no central start fits the detected boards", "per_image": per_image}
        write_json_atomic(out, doc)
        return doc
    _, f, ecc, st, r0 = best
    say(f"start: f {f:.0f} px, hyperbola eccentricity a/b {ecc}, board-only rms {best[0]:.2f} px")
    # the solve: mirror model, camera tilt/decentre (not its distance; its roll as the model allows), principal point, boards
    s0 = st.surfaces[0]
    hyp = {0: (s0.a[0], s0.b[0], 0.0)}
    obs_used = r0.obs
    # the board numbering chosen at the start is kept; boards start from the start's fit
    res = _solve_single(st, obs_used, r0.T_ref_board, spec, hyp, say)
    r = res.result
    doc: dict[str, Any] = {
        "schema": "mirrorlab.calibration-single/1", "model": spec.name, "converged": res.converged, "reason": res.reason,
        "images_dir": str(images_dir), "pattern": [cols, rows], "square_mm": square_mm,
        "corners": None if corners is None else str(corners),
        "held_fixed": {"distance_mm": distance_mm, "focal_px": f,
                       "why": "scale and focal length trade against the mirror's size and shape (see module doc)"},
        "stages": res.stages, "per_image": per_image, "timing_s": time.perf_counter() - t0,
    }
    if r is not None:
        e = np.linalg.norm(r.residuals_px, axis=1)
        from .problem import evaluate

        ev_all = evaluate(r.state, r.T_ref_board, obs_used, None)
        e_all = np.linalg.norm(ev_all.residual.reshape(-1, 2), axis=1)[ev_all.valid]
        doc.update({"rms_px": r.rms_px, "n_points": int(r.obs.n),
                    "rms_all_px": float(np.sqrt(np.mean(e_all ** 2))), "n_points_all": int(ev_all.valid.sum()),
                    "images_used": sorted(set(r.obs.frame_labels[i] for i in set(r.obs.frame.tolist()))),
                    "rejected": r.rejected, "state": r.state.to_dict(), "gauge": list(r.layout.gauge)})
        for pi in per_image:
            if pi["image"] in r.obs.frame_labels:
                sel = r.obs.frame == r.obs.frame_labels.index(pi["image"])
                pi["n_used"] = int(sel.sum())
                pi["rms_px"] = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else None
    doc["redo"] = (f"mirrorlab calibrate-single {images_dir} --pattern {cols}x{rows} --square-mm {square_mm:g}"
                   + (f" --corners {corners}" if corners else "") + f" --model {spec.name} --out {out}")
    write_json_atomic(out, doc)
    if r is not None:
        from .plots import residual_maps

        residual_maps(r, Path(out).with_name(Path(out).stem + ".residuals.png"), f"{spec.name} on {images_dir.name}")
    return doc


def _solve_single(st: RigState, obs: Observations, Tb: np.ndarray, spec, hyp, say):
    from .run import CalibrationResult, model_state, solve_model

    out = CalibrationResult(spec.name, None)
    base = parse_model("hyperbola:1") if spec.kind == "spline" else spec
    state = model_state(st, base, hyperbolas=hyp)
    intr = {0: ("cx", "cy")}
    fixed = {0: (5,)}   # the camera's distance along the axis: the scale gauge
    opt = SolveOptions()
    r, stages = solve_model(state, Tb, obs, opt, base.name, log=say, intrinsics=intr,
                            board_centre=obs.board_points.mean(0), camera_fixed=fixed)
    out.stages += stages
    if spec.kind == "spline":
        s2 = model_state(r.state, spec, bases={0: r.state.surfaces[0]})
        r, stages = solve_model(s2, r.T_ref_board, obs, replace(opt, reg_weight=20.0), spec.name, log=say,
                                intrinsics=intr, board_centre=obs.board_points.mean(0), camera_fixed=fixed)
        out.stages += stages
    out.result, out.converged, out.reason = r, r.converged, r.reason
    return out
