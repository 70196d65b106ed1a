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

Corner accounting (``corner_accounting`` and the per-image counts of the output): every detected
corner ends in exactly one of three places,

* ``kept``: used by the final fit (``n_points``; ``rms_px`` is their RMS);
* ``rejected`` by the solve, each with its reason (outlier, no reflection point on the mirror under
  the fitted model), listed in ``rejected``;
* ``dropped_at_start``: its image's board pose could not be initialised under the chosen start, or
  the corner had no reflection point on the start mirror, listed in ``dropped_at_start``.

``n_points_all`` counts every detected corner of an image with a board pose that the fitted model
maps onto the image (the kept ones and the rejected and start-dropped ones that still have a
reflection point on the mirror), so ``n_points_all >= n_points``; ``rms_all_px`` is their RMS.
Images without a detected board contribute no corners; ``per_image`` gives each one's reason.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from ..io.images import IMAGE_EXTENSIONS, is_image_file, read_image
from ..provenance import redo_command
from ..serialize import DocumentResult, write_json_atomic
from ..surfaces.hyperbolas import InterpolatedHyperbolas
from .models import parse_model
from .problem import Layout, Observations, RigState
from .setup import init_board_poses
from .solver import NO_REFLECTION_REASON, SolveOptions, solve
from .synthetic import board_grid

__all__ = ["calibrate_single", "SingleCalibration", "single_summary", "load_corners_npz", "detect_images"]

NO_REFLECTION = NO_REFLECTION_REASON
OUTLIER = "reprojection error above the outlier threshold"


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
                     echo: Callable[[str], None] | None = None) -> "SingleCalibration":
    """Calibrate one real mirror camera from the board images in ``images_dir`` (or the corners file
    ``corners``); writes ``out`` (its :meth:`SingleCalibration.to_dict`) and returns the result -- a
    failed one too, with its reason."""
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
        files = sorted(p for p in images_dir.iterdir() if is_image_file(p))
        names = [p.name for p in files]
        if not files:
            raise InputError(f"no images ({', '.join(e[1:] for e in IMAGE_EXTENSIONS)}; any case) in the folder",
                             source=str(images_dir))
        board = board_grid(cols, rows, square_mm)
        dets = detect_images(files, (cols, rows), workers)
        numbering = True
    first = images_dir / names[0]
    try:
        H, W = read_image(first).shape[:2]
    except InputError as e:
        raise InputError("cannot read the first image (for the image size)", source=str(first)) from e
    F, K_, P = [], [], []
    labels = []
    for n, dt in zip(names, dets):
        per_image.append({"image": n, "found": dt["found"], "method": dt.get("method"), "reason": dt.get("reason"),
                          "n_detected": 0})
        if not dt["found"]:
            continue
        px = np.asarray(dt["corners_px"], float).reshape(-1, 2)
        per_image[-1]["n_detected"] = len(px)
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
                # the corners that reach the start solve are o2: the frames that failed are dropped
                lay = Layout.build(st, o2.n_frames, surfaces=False, rig=False, board_centre=board.mean(0))
                r = solve(st, Tb, o2, lay, SolveOptions(max_iter=6, outlier_rounds=0))
            except (ValueError, np.linalg.LinAlgError):
                continue
            if r.obs.n < 0.8 * obs.n or not np.isfinite(r.rms_px):
                continue
            if best is None or r.rms_px < best[0]:
                best = (r.rms_px, f, ecc, st, r, o2, failed)
    if best is None:
        doc = {"schema": "mirrorlab.calibration-single/1", "converged": False,
               "reason": "no central start fits the detected boards", "per_image": per_image,
               "corner_accounting": {"detected": int(obs.n), "kept": 0, "rejected": {},
                                     "dropped_at_start": {"no central start fits the detected boards": int(obs.n)}}}
        write_json_atomic(out, doc)
        return SingleCalibration.from_dict(doc)
    _, f, ecc, st, r0, obs_start, failed = best
    start_name = f"central hyperbola, f {f:.0f} px, a/b {ecc}"
    dropped = _start_drops(obs, failed, r0, start_name)
    say(f"start: f {f:.0f} px, hyperbola eccentricity a/b {ecc}, board-only rms {best[0]:.2f} px")
    # the solve: mirror model, camera tilt/decentre (not its distance; its roll as the model allows), principal point, boards
    s0 = st.surfaces[0]
    hyp = {0: (s0.a[0], s0.b[0], 0.0)}
    obs_used = r0.obs
    # the board numbering chosen at the start is kept; boards start from the start's fit
    res = _solve_single(st, obs_used, r0.T_ref_board, spec, hyp, say)
    r = res.result
    rejected = [dict(x) for x in r.rejected] if r is not None else []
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
        e_all, n_unmapped = _errors_all(r, obs_start)
        doc.update({"rms_px": r.rms_px, "n_points": int(r.obs.n),
                    "rms_all_px": float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else float("nan"),
                    "n_points_all": int(e_all.size),
                    "images_used": sorted(set(r.obs.frame_labels[i] for i in set(r.obs.frame.tolist()))),
                    "rejected": rejected, "dropped_at_start": dropped,
                    "state": r.state.to_dict(), "gauge": list(r.layout.gauge)})
        for pi in per_image:
            if pi["image"] in r.obs.frame_labels:
                sel = r.obs.frame == r.obs.frame_labels.index(pi["image"])
                pi["n_used"] = int(sel.sum())
                pi["rms_px"] = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() else None
        doc["corner_accounting"] = _account(per_image, int(obs.n), int(r.obs.n), rejected, dropped, int(e_all.size),
                                            n_unmapped)
        acc = doc["corner_accounting"]
        say(f"corners: {acc['detected']} detected = {acc['kept']} kept + {sum(acc['rejected'].values())} rejected "
            f"+ {sum(acc['dropped_at_start'].values())} dropped at the start")
    doc["redo"] = redo_command("calibrate-single", (images_dir,), {
        "pattern": f"{cols}x{rows}", "square-mm": square_mm, "corners": corners, "model": spec.name, "out": out,
        "distance-mm": distance_mm})
    write_json_atomic(out, doc)
    if r is not None:
        from .plots import residual_maps

        residual_maps(r, Path(out).with_name(Path(out).stem + ".residuals.png"), f"{spec.name} on {images_dir.name}")
    return SingleCalibration.from_dict(doc)


