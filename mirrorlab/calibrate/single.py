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

Start (:func:`_start_search`): the mirror's rim is found on the median of the images
(:func:`mirrorlab.detect.rim.find_rim`); for each candidate of a grid (focal length 0.8-6 times the
rim's radius, hyperbola eccentricity) a central hyperbola with the camera at its outer focus,
centred on the rim, board poses from the detections (:func:`.setup.init_board_poses`) and a few
board-only iterations, scored on *all* detected corners (:func:`_score`: capped distances, unusable
corners at the cap).  The best three focal lengths get a full ``hyperbola:1`` solve (mirror, camera
tilt and decentre, principal point, boards), judged the same way; the best one's focal length is
refined by full solves walking in steps of 10 % and a parabola, and then held.  The requested model
starts from the winning ``hyperbola:1`` fit.

Priors (``priors`` in the output; :class:`.problem.ParamPrior`, :class:`.problem.PosePrior`): the
principal point near the rim's centre, hyperbola ``a`` and ``b`` within walls, and for a model with
more freedom than a rotationally symmetric one the camera held near the symmetric fit's.  The prior
rows are scaled for a corner noise of CORNER_NOISE_PX per coordinate (the corner residuals are in
plain px), so each sigma means what it says when the corners are that noisy.  The verdict
(``plausibility``, :mod:`.verdict`): ``converged`` only when the solver converged and every check
passed.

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
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from ..errors import InputError
from ..geometry.camera import PinholeCamera
from ..io.images import IMAGE_EXTENSIONS, is_image_file, read_image
from ..provenance import redo_command
from .calibration import SINGLE_SCHEMA, Calibration
from ..surfaces.hyperbolas import InterpolatedHyperbolas
from .models import parse_model
from .problem import Layout, Observations, RigState
from .run import CalibrationResult, StageRecord
from .setup import init_board_poses
from .solver import NO_REFLECTION_REASON, SolveOptions, SolveResult, solve
from .synthetic import board_grid
from .verdict import MAX_RMS_PX, Verdict, solve_checks

MIN_USED_FRACTION = 0.8      # of the detected corners (dropped at the start included) the fit must keep

__all__ = ["calibrate_single", "load_corners_npz", "detect_images", "CornerAccounting"]

N_FULL_STARTS = 3            # the best starts (distinct focal lengths) that get a full hyperbola:1 solve
F_GRID = tuple(0.8 * 1.25 ** k for k in range(10))      # focal length / rim radius: 0.8 .. 6 (tan of 51 .. 9.5 deg)
ECC_GRID = (0.5, 0.8, 1.2, 1.8, 2.8)                    # hyperbola a / b
F_REFINE = 1.1               # the best start's focal length is refined by full solves at f * / F_REFINE ...
F_WALK = 6                   # ... walking downhill at most this many steps, then a parabola
CORNER_NOISE_PX = 0.2        # per coordinate: the prior rows' scale (real corners: 0.15-0.25 px, see real.md)
TILT_ALLOWANCE_RAD = float(np.radians(2.0))           # the camera's tilt from the mirror axis the pp prior allows
CAMERA_HOLD_MM = 0.1         # a richer model's camera ~ N(the symmetric fit's camera, these): its extra terms (a
CAMERA_HOLD_RAD = float(np.radians(0.05))   # Fourier harmonic 1, a spline's tilt) trade with the camera's decentre,
                             # tilt and principal point (held to f * tan(CAMERA_HOLD_RAD)), which then stay put
CAMERA_MOVE_LIMIT = 0.01     # the verdict: a richer model that moved the camera centre by more than this fraction of
PP_MOVE_LIMIT_RAD = float(np.radians(0.5))  # the camera distance, or the principal point by more than f tan(this),
                             # from the symmetric fit's despite the hold has bought its RMS with another camera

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


class _Inputs(NamedTuple):
    """What :func:`calibrate_single` was asked (for the document and its redo command)."""

    images_dir: Path
    pattern: tuple[int, int]
    square_mm: float
    corners: str | Path | None
    distance_mm: float
    max_rms_px: float | None
    out: str | Path


@dataclass(eq=False)
class _Candidate:
    """A start that fits: focal length (px), eccentricity ``a/b``, its state, board-only solve, the observations
    it passed on (board numbering fixed), the frames it could not initialise, its score (px) and its row of
    ``start_search.candidates`` (written to as the search goes on)."""

    f: float
    ecc: float
    state: RigState
    result: SolveResult
    obs_start: Observations
    failed: dict[int, str]
    score_px: float
    record: dict[str, Any]


@dataclass(frozen=True, eq=False)
class _StartSearch:
    """:func:`_start_search`: the candidates ranked (the best per focal length, best first), the score's cap
    (px), a function ``(f, ecc) -> candidate or None`` that makes one more, and the ``start_search`` record."""

    ranked: list[_Candidate]
    cap_px: float
    make: Callable[[float, float], _Candidate | None]
    record: dict[str, Any]


@dataclass(frozen=True, eq=False)
class _Try:
    """A full ``hyperbola:1`` solve from a start: the start, the result, its stage records, the prior maker of
    its focal length (:func:`_prior_maker`) and its score on all the corners (px; inf when it failed)."""

    cand: _Candidate
    result: SolveResult
    stages: list[StageRecord]
    prior_of: Callable
    score_px: float


class _SingleFit(NamedTuple):
    """:func:`_solve_single`: the calibration, the symmetric fit a richer model is judged against
    (``(name, result)``; None) and the camera hold it was fitted with (None without a reference)."""

    res: CalibrationResult
    reference: tuple[str, SolveResult] | None
    camera_hold: dict[str, float] | None


@dataclass(frozen=True)
class CornerAccounting:
    """Where the detected corners went (see the module): ``detected = kept + rejected + dropped_at_start``, the
    last two counted by reason; the images without a board; ``n_points_all`` and the corners the fitted model
    does not map.  :meth:`to_dict` is CALIB.json's ``corner_accounting``."""

    detected: int
    kept: int
    rejected: Mapping[str, int]
    dropped_at_start: Mapping[str, int]
    images_without_board: int
    n_points_all: int
    not_mapped_by_the_fitted_model: int

    def to_dict(self) -> dict[str, Any]:
        return {"detected": self.detected, "kept": self.kept, "rejected": dict(self.rejected),
                "dropped_at_start": dict(self.dropped_at_start), "images_without_board": self.images_without_board,
                "n_points_all": self.n_points_all, "not_mapped_by_the_fitted_model": self.not_mapped_by_the_fitted_model,
                "definition": "detected = kept + rejected + dropped_at_start (corners of the images with a detected "
                              "board); n_points_all = the detected corners of the images with a board pose that the "
                              "fitted model maps onto the image (kept, and rejected or dropped ones that still have a "
                              "reflection point), so n_points_all >= n_points (kept)"}

    def line(self) -> str:
        return (f"corners: {self.detected} detected = {self.kept} kept + {sum(self.rejected.values())} rejected "
                f"+ {sum(self.dropped_at_start.values())} dropped at the start")


def _detections(inp: _Inputs, workers: int) -> tuple[list[str], list[dict[str, Any]], np.ndarray, bool]:
    """``(image names, detections, board points (mm), whether the board numbering is to be fixed)``: from the
    corners file, or detected in the folder's images."""
    cols, rows = inp.pattern
    if inp.corners is not None:
        names, cxy, bxy = load_corners_npz(inp.corners)
        board = np.column_stack([bxy, np.zeros(len(bxy))])
        dets = [{"found": bool(np.all(np.isfinite(c))), "corners_px": c, "method": "file",
                 "reason": None if np.all(np.isfinite(c)) else "NaN corners in the corners file"} for c in cxy]
        return names, dets, board, False
    files = sorted(p for p in inp.images_dir.iterdir() if is_image_file(p))
    if not files:
        raise InputError(f"no images ({', '.join(e[1:] for e in IMAGE_EXTENSIONS)}; any case) in the folder",
                         source=str(inp.images_dir))
    return [p.name for p in files], detect_images(files, (cols, rows), workers), board_grid(cols, rows, inp.square_mm), True


def _observations(names: list[str], dets: list[dict[str, Any]], board: np.ndarray
                  ) -> tuple[Observations, list[dict[str, Any]]]:
    """The detected corners as observations of one camera, and CALIB.json's ``per_image`` rows."""
    per_image: list[dict[str, Any]] = []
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
    return obs, per_image


def _focal_search(search: _StartSearch, obs: Observations, rim, size: tuple[int, int], D: float, say) -> _Try:
    """The full ``hyperbola:1`` solve from the best few starts; the best on all the corners wins; its focal
    length is then refined (full solves at ``f *`` / F_REFINE, walking downhill, and at the parabola's vertex in
    log f).  Returns the best try."""
    tries: list[_Try] = []

    def full(cand: _Candidate) -> _Try:
        prior = _prior_maker(rim, size, D, cand.f)
        s0 = cand.state.surfaces[0]
        rb = _solve_stage(cand.state, cand.result.obs, cand.result.T_ref_board, parse_model("hyperbola:1"),
                          {0: (s0.a[0], s0.b[0], 0.0)}, prior, say)
        sc = _score(rb[0].state, rb[0].T_ref_board, cand.obs_start, obs.n, search.cap_px) if np.isfinite(rb[0].rms_px) else np.inf
        t = _Try(cand, rb[0], rb[1], prior, sc)
        tries.append(t)
        cand.record["hyperbola1_score_px"] = None if not np.isfinite(sc) else float(sc)
        say(f"  start f {cand.f:.0f} px, a/b {cand.ecc}: hyperbola:1 {sc:.3f} px on all {obs.n} corners")
        return t

    for cand in search.ranked[:N_FULL_STARTS]:
        full(cand)
    top = min(tries, key=lambda t: t.score_px)
    if np.isfinite(top.score_px):
        _refine_focal(top, search, full)
    return min(tries, key=lambda t: t.score_px)


def _refine_focal(top: _Try, search: _StartSearch, full: Callable[[_Candidate], _Try]) -> None:
    """Full solves (``full``) at ``top``'s focal length times F_REFINE ** k: walking downhill in steps of one (at
    most F_WALK), then at the vertex of the parabola through the lowest and its two neighbours."""
    f0, e0 = top.cand.f, top.cand.ecc
    pts: dict[float, float] = {0.0: top.score_px}

    def at(k: float) -> float:
        if k not in pts:
            c = search.make(f0 * F_REFINE ** k, e0)
            pts[k] = full(c).score_px if c is not None else np.inf
        return pts[k]

    step = -1.0 if at(-1.0) < at(1.0) else 1.0
    k = 0.0
    while abs(k + step) <= F_WALK and at(k + step) < at(k):
        k += step
    at(k - 1.0), at(k + 1.0)
    ym, y0, yp = pts[k - 1.0], pts[k], pts[k + 1.0]
    curv = ym - 2 * y0 + yp
    if np.isfinite(curv) and curv > 0:
        x = float(np.clip(0.5 * (ym - yp) / curv, -0.5, 0.5))
        if abs(x) > 0.05:
            at(k + x)


def _no_start(inp: _Inputs, obs: Observations, per_image, rim, rim_why: str, search: _StartSearch) -> Calibration:
    """The calibration written when no central start fits the detected boards."""
    v = Verdict()
    v.check("solver_converged", False, True, False, "no central start fits the detected boards")
    doc = {"schema": SINGLE_SCHEMA, "converged": False, "solver_converged": False,
           "reason": "no central start fits the detected boards", "per_image": per_image, "rim": rim,
           "rim_reason": rim_why, "start_search": search.record, "plausibility": v.to_dict(),
           "corner_accounting": {"detected": int(obs.n), "kept": 0, "rejected": {},
                                 "dropped_at_start": {"no central start fits the detected boards": int(obs.n)}}}
    return Calibration.from_dict(doc).save(inp.out)


def _single_dict(inp: _Inputs, spec, fit: _SingleFit, win: _Try, rim, rim_why: str, search: _StartSearch,
              per_image, seconds: float) -> dict[str, Any]:
    """CALIB.json of a single-mirror calibration without the fit's own sections (:func:`_fit_sections`)."""
    res, r = fit.res, fit.res.result
    cols, rows = inp.pattern
    return {
        "schema": SINGLE_SCHEMA, "model": spec.name, "converged": False,
        "solver_converged": bool(res.converged), "reason": res.reason,
        "images_dir": str(inp.images_dir), "pattern": [cols, rows], "square_mm": inp.square_mm,
        "corners": None if inp.corners is None else str(inp.corners),
        "held_fixed": {"distance_mm": inp.distance_mm, "focal_px": win.cand.f,
                       "why": "scale and focal length trade against the mirror's size and shape (see module doc)"},
        "rim": rim, "rim_reason": rim_why, "start_search": search.record,
        "priors": {**win.prior_of(r.state).to_dict(), "sigma_pp_px": win.prior_of.sigma_pp,
                   "corner_noise_px": CORNER_NOISE_PX,
                   "row_scale": "each prior row is (x - mean) / sigma * corner_noise_px, beside corner residuals in "
                                "px: the Gaussian's sigma in the rows above is sigma / corner_noise_px",
                   "centre_px": list(win.prior_of.centre),
                   "camera_hold": fit.camera_hold,
                   "camera_hold_why": "a richer model's camera (centre, rotation, principal point) ~ N(the symmetric "
                                      "reference fit's, camera_hold): its extra terms trade with the camera's pose"},
        "stages": [st.to_dict() for st in res.stages], "per_image": per_image, "timing_s": seconds,
    }


def _fit_sections(doc: dict[str, Any], inp: _Inputs, fit: _SingleFit, win: _Try, obs: Observations,
                  dropped: list[dict[str, Any]], say) -> None:
    """The fit's sections of ``doc`` (RMS over the kept and over every mapped corner, images used, rejections and
    start drops, the corners passed to the solve, state, gauge), the per-image counts, the corner accounting, the
    reference fit and the verdict."""
    r, obs_start, r0 = fit.res.result, win.cand.obs_start, win.cand.result
    rejected = [dict(x) for x in r.rejected]
    e = np.linalg.norm(r.residuals_px, axis=1)
    e_all, n_unmapped = _errors_all(r, obs_start)
    doc.update({"rms_px": r.rms_px, "n_points": int(r.obs.n),
                "rms_all_px": float(np.sqrt(np.mean(e_all ** 2))) if e_all.size else float("nan"),
                "n_points_all": int(e_all.size),
                "images_used": sorted(set(r.obs.frame_labels[i] for i in set(r.obs.frame.tolist()))),
                "rejected": rejected, "dropped_at_start": dropped,
                "solver_inputs": {"observations": obs_start.to_dict(),
                                  "note": "the corners the start passed to the solve (board numbering fixed)"},
                "state": r.state.to_dict(), "gauge": list(r.layout.gauge)})
    per_image = doc["per_image"]
    for pi in per_image:
        if pi["image"] in r.obs.frame_labels:
            sel = r.obs.frame == r.obs.frame_labels.index(pi["image"])
            pi["n_used"] = int(sel.sum())
            pi["rms_px"] = float(np.sqrt(np.mean(e[sel] ** 2))) if sel.any() and len(e) == len(sel) else None
    acc = _account(per_image, int(obs.n), int(r.obs.n), rejected, dropped, int(e_all.size), n_unmapped)
    doc["corner_accounting"] = acc.to_dict()
    ref = fit.reference
    if ref is not None:
        doc["reference_fit"] = {"model": ref[0], "rms_px": ref[1].rms_px,
                                "principal_point_px": [ref[1].state.intrinsics[0].cx, ref[1].state.intrinsics[0].cy]}
    _plausibility(r, ref, win.prior_of, doc["rms_all_px"], doc["n_points_all"], int(obs.n),
                  int(obs_start.n - len(r0.rejected)), MAX_RMS_PX if inp.max_rms_px is None else inp.max_rms_px
                  ).settle(doc, fit.res.converged)
    say(acc.line())


def calibrate_single(images_dir: str | Path, pattern: tuple[int, int], square_mm: float, model: str, out: str | Path, *,
                     corners: str | Path | None = None, distance_mm: float = 100.0, workers: int = 2,
                     echo: Callable[[str], None] | None = None, max_rms_px: float | None = None) -> Calibration:
    """Calibrate one real mirror camera from the board images in ``images_dir`` (or the corners file
    ``corners``); writes ``out`` (its :class:`~.calibration.Calibration`) and returns the result -- a
    failed one too, with its reason.  ``distance_mm``: the pinhole-to-vertex distance held fixed (the scale
    gauge); ``workers``: processes for corner detection; ``max_rms_px``: the verdict's RMS limit (None:
    MAX_RMS_PX)."""
    t0 = time.perf_counter()
    say = echo or (lambda m: None)
    spec = parse_model(model)
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise InputError("not a folder", source=str(images_dir))
    inp = _Inputs(images_dir, tuple(pattern), square_mm, corners, distance_mm, max_rms_px, out)
    names, dets, board, numbering = _detections(inp, workers)
    first = images_dir / names[0]
    try:
        H, W = read_image(first).shape[:2]
    except InputError as e:
        raise InputError("cannot read the first image (for the image size)", source=str(first)) from e
    obs, per_image = _observations(names, dets, board)
    # -- start: the rim, then the best central hyperbola (focal length, eccentricity) on the same corners --
    rim, rim_why = _rim_from_images(images_dir, names, (W, H))
    say(f"rim: centre ({rim['centre_px'][0]:.1f}, {rim['centre_px'][1]:.1f}) px, radius {rim['radius_px']:.1f} px "
        f"from {rim['n_images']} images" if rim else f"rim: {rim_why}; the start uses the image centre and the corners' extent")
    search = _start_search(obs, (W, H), rim, distance_mm, inp.pattern, numbering, say)
    if not search.ranked:
        return _no_start(inp, obs, per_image, rim, rim_why, search)
    win = _focal_search(search, obs, rim, (W, H), distance_mm, say)
    cand = win.cand
    cand.record["chosen"] = True
    start_name = f"central hyperbola, f {cand.f:.0f} px, a/b {cand.ecc}"
    dropped = _start_drops(obs, cand.failed, cand.result, start_name)
    say(f"start: f {cand.f:.0f} px, hyperbola eccentricity a/b {cand.ecc}, board-only {cand.score_px:.2f} px on all corners")
    # the solve: mirror model, camera tilt/decentre (not its distance; its roll as the model allows), principal point, boards
    fit = _solve_single(win, spec, say)
    r = fit.res.result
    doc = _single_dict(inp, spec, fit, win, rim, rim_why, search, per_image, time.perf_counter() - t0)
    if r is not None:
        _fit_sections(doc, inp, fit, win, obs, dropped, say)
    cols, rows = inp.pattern
    doc["redo"] = redo_command("calibrate-single", (images_dir,), {
        "pattern": f"{cols}x{rows}", "square-mm": square_mm, "corners": corners, "model": spec.name, "out": out,
        "distance-mm": distance_mm, "max-rms-px": max_rms_px})
    cal = Calibration.from_dict(doc).save(out)
    if r is not None and len(r.residuals_px) == r.obs.n:
        from .plots import residual_maps

        residual_maps(r, Path(out).with_name(Path(out).stem + ".residuals.png"), f"{spec.name} on {images_dir.name}")
    return cal


def _solve_stage(state: RigState, obs: Observations, Tb: np.ndarray, spec, hyp, prior_of, say, reg: float = 0.0):
    """One model stage from ``state`` (its surface replaced by ``spec``'s start), the pp prior and the bounds
    of that model (``prior_of(state)``)."""
    from .run import model_state, solve_model

    if spec.kind in ("poly", "polyfourier") and obs.n:
        # the polynomial is fitted to the previous surface over a band of radii and then used over the whole
        # range: over the whole range (out to where the pinhole sees the corners' extent) an even polynomial
        # can miss a near-conical hyperbola by 0.1 mm (pixels); over the corners' radii alone it can run off
        # just beyond them.  So three bands are tried -- the corners' radii, those with a quarter of their span
        # each side, the whole range -- and the start that fits the corners best (capped RMS) is used.
        from .problem import evaluate

        ev = evaluate(state, Tb, obs, None)
        rad = np.hypot(ev.start_xy[ev.valid, 0], ev.start_xy[ev.valid, 1])
        full = state.r_ranges[0]
        bands = [full]
        if rad.size > 10:
            lo, hi = float(rad.min()), float(rad.max())
            bands += [(max(full[0], lo), min(full[1], hi)),
                      (max(full[0], lo - 0.25 * (hi - lo)), min(full[1], hi + 0.25 * (hi - lo)))]
        starts = [replace(model_state(replace(state, r_ranges=(b,)), spec), r_ranges=state.r_ranges) for b in bands]
        s = min(starts, key=lambda st: _score(st, Tb, obs, obs.n, 10.0))
    else:
        s = model_state(state, spec, hyperbolas=hyp) if spec.kind != "spline" else state
    prior = prior_of(s)
    return solve_model(s, Tb, obs, replace(SolveOptions(), reg_weight=reg), spec.name, log=say, intrinsics={0: ("cx", "cy")},
                       board_centre=obs.board_points.mean(0), camera_fixed={0: (5,)}, prior=prior)


def _solve_single(win: _Try, spec, say) -> _SingleFit:
    """The requested model from the winning ``hyperbola:1`` fit; for a model with more freedom than a
    rotationally symmetric one, also the symmetric fit it is judged against (``reference``)."""
    from .run import DEFAULT_REG, model_state

    out = CalibrationResult(spec.name, None)
    h1, obs = win.result, win.cand.result.obs
    prior_of = win.prior_of
    out.stages += win.stages
    reference = None
    r = h1

    def held(ref_result):
        """The priors plus the camera held near ``ref_result``'s: centre (CAMERA_HOLD_MM), rotation
        (CAMERA_HOLD_RAD) and principal point (f tan CAMERA_HOLD_RAD)."""
        from .problem import ParamPrior, PosePrior

        K0 = ref_result.state.intrinsics[0]
        s_pp = K0.fx * np.tan(CAMERA_HOLD_RAD)
        k = 1.0 / CORNER_NOISE_PX          # rows scaled as the principal point prior's (see _prior_maker)
        pose = PosePrior((np.eye(4),), (ref_result.state.T_ref_cam[0],), k * CAMERA_HOLD_RAD, k * CAMERA_HOLD_MM)
        pp = ParamPrior((("intrinsics", 0, 2, K0.cx, k * s_pp), ("intrinsics", 0, 3, K0.cy, k * s_pp)), (),
                        (f"principal point ~ N(the reference fit's, {s_pp:.1f} px)",))
        return lambda state: (prior_of(state), pose, pp)

    if spec.name != "hyperbola:1" and np.isfinite(h1.rms_px):
        s1 = h1.state.surfaces[0]
        if spec.kind == "spline":
            s2 = model_state(h1.state, spec, bases={0: s1})
            # all the corners again (as in calibrate_observations): this stage's rejections are the result's
            r, st = _solve_stage(s2, obs, h1.T_ref_board, spec, None, held(h1), say, DEFAULT_REG)
            reference = ("hyperbola:1", h1)
        elif spec.kind == "polyfourier":
            base = parse_model(f"poly:{spec.args[0]}")
            rp, st = _solve_stage(h1.state, obs, h1.T_ref_board, base, None, prior_of, say)
            out.stages += st
            reference = (base.name, rp)
            r, st = _solve_stage(rp.state, obs, rp.T_ref_board, spec, None, held(rp), say)
        else:
            hyp = {0: (float(np.mean(s1.a)), float(np.mean(s1.b)), 0.0)}
            richer = spec.kind == "hyperbola"
            r, st = _solve_stage(h1.state, obs, h1.T_ref_board, spec, hyp, held(h1) if richer else prior_of, say)
            if richer:
                reference = ("hyperbola:1", h1)
        out.stages += st
    out.result, out.converged, out.reason = r, r.converged, r.reason
    if spec.name != "hyperbola:1" and not np.isfinite(h1.rms_px):
        out.converged = False
        out.reason = f"{spec.name} not fitted: the hyperbola:1 stage it starts from failed ({h1.reason})"
    camera_hold = ({"centre_mm": CAMERA_HOLD_MM, "rotation_rad": CAMERA_HOLD_RAD,
                    "principal_point_px": float(reference[1].state.intrinsics[0].fx * np.tan(CAMERA_HOLD_RAD))}
                   if reference is not None else None)
    return _SingleFit(out, reference, camera_hold)


def _rim_from_images(images_dir: Path, names: list[str], size: tuple[int, int], n_max: int = 15
                     ) -> tuple[dict[str, Any] | None, str]:
    """The mirror's rim (:func:`mirrorlab.detect.rim.find_rim`) on the median of up to ``n_max`` of the
    images (the median removes the boards, the rim stays); ``(None, why)`` when there is none."""
    from ..detect.rim import find_rim

    files = [images_dir / n for n in names if (images_dir / n).is_file()]
    if not files:
        return None, "no images to find the rim in"
    files = [files[i] for i in np.unique(np.linspace(0, len(files) - 1, min(n_max, len(files))).round().astype(int))]
    grey = []
    for p in files:
        try:
            a = read_image(p)
        except InputError:
            continue
        a = a[..., :3].astype(np.float32).mean(-1) if a.ndim == 3 else a.astype(np.float32)
        if a.shape == (size[1], size[0]):
            grey.append(a)
    if not grey:
        return None, "no readable image of the calibration's size"
    med = np.median(np.stack(grey), axis=0)
    if float(np.ptp(med)) < 1e-6 * max(1.0, float(np.abs(med).max())):
        return None, "the images are uniform (no rim to find)"
    fit, why = find_rim(med)
    if fit is None:
        return None, why
    a, b = fit.ellipse.axes
    return {"centre_px": [float(v) for v in fit.centre], "radius_px": float(np.sqrt(a * b)), "axes_px": [float(a), float(b)],
            "rms_px": float(fit.ellipse.rms_px), "n_edges": int(fit.n_edges),
            "centre_sigma_px": float(fit.ellipse.rms_px * np.sqrt(2.0 / max(fit.n_edges, 1))),
            "n_images": len(grey), "method": "mirrorlab.detect.rim.find_rim on the per-pixel median of the images"}, "found"


def _edge_radius_mm(a: float, b: float, D: float, tan_theta: float) -> float | None:
    """Radius (mm) of the hyperbola point the pinhole at ``(0, 0, D)`` sees at ``tan_theta`` from its axis
    (``r / (D - z(r)) = tan_theta``, increasing in r); None beyond the asymptote's angle."""
    def g(r):
        return r / (D - (b - b / a * np.sqrt(r * r + a * a))) - tan_theta
    hi = 50.0 * D
    if g(hi) <= 0:
        return None
    lo = 0.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if g(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


def _score(state: RigState, Tb: np.ndarray, obs_start: Observations, n_total: int, cap_px: float) -> float:
    """RMS (px) over *all* ``n_total`` detected corners, each distance capped at ``cap_px``; the corners a
    start could not use (no board pose, no reflection point) count as ``cap_px``: every candidate is
    judged on the same corners, so none wins by dropping the hard ones."""
    from .problem import evaluate

    ev = evaluate(state, Tb, obs_start, None)
    e = np.where(ev.valid, np.linalg.norm(ev.residual.reshape(-1, 2), axis=1), cap_px)
    e = np.minimum(np.nan_to_num(e, nan=cap_px), cap_px)
    return float(np.sqrt((np.sum(e ** 2) + (n_total - obs_start.n) * cap_px ** 2) / n_total))


def _start_candidate(obs: Observations, size: tuple[int, int], centre: tuple[float, float], R_px: float, margin: float,
                     D: float, f: float, ecc: float, pattern: tuple[int, int], numbering: bool, cap: float
                     ) -> tuple[dict[str, Any], _Candidate | None]:
    """One start: a central hyperbola (``f``, ``a/b = ecc``, pinhole at its outer focus ``D`` from the vertex)
    centred on ``centre``, its modelled radii up to where the pinhole sees ``R_px`` (times ``margin``); board poses and a few
    board-only iterations; scored on all the corners.  ``(record, candidate or None)``."""
    W, H = size
    b = D / (1.0 + np.sqrt(1.0 + ecc * ecc))
    a = ecc * b
    row: dict[str, Any] = {"f_px": float(f), "ecc": float(ecc)}
    r_edge = _edge_radius_mm(a, b, D, R_px / f)      # the mirror's radius the pinhole sees at R_px
    if r_edge is None:
        row["skipped"] = "this hyperbola never reaches the corners' angle"
        return row, None
    st = _start_state(W, H, f, ecc, D, centre[0], centre[1], margin * r_edge)
    try:
        Tb, o2, failed = init_board_poses(st, obs, pattern, fix_numbering=numbering)
        if len(failed) > obs.n_frames // 2:
            row["skipped"] = f"board poses of {len(failed)} of {obs.n_frames} images not initialised"
            return row, None
        lay = Layout.build(st, o2.n_frames, surfaces=False, rig=False, board_centre=obs.board_points.mean(0))
        r = solve(st, Tb, o2, lay, SolveOptions(max_iter=6, outlier_rounds=0))
    except (ValueError, np.linalg.LinAlgError) as e:
        row["skipped"] = f"{type(e).__name__}: {e}"
        return row, None
    if not np.isfinite(r.rms_px):
        row["skipped"] = r.reason
        return row, None
    sc = _score(st, r.T_ref_board, o2, obs.n, cap)
    row["score_px"] = sc
    return row, _Candidate(float(f), float(ecc), st, r, o2, failed, sc, row)


def _start_search(obs: Observations, size: tuple[int, int], rim: dict[str, Any] | None, D: float,
                  pattern: tuple[int, int], numbering: bool, say) -> _StartSearch:
    """Every (focal length, eccentricity) of the grid (:func:`_start_candidate`), centred on the rim (or the
    image centre), the mirror's edge where the rim is seen (or beyond the corners), each scored on all the
    corners (:func:`_score`).  Returns the candidates ranked (the best one per focal length, best first),
    a function that makes one more candidate, and the record."""
    W, H = size
    if rim is not None:
        centre = tuple(rim["centre_px"])
        R_px = rim["radius_px"]
    else:
        centre = ((W - 1) / 2.0, (H - 1) / 2.0)
    R_corners = float(np.max(np.hypot(obs.px[:, 0] - centre[0], obs.px[:, 1] - centre[1])))
    if rim is None:
        R_px = R_corners
    # the modelled mirror covers the corners with a margin (not the whole rim: a fitted polynomial
    # beyond the data runs wild, and the reflection search with it)
    R_model, margin = min(R_px, 1.1 * R_corners), 1.15
    cap = float(np.clip(0.02 * R_px, 3.0, 20.0))
    rec: list[dict[str, Any]] = []
    cands = []

    def make(f: float, ecc: float) -> _Candidate | None:
        row, c = _start_candidate(obs, size, centre, R_model, margin, D, f, ecc, pattern, numbering, cap)
        rec.append(row)
        return c

    for kf in F_GRID:
        for ecc in ECC_GRID:
            c = make(kf * R_px, ecc)
            if c is not None:
                cands.append(c)
    by_f: dict[float, _Candidate] = {}
    for c in cands:
        if c.f not in by_f or c.score_px < by_f[c.f].score_px:
            by_f[c.f] = c
    ranked = sorted(by_f.values(), key=lambda c: c.score_px)
    if ranked:
        say(f"start search: {len(cands)} of {len(rec)} candidates fit; best f {ranked[0].f:.0f} px "
            f"a/b {ranked[0].ecc} at {ranked[0].score_px:.2f} px (capped at {cap:.1f} px) on all {obs.n} corners")
    return _StartSearch(ranked, cap, make,
                        {"candidates": rec, "cap_px": cap, "centre_px": list(centre), "rim_radius_px": R_px,
                         "modelled_radius_px": R_model, "modelled_radius_margin": margin,
                         "centre_from": "rim" if rim is not None else "image centre (no rim found)",
                         "f_over_rim_radius": list(F_GRID), "ecc": list(ECC_GRID), "n_full_starts": N_FULL_STARTS,
                         "f_refine_ratio": F_REFINE,
                         "score": "RMS over all detected corners, each capped at cap_px; unusable corners count cap_px"})


def _prior_maker(rim: dict[str, Any] | None, size: tuple[int, int], D: float, f: float):
    """``state -> ParamPrior``: the principal point near the rim's centre, hyperbola a and b within bounds."""
    from .problem import ParamPrior

    W, H = size
    if rim is not None:
        c = rim["centre_px"]
        sig = float(np.hypot(rim["centre_sigma_px"], f * np.tan(TILT_ALLOWANCE_RAD)))
        why_pp = (f"principal point ~ N(rim centre, {sig:.1f} px): the rim's centre error and a "
                  f"{np.degrees(TILT_ALLOWANCE_RAD):.0f} deg tilt of the camera from the mirror axis at f {f:.0f} px")
    else:
        c = [(W - 1) / 2.0, (H - 1) / 2.0]
        sig = 0.1 * min(W, H)
        why_pp = f"principal point ~ N(image centre, {sig:.1f} px): no rim found, a weak prior"
    lo, hi = D / 100.0, 3.0 * D
    why_ab = (f"hyperbola a, b in [{lo:g}, {hi:g}] mm (1/100 to 3 times the held camera distance): beyond, the "
              f"hyperbola runs off along its paraboloid limit")

    def make(state: RigState) -> ParamPrior:
        s_row = sig / CORNER_NOISE_PX      # the row (x - mean) / sigma * noise: Bayes' weight beside px residuals
        g = (("intrinsics", 0, 2, float(c[0]), s_row), ("intrinsics", 0, 3, float(c[1]), s_row))
        s = state.surfaces[0]
        bounds = ()
        why = (why_pp,)
        if isinstance(s, InterpolatedHyperbolas):
            bounds = tuple(("surface", 0, k, lo, hi, 1e-3 * D) for k in range(s.n_params))
            why += (why_ab,)
        return ParamPrior(g, bounds, why)

    make.sigma_pp = sig
    make.centre = (float(c[0]), float(c[1]))
    return make


def _plausibility(r, ref, prior_of, rms_all: float, n_all: int, n_detected: int, n_solve: int, max_rms_px: float
                  ) -> Verdict:
    """The verdict (:mod:`.verdict`): the checks every calibration makes, and the single camera's own; ``ref``
    (the symmetric fit a richer model started from, None for a symmetric model) for the camera-move checks."""
    v = Verdict()
    solve_checks(v, r.converged, r.reason, r.rms_px, r.obs.n, n_solve, max_rms_px=max_rms_px)
    used = r.obs.n / max(n_detected, 1)
    v.check("fraction_of_detected_corners_kept", used, MIN_USED_FRACTION, used >= MIN_USED_FRACTION,
            f"only {used:.0%} of the {n_detected} detected corners are kept (the rest dropped at the start or "
            f"rejected)")
    v.note("rms_all_px", rms_all, f"over all {n_all} mapped corners of {n_detected} detected (bad detections included)")
    K = r.state.intrinsics[0]
    off = float(np.hypot(K.cx - prior_of.centre[0], K.cy - prior_of.centre[1]))
    v.check("principal_point_from_prior_centre_px", off, 3 * prior_of.sigma_pp, off <= 3 * prior_of.sigma_pp,
            f"principal point {off:.1f} px from the rim centre (3 sigma of its prior: {3 * prior_of.sigma_pp:.1f} px)")
    at = prior_of(r.state).at_bounds(r.state)
    v.check("parameters_at_bounds", at, [], not at, "parameters at a bound: " + "; ".join(at))
    if ref is not None:
        name, rr = ref
        K0 = rr.state.intrinsics[0]
        moved = float(np.hypot(K.cx - K0.cx, K.cy - K0.cy))
        c_mm = float(np.linalg.norm(r.state.T_ref_cam[0][:3, 3] - rr.state.T_ref_cam[0][:3, 3]))
        lim = K0.fx * np.tan(PP_MOVE_LIMIT_RAD)
        lim_mm = CAMERA_MOVE_LIMIT * float(np.linalg.norm(rr.state.T_ref_cam[0][:3, 3]))
        v.check("principal_point_moved_from_" + name + "_px", moved, lim, moved <= lim,
                f"the model's extra freedom moved the camera: principal point {moved:.1f} px from {name}'s "
                f"(limit {lim:.1f} px: f tan {np.degrees(PP_MOVE_LIMIT_RAD):g} deg), camera centre {c_mm:.2f} mm")
        v.check("camera_centre_moved_from_" + name + "_mm", c_mm, lim_mm, c_mm <= lim_mm,
                f"the model's extra freedom moved the camera centre {c_mm:.2f} mm from {name}'s (limit "
                f"{lim_mm:.2f} mm: {CAMERA_MOVE_LIMIT:.0%} of the camera distance)")
    return v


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
             dropped: list[dict[str, Any]], n_all: int, n_unmapped: int) -> CornerAccounting:
    """The corner accounting (detected = kept + rejected + dropped at the start); each image's row gets its counts."""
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
    acc = CornerAccounting(n_detected, n_kept, count(rejected), count(dropped),
                           sum(1 for pi in per_image if not pi["found"]), n_all, n_unmapped)
    total = n_kept + len(rejected) + len(dropped)
    if total != n_detected:   # a bookkeeping error of this module, never a property of the data
        raise RuntimeError(f"corner accounting: {n_detected} detected but {total} accounted for")
    return acc