def _solve_single(st: RigState, obs: Observations, Tb: np.ndarray, spec, hyp, say):
    from .run import DEFAULT_REG, CalibrationResult, model_state, solve_model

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
        # all the corners again (as in calibrate_observations): this stage's rejections are the result's
        r, stages = solve_model(s2, r.T_ref_board, obs, replace(opt, reg_weight=DEFAULT_REG), spec.name, log=say,
                                intrinsics=intr, board_centre=obs.board_points.mean(0), camera_fixed=fixed)
        out.stages += stages
    out.result, out.converged, out.reason = r, r.converged, r.reason
    return out


def _reason_class(reason: str) -> str:
    """Reasons without their numbers, for counting."""
    return OUTLIER if reason.startswith("reprojection error") else reason


def _start_drops(obs: Observations, failed: dict[int, str], r0, start_name: str
                 ) -> list[dict[str, Any]]:
    """The corners the chosen start did not pass on to the solve, each with its reason: the frames
    whose board pose could not be initialised, the corners without a reflection point on the start
    mirror (rejected by the board-only start solve).  A failed frame's ``corner`` is its detection index
    (its numbering was never fixed); the others' are board corner indices, as in ``rejected``."""
    out = []
    for fi, why in sorted(failed.items()):
        sel = np.nonzero(obs.frame == fi)[0]
        out += [{"frame": obs.frame_labels[fi], "corner": int(obs.corner[i]), "px": obs.px[i].tolist(),
                 "reason": f"board pose not initialised under the start model ({start_name}): {why}"} for i in sel]
    for x in r0.rejected:
        why = (f"no reflection point on the mirror under the start model ({start_name})"
               if x["reason"] == NO_REFLECTION_REASON else f"{x['reason']} (start model: {start_name})")
        out.append({"frame": x["frame"], "corner": x["corner"], "px": x["px"], "reason": why})
    return out


def _errors_all(r, obs_start: Observations) -> tuple[np.ndarray, int]:
    """Distances (px) under the fitted model of every corner with a board pose that the model maps onto the
    image (the kept corners' from the solve itself, the others' evaluated here), and how many it does not map."""
    from .problem import evaluate

    kept = set(zip(r.obs.frame.tolist(), r.obs.corner.tolist()))
    own = len(r.errors_px) == r.obs.n      # a solve that failed reports no errors: evaluate its corners too
    other = np.array([not own or (fr, c) not in kept for fr, c in zip(obs_start.frame.tolist(), obs_start.corner.tolist())],
                     bool)
    e = [r.errors_px] if own else []
    n_unmapped = 0
    if other.any():
        ev = evaluate(r.state, r.T_ref_board, obs_start.subset(other), None)
        e.append(np.linalg.norm(ev.residual.reshape(-1, 2), axis=1)[ev.valid])
        n_unmapped = int((~ev.valid).sum())
    return (np.concatenate(e) if e else np.zeros(0)), n_unmapped


def _account(per_image: list[dict[str, Any]], n_detected: int, n_kept: int, rejected: list[dict[str, Any]],
             dropped: list[dict[str, Any]], n_all: int, n_unmapped: int) -> dict[str, Any]:
    """Summary and per-image counts: detected = kept + rejected + dropped at the start."""
    def count(items: list[dict[str, Any]]) -> dict[str, int]:
        c: dict[str, int] = {}
        for x in items:
            k = _reason_class(x["reason"])
            c[k] = c.get(k, 0) + 1
        return c

    for pi in per_image:
        rej = [x for x in rejected if x["frame"] == pi["image"]]
        drp = [x for x in dropped if x["frame"] == pi["image"]]
        pi.setdefault("n_used", 0)
        pi["n_rejected"], pi["n_dropped_at_start"] = len(rej), len(drp)
        if rej or drp:
            pi["not_used"] = count(rej + drp)
    acc = {"detected": n_detected, "kept": n_kept, "rejected": count(rejected), "dropped_at_start": count(dropped),
           "images_without_board": sum(1 for pi in per_image if not pi["found"]),
           "n_points_all": n_all, "not_mapped_by_the_fitted_model": n_unmapped,
           "definition": "detected = kept + rejected + dropped_at_start (corners of the images with a detected board); "
                         "n_points_all = the detected corners of the images with a board pose that the fitted model "
                         "maps onto the image (kept, and rejected or dropped ones that still have a reflection point), "
                         "so n_points_all >= n_points (kept)"}
    total = n_kept + len(rejected) + len(dropped)
    if total != n_detected:   # a bookkeeping error of this module, never a property of the data
        raise RuntimeError(f"corner accounting: {n_detected} detected but {total} accounted for")
    return acc


@dataclass(frozen=True)
class SingleCalibration(DocumentResult):
    """A single-mirror calibration (its JSON is :meth:`to_dict`: these fields and the rest of
    ``document``, per-image results, rejected and dropped corners with their reasons, the redo).

    ``rms_px``: over the kept corners; ``rms_all_px``: over every corner with a board pose that the
    model maps (``n_points_all >= n_points``); ``corner_accounting``: detected = kept + rejected +
    dropped at the start, counted by reason.  A failed calibration has ``rms_px`` None and a ``reason``."""

    converged: bool
    reason: str
    model: str | None
    rms_px: float | None
    rms_all_px: float | None
    n_points: int | None
    n_points_all: int | None
    images_used: tuple[str, ...]
    corner_accounting: Mapping[str, Any]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.rms_px is not None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "SingleCalibration":
        return cls(bool(d.get("converged", False)), str(d.get("reason", "")), d.get("model"), d.get("rms_px"),
                   d.get("rms_all_px"), d.get("n_points"), d.get("n_points_all"), tuple(d.get("images_used", ())),
                   dict(d.get("corner_accounting", {})), dict(d))


def single_summary(r: "SingleCalibration") -> tuple[bool, str]:
    """``(calibrated?, the line the command line prints)`` of a single-mirror calibration."""
    if not r.ok:
        return False, f"calibration failed: {r.reason}"
    acc = r.corner_accounting
    extra = (f"; of {acc['detected']} detected, {sum(acc['rejected'].values())} rejected and "
             f"{sum(acc['dropped_at_start'].values())} dropped at the start" if acc else "")
    return True, (f"{r.model}: rms {r.rms_all_px:.4f} px over all {r.n_points_all} corners "
                  f"({r.rms_px:.4f} px over {r.n_points} kept{extra}), {len(r.images_used)} images; "
                  f"{'converged' if r.converged else 'NOT converged'}")
