"""Score a calibration on an independent test dataset, against the renderer's ground truth.

Protocol (Jud et al.: calibrate on one set of images, evaluate on another):

1. detect the test boards; estimate each test board pose with the calibrated rig held fixed
   (both cameras); ``test_reprojection_rms_px`` is the per-corner Euclidean RMS of that fit;
2. triangulate every test corner seen by two cameras (midpoint of the two back-projected rays of
   the calibrated model) and compare with the true 3D corner (``triangulation_rms_mm``);
3. compare each calibrated mirror surface with the true (deformed) one over the region the
   cameras use (the radii of the test reflection points), after removing the gauge freedom:
   board poses are free, so the images do not fix where the rig as a whole is -- one rigid
   transform of the calibrated rig (6 DOF, shared by both mirrors; it includes the rotation
   about the axis that symmetric models leave open) is fitted to the true surfaces and removed.
   Nothing per mirror is removed: a mirror placed wrongly relative to the other shows up.
   ``height_*`` are heights in the true mirror frame (um), ``normal_rms_mrad`` the angle between
   the calibrated and the true normals.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from ..calibrate.calibration import Calibration
from ..calibrate.dataset import detect_dataset, load_dataset, observations_from_views
from ..calibrate.problem import RigState
from ..calibrate.run import fit_boards_to_rig
from ..calibrate.synthetic import board_grid
from ..calibrate.uncertainty import ReprojectionUncertainty, SurfacePrediction, TriangulationUncertainty, used_bands
from ..errors import InputError
from ..frames import invert_T, rotation_from_rotvec
from ..geometry.align import kabsch
from ..geometry.projection import backproject
from ..geometry.rays import ray_midpoints
from ..serialize import DocumentResult, read_json, write_json_atomic

__all__ = ["SCORE_SCHEMA", "ScoreSummary", "MirrorScore", "score_calibration", "fit_test_boards", "align_gauge", "surface_errors", "GAUGE_NOTE",
           "triangulate_corners", "TriangulationScore", "RangeBand", "ScorePrediction", "RANGE_BANDS_MM"]

SCORE_SCHEMA = "mirrorlab.score/1"
GAUGE_NOTE = ("one rigid transform (6 DOF) of the whole calibrated rig, fitted to the true mirror surfaces: the board "
              "poses are free, so the images do not observe where the rig is; it includes the rotation about the axis "
              "that rotationally symmetric models cannot observe. Nothing is removed per mirror.")


def _delta(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rotation_from_rotvec(p[:3])
    T[:3, 3] = p[3:]
    return T


def _heights(state: RigState, T_true_ref: dict[int, np.ndarray], true_surfaces, G: np.ndarray, samples):
    """Height errors (mm) of calibrated samples mapped by ``G`` (ref_cal -> ref_true) into each true mirror frame."""
    out = []
    for m, (R, P) in samples.items():
        s = state.surfaces[m]
        q = s.point(R, P).reshape(-1, 3)
        T = T_true_ref[m] @ G @ state.T_ref_mirror[m]    # cal mirror frame -> true mirror frame
        p = q @ T[:3, :3].T + T[:3, 3]
        out.append(p[:, 2] - true_surfaces[m].sag_xy(p[:, 0], p[:, 1]))
    return out


def align_gauge(state: RigState, T_true_ref: dict[int, np.ndarray], true_surfaces, samples, *, iters: int = 8) -> np.ndarray:
    """Rigid ``G`` (ref_cal -> ref_true) minimising the height errors of all mirrors together."""
    G = np.eye(4)
    for _ in range(iters):
        h0 = np.concatenate(_heights(state, T_true_ref, true_surfaces, G, samples))
        J = np.empty((len(h0), 6))
        for k in range(6):
            d = np.zeros(6)
            d[k] = 1e-6
            J[:, k] = (np.concatenate(_heights(state, T_true_ref, true_surfaces, _delta(d) @ G, samples)) - h0) / 1e-6
        # damped: a direction the surfaces do not constrain (the rotation about the axis of nearly
        # symmetric mirrors) must not take a large step that the linearisation cannot follow
        A = J.T @ J
        step = -np.linalg.solve(A + 1e-6 * np.trace(A) / 6 * np.eye(6), J.T @ h0)
        G = _delta(step) @ G
        if np.linalg.norm(step) < 1e-12:
            break
    return G


def surface_errors(state: RigState, T_true_ref, true_surfaces, G, r_bands: dict[int, tuple[float, float]], *,
                   n_r: int = 60, n_phi: int = 360) -> dict[int, dict[str, Any]]:
    """Per mirror: height error map (um) and its statistics over ``r_bands`` (mm, calibrated frame)."""
    res = {}
    for m, (r0, r1) in r_bands.items():
        r = np.linspace(r0, r1, n_r)
        phi = 2 * np.pi * np.arange(n_phi) / n_phi
        R, P = np.meshgrid(r, phi, indexing="ij")
        s = state.surfaces[m]
        q = s.point(R, P).reshape(-1, 3)
        nq = s.normal(R, P).reshape(-1, 3)
        T = T_true_ref[m] @ G @ state.T_ref_mirror[m]
        p = q @ T[:3, :3].T + T[:3, 3]
        n_cal = nq @ T[:3, :3].T
        h = p[:, 2] - true_surfaces[m].sag_xy(p[:, 0], p[:, 1])
        n_true = true_surfaces[m].normal_xy(p[:, 0], p[:, 1])
        ang = np.arccos(np.clip(np.sum(n_cal * n_true, axis=1), -1, 1))
        E = h.reshape(R.shape) * 1e3
        Es = E - E.mean()   # the shape error alone: without the mirror's piston (its distance from the camera)
        res[m] = {"r": R, "phi": P, "error_um": E, "rms_um": float(np.sqrt(np.mean(E ** 2))),
                  "piston_um": float(E.mean()), "shape_rms_um": float(np.sqrt(np.mean(Es ** 2))),
                  "max_um": float(np.max(np.abs(E))), "normal_rms_mrad": float(np.sqrt(np.mean(ang ** 2)) * 1e3),
                  "r_band_mm": [float(r0), float(r1)]}
    return res


@dataclass(frozen=True)
class MirrorScore:
    """One mirror's calibrated surface against the true one, over the radii the test corners use."""

    height_rms_um: float
    height_max_um: float
    normal_rms_mrad: float
    piston_um: float
    shape_rms_um: float
    r_band_mm: tuple[float, float]

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MirrorScore":
        return cls(float(d["height_rms_um"]), float(d["height_max_um"]), float(d["normal_rms_mrad"]), float(d["piston_um"]),
                   float(d["shape_rms_um"]), tuple(d["r_band_mm"]))


@dataclass(frozen=True)
class ScoreSummary(DocumentResult):
    """A score (SCORE.json is :meth:`to_dict`: the fields below and the rest of ``document``); ``path``: the file
    it was written to or read from (None for one made in memory)."""

    model: str
    test_reprojection_rms_px: float
    test_reprojection_rms_all_px: float | None
    triangulation_rms_mm: float | None
    mirrors: Mapping[str, MirrorScore]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)
    path: Path | None = None

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ScoreSummary":
        return cls(str(d["model"]), float(d["test_reprojection_rms_px"]), d.get("test_reprojection_rms_all_px"),
                   d.get("triangulation_rms_mm"), {n: MirrorScore.from_dict(e) for n, e in d["mirrors"].items()}, dict(d))

    @classmethod
    def load(cls, path: str | Path) -> "ScoreSummary":
        return replace(cls.from_dict(read_json(path)), path=Path(path))

    @property
    def test_reprojection_rms_predicted_px(self) -> float | None:
        """What the calibration's covariance predicted for the test reprojection (None without one)."""
        return self.document.get("test_reprojection_rms_predicted_px")

    @property
    def triangulation_rms_predicted_mm(self) -> float | None:
        return self.document.get("triangulation_rms_predicted_mm")

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab score`` prints (ending with where the score was written, when it was)."""
        ms = "; ".join(f"{n}: height rms {e.height_rms_um:.2f} um, max {e.height_max_um:.2f} um, normals "
                       f"{e.normal_rms_mrad:.3f} mrad" for n, e in self.mirrors.items())
        tri = self.triangulation_rms_mm
        wrote = "" if self.path is None else f"; wrote {self.path}"
        return [f"{self.model}: test reprojection rms {self.test_reprojection_rms_px:.4f} px; triangulation rms "
                f"{'n/a' if tri is None else f'{tri:.3f} mm'}; {ms}{wrote}"]


def fit_test_boards(state: RigState, obs, pattern: tuple[int, int]):
    """Step 1 of the protocol: each test board's pose estimated with the calibrated rig ``state`` held
    fixed (both cameras): :func:`mirrorlab.calibrate.run.fit_boards_to_rig`."""
    return fit_boards_to_rig(state, obs, pattern)


class _TestFit(NamedTuple):
    """Step 1 of the protocol (:func:`fit_test_boards`): the solve, the observations renumbered as the boards were
    initialised, the frames not initialised, and the RMS (px) and per-corner errors over every detected corner."""

    result: Any
    obs: Any
    failed: dict[int, str]
    rms_all_px: float | None
    errors_all_px: np.ndarray


class _Truth(NamedTuple):
    """The truth as rendered, per calibrated mirror index: its world pose, the true reference -> true mirror
    transform, its true surface."""

    T_world: dict[int, np.ndarray]
    T_true_ref: dict[int, np.ndarray]
    surfaces: dict[int, Any]


def _scored(calib_path: Path, test_dir, max_frames: int | None):
    """``(calibration, test dataset)``: refused when the calibration failed or the dataset is of another scene or
    other cameras."""
    calibration = Calibration.load(calib_path)
    if not calibration.ok:
        raise InputError(f"the calibration has no result to score ({calibration.reason or 'failed'})", field="state",
                         source=str(calib_path))
    ds = load_dataset(test_dir, max_frames)
    if ds.scene_name != calibration.scene:
        raise InputError(f"the test dataset is of scene {ds.scene_name!r}, the calibration of "
                         f"{calibration.scene!r}", field="scene_name", source=str(ds.manifest_path))
    if sorted(calibration.rig.camera_names) != sorted(ds.camera_names()):
        raise InputError("the test dataset's cameras differ from the calibration's", field="rig.cameras",
                         source=str(ds.manifest_path))
    if calibration.scale is not None:          # (a CALIB.json written before the scale was recorded is taken as is)
        calibration.require_scale(ds.scale, None)
    return calibration, ds


def _truth(ds, state: RigState) -> _Truth:
    rt = ds.as_built_rig()     # the truth exactly as rendered, read from the dataset
    names = state.mirror_names
    T_world_true = {m: rt.T_world_mirror(n) for m, n in enumerate(names)}
    T_true_ref = {m: invert_T(T_world_true[m]) @ T_world_true[0] for m in range(len(names))}  # true ref -> true mirror m
    return _Truth(T_world_true, T_true_ref, {m: rt.surfaces[rt.mirror_index(n)] for m, n in enumerate(names)})


def _surfaces(state: RigState, truth: _Truth, bands) -> tuple[np.ndarray, dict[int, dict[str, Any]]]:
    """Step 3: ``(G, per mirror its surface errors)``: the gauge fitted to the true surfaces over ``bands`` and
    the errors over them (:func:`surface_errors`)."""
    samples = {}
    for m, (lo, hi) in bands.items():
        R, P = np.meshgrid(np.linspace(lo, hi, 24), 2 * np.pi * np.arange(96) / 96, indexing="ij")
        samples[m] = (R, P)
    G = align_gauge(state, truth.T_true_ref, truth.surfaces, samples)
    return G, surface_errors(state, truth.T_true_ref, truth.surfaces, G, bands)


def _mirror_rows(names, surf: dict[int, dict[str, Any]], pred: ScorePrediction) -> dict[str, dict[str, Any]]:
    """SCORE.json's ``mirrors``: each mirror's surface figures and, where predicted, what the covariance predicted."""
    rows = {}
    for m, e in surf.items():
        row = {k: v for k, v in e.items() if k not in ("r", "phi", "error_um", "rms_um", "max_um")}
        if pred.reason is None:
            p_, noise = pred.surface(names[m])
            row.update({"height_rms_predicted_um": p_.height_rms_um, "piston_predicted_um": p_.piston_sigma_um,
                        "shape_rms_predicted_um": p_.shape_rms_um, "normal_rms_predicted_mrad": p_.normal_rms_mrad,
                        "height_rms_predicted_noise_um": noise.height_rms_um})
        row["height_rms_um"], row["height_max_um"] = e["rms_um"], e["max_um"]
        rows[names[m]] = row
    return rows


def _score_dict(calib_path: Path, calibration: Calibration, ds, fit: _TestFit, tri: TriangulationScore,
              mirrors: dict[str, dict[str, Any]], G: np.ndarray, pred: ScorePrediction, seconds: float) -> dict[str, Any]:
    """SCORE.json (``seconds``: the time to the score, the prediction's aside)."""
    r = fit.result
    doc: dict[str, Any] = {
        "schema": SCORE_SCHEMA, "calibration": str(calib_path), "model": calibration.model,
        "test_dataset": str(ds.folder),
        "test_reprojection_rms_px": r.rms_px, "n_test_points": int(r.obs.n), "n_test_boards": int(r.obs.n_frames),
        "test_reprojection_rms_all_px": fit.rms_all_px, "n_test_points_all": int(fit.errors_all_px.size),
        "test_rejected": len(r.rejected), "test_fit_converged": r.converged,
        "train_reprojection_rms_px": calibration.train_reprojection_rms_px,
        "triangulation_rms_mm": tri.rms_mm, "triangulation": tri.to_dict(),
        "mirrors": mirrors,
        "gauge_removed": GAUGE_NOTE,
        "gauge_transform_ref_cal_to_ref_true": G.tolist(),
        "gauge_translation_mm": float(np.linalg.norm(G[:3, 3])),
        "gauge_rotation_mrad": float(np.arccos(np.clip((np.trace(G[:3, :3]) - 1) / 2, -1, 1)) * 1e3),
        "failed_frames": {fit.obs.frame_labels[f]: w for f, w in fit.failed.items()},
        "timing_s": seconds,
        "predicted": pred.to_dict(),
    }
    if pred.reason is None:
        doc["test_reprojection_rms_predicted_px"] = pred.test_reprojection.rms_px.get(pred.part)
        doc["triangulation_rms_predicted_mm"] = (None if pred.triangulation is None else
                                                 pred.triangulation.rms_mm.get(pred.part))
    return doc


def _report(say, doc: Mapping[str, Any], tri: TriangulationScore, rms_px: float) -> None:
    """The score's figures, said as it goes (``echo``)."""
    for n, e in doc["mirrors"].items():
        say(f"mirror {n}: height rms {e['height_rms_um']:.2f} um, max {e['height_max_um']:.2f} um, normals "
            f"{e['normal_rms_mrad']:.3f} mrad over r {e['r_band_mm'][0]:.1f}..{e['r_band_mm'][1]:.1f} mm")
        if "height_rms_predicted_um" in e:
            say(f"  predicted: height rms {e['height_rms_predicted_um']:.2f} um (piston sigma {e['piston_predicted_um']:.2f}, "
                f"shape {e['shape_rms_predicted_um']:.2f}), normals {e['normal_rms_predicted_mrad']:.3f} mrad")
    for b in tri.by_range:
        say(f"triangulation at {b.range_mm[0] / 1000:g}-{b.range_mm[1] / 1000:g} m: rms {b.rms_mm:.3f} mm over {b.n} corners"
            + (f" (predicted {b.predicted[0]:.3f} mm)" if b.predicted is not None and b.predicted[0] else ""))
    if tri.rms_mm is not None:
        say(f"triangulation: rms {tri.rms_mm:.3f} mm over {tri.n} corners"
            + (f" (predicted {doc['triangulation_rms_predicted_mm']:.3f} mm)" if doc.get("triangulation_rms_predicted_mm") else ""))
    if doc.get("test_reprojection_rms_predicted_px") is not None:
        say(f"test reprojection: predicted {doc['test_reprojection_rms_predicted_px']:.4f} px "
            f"(measured {rms_px:.4f} px over the kept corners)")


def score_calibration(calib_path: str | Path, test_dir: str | Path, out: str | Path, *,
                      echo: Callable[[str], None] | None = None, workers: int = 2, plot: bool = True,
                      max_frames: int | None = None) -> ScoreSummary:
    """Score the calibration ``calib_path`` (CALIB.json) on the test dataset ``test_dir`` (its first ``max_frames``
    frames) against the truth it was rendered with (see the module) and write ``out`` (SCORE.json; with ``plot``
    the test residuals and surface error maps beside it).  ``workers``: processes for corner detection."""
    from ..calibrate.dataset import detection_cache

    t0 = time.perf_counter()
    say = echo or (lambda m: None)
    calib_path = Path(calib_path)
    calibration, ds = _scored(calib_path, test_dir, max_frames)
    state = calibration.rig
    cols, rows = ds.manifest.board.pattern
    board = board_grid(cols, rows, ds.manifest.board.square_mm)
    out = Path(out)
    views = detect_dataset(ds, detection_cache(out, ds), workers, echo)
    fit = _TestFit(*fit_test_boards(state, observations_from_views(views, state, board), (cols, rows)))
    r = fit.result
    say(f"test: {r.obs.n} corners in {r.obs.n_frames} board poses, reprojection rms {r.rms_px:.4f} px "
        f"({fit.rms_all_px:.4f} px over all {fit.errors_all_px.size} detected corners)")
    truth = _truth(ds, state)
    # region the cameras use: radii of the test reflection points on each mirror
    bands = used_bands(r.state, r.T_ref_board, r.obs)
    G, surf = _surfaces(state, truth, bands)
    # -- triangulation of corners seen by two cameras --------------------------------------------
    tri = _triangulation(r, ds, state, G, truth.T_world[0])
    seconds = time.perf_counter() - t0
    pred = _predicted(calibration, state, r, bands, tri)
    tri = tri.with_predicted(pred.by_range)
    doc = _score_dict(calib_path, calibration, ds, fit, tri, _mirror_rows(state.mirror_names, surf, pred), G, pred, seconds)
    _report(say, doc, tri, r.rms_px)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, doc)
    if plot:
        from ..calibrate.plots import residual_maps, surface_error_maps

        model = calibration.model
        residual_maps(r, out.with_name(out.stem + ".residuals.png"), f"test residuals, {model}")
        surface_error_maps({state.mirror_names[m]: e for m, e in surf.items()}, out.with_name(out.stem + ".surface.png"),
                           f"{model}: calibrated - true surface")
    return replace(ScoreSummary.from_dict(doc), path=out)


def triangulate_corners(state: RigState, obs, px: np.ndarray | None = None, cameras=(0, 1)):
    """Midpoint triangulation of every corner that both ``cameras`` see in ``obs`` (pixels ``px`` ``(N, 2)``,
    default ``obs.px``).  Returns ``(key, X_ref)``: ``key = frame * n_corners + corner`` ``(P,)`` sorted, and
    the points ``(P, 3)`` (mm, reference frame)."""
    px = obs.px if px is None else px
    key = obs.frame * len(obs.board_points) + obs.corner
    both = np.intersect1d(key[obs.camera == cameras[0]], key[obs.camera == cameras[1]])
    rays = []
    for c in cameras:
        s = obs.camera == c
        sel = np.isin(key[s], both)
        m = state.camera_mirror[c]
        bp = backproject(state.surfaces[m], state.intrinsics[c], state.T_mirror_cam(c), px[s][sel])
        T = state.T_ref_mirror[m]
        order = np.argsort(key[s][sel])
        rays.append(((bp.origin @ T[:3, :3].T + T[:3, 3])[order], (bp.direction @ T[:3, :3].T)[order]))
    X, *_ = ray_midpoints(rays[0][0], rays[0][1], rays[1][0], rays[1][1])
    return both, X


#: horizontal distance bands (mm, from the rig axis) of the triangulation figures by range
RANGE_BANDS_MM = ((150.0, 300.0), (300.0, 450.0), (450.0, 600.0), (600.0, 900.0), (900.0, 1500.0), (1500.0, 5000.0))


def _range_band(X_ref: np.ndarray, state: RigState) -> tuple[np.ndarray, np.ndarray]:
    """Horizontal distance (mm) of points ``(N, 3)`` (reference frame) from the rig axis, and the index
    of their band in :data:`RANGE_BANDS_MM` (-1: none)."""
    from ..calibrate.uncertainty import rig_centre_axis

    c, ax = rig_centre_axis(state)
    v = X_ref - c
    d = np.linalg.norm(v - np.outer(v @ ax, ax), axis=1)
    band = np.full(len(d), -1)
    for i, (lo, hi) in enumerate(RANGE_BANDS_MM):
        band[(d >= lo) & (d < hi)] = i
    return d, band


#: how the triangulation is scored (SCORE.json's ``triangulation.rule``)
TRIANGULATION_RULE = ("midpoint of the two calibrated rays vs the true corner, after one rigid alignment of all test "
                      "corners (the rig's placement is not observed; with a nearly symmetric mirror the surface gauge "
                      "leaves the rotation about the axis loose, which moves far points by metres); "
                      "rms_in_surface_gauge_mm: the same in the surface-fitted gauge")


@dataclass(frozen=True)
class RangeBand:
    """The triangulation in one band of :data:`RANGE_BANDS_MM`: its range (mm), corners, RMS (mm; None without
    corners) and what the calibration's covariance predicted for it, in total and from the noise alone (mm; None
    when not predicted)."""

    range_mm: tuple[float, float]
    n: int
    rms_mm: float | None
    predicted: tuple[float | None, float | None] | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"range_mm": list(self.range_mm), "n": self.n, "rms_mm": self.rms_mm}
        if self.predicted is not None:
            out["rms_predicted_mm"], out["rms_predicted_noise_mm"] = self.predicted
        return out


@dataclass(frozen=True, eq=False)
class TriangulationScore:
    """Step 2 of the protocol: the test corners seen by two cameras triangulated and compared with the true
    corners (mm): RMS, median, maximum, the horizontal range covered, per range band (the bands with corners),
    the RMS in the surface-fitted gauge, the cameras; and the points (reference frame of the calibration) with
    each one's band, for the prediction.  ``reason`` when no corner was seen by two cameras."""

    n: int
    rms_mm: float | None
    reason: str | None = None
    median_mm: float | None = None
    max_mm: float | None = None
    range_mm: tuple[float, float] | None = None
    by_range: tuple[RangeBand, ...] = ()
    rms_in_surface_gauge_mm: float | None = None
    cameras: tuple[int, int] = (0, 1)
    points_ref_cal: np.ndarray | None = field(default=None, repr=False)
    band_of_point: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, Any]:
        if self.reason is not None:
            return {"n": self.n, "rms_mm": self.rms_mm, "reason": self.reason}
        return {"n": self.n, "rms_mm": self.rms_mm, "median_mm": self.median_mm, "max_mm": self.max_mm,
                "range_mm": list(self.range_mm), "by_range": [b.to_dict() for b in self.by_range],
                "rms_in_surface_gauge_mm": self.rms_in_surface_gauge_mm, "cameras": list(self.cameras),
                "rule": TRIANGULATION_RULE}

    def with_predicted(self, by_range: tuple[tuple[float | None, float | None], ...] | None) -> "TriangulationScore":
        """The same with each band's prediction (``by_range``: one ``(total, noise)`` per band; None: none)."""
        if by_range is None:
            return self
        return replace(self, by_range=tuple(replace(b, predicted=p) for b, p in zip(self.by_range, by_range)))


def _true_corners(ds) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray]]:
    """Per (frame label, camera): the true corners' pixels and world points (a view whose truth file is gone is
    left out, as before)."""
    gt = {}
    for f, v in ds.views():
        if (ds.folder / v.gt).is_file():
            g = ds.truth(v)
            gt[(f"frame{f.index:04d}", v.camera)] = (g.corners_px, g.corners_world)
    return gt


def _frame_rays(obs, state: RigState, f: int, c: int, T_world_refcal: np.ndarray):
    """Camera ``c``'s corners of frame ``f``: corner indices, ray origins and directions (world, mm), pixels, hits."""
    s = np.nonzero((obs.frame == f) & (obs.camera == c))[0]
    m = state.camera_mirror[c]
    bp = backproject(state.surfaces[m], state.intrinsics[c], state.T_mirror_cam(c), obs.px[s])
    T = T_world_refcal @ state.T_ref_mirror[m]
    return obs.corner[s], bp.origin @ T[:3, :3].T + T[:3, 3], bp.direction @ T[:3, :3].T, obs.px[s], bp.hit


def _triangulation(r, ds, state: RigState, G: np.ndarray, T_world_reftrue: np.ndarray) -> TriangulationScore:
    """Triangulate test corners seen by two cameras; compare with the true corners (ground truth)."""
    obs = r.obs
    gt = _true_corners(ds)
    T_world_refcal = T_world_reftrue @ G
    errs = []
    pair = (0, 1)
    for f, lab in enumerate(obs.frame_labels):
        cams = sorted(set(obs.camera[obs.frame == f].tolist()))
        if len(cams) < 2:
            continue
        ca, cb = cams[:2]
        pair = (ca, cb)
        rays = {c: _frame_rays(obs, state, f, c, T_world_refcal) for c in (ca, cb)}
        key = (lab, state.camera_names[ca])
        if key not in gt:
            continue
        la, oa, da, pa, ha = rays[ca]
        lb, ob, db, _, hb = rays[cb]
        common, ia, ib = np.intersect1d(la, lb, return_indices=True)
        if common.size == 0:
            continue
        X, t1, t2 = ray_midpoints(oa[ia], da[ia], ob[ib], db[ib])
        # the true corner: the ground-truth corner nearest to the detected pixel in camera a
        gpx, gworld = gt[key]
        dist = np.linalg.norm(pa[ia][:, None, :] - gpx[None], axis=2)
        dist[np.isnan(dist)] = np.inf
        k = np.argmin(dist, axis=1)
        with np.errstate(invalid="ignore"):
            ok = (dist[np.arange(len(k)), k] < 2.0) & ha[ia] & hb[ib] & (t1 > 0) & (t2 > 0)
        errs.append((X[ok], gworld[k[ok]]))
    if not errs:
        return TriangulationScore(0, None, "no test corner was seen by two cameras")
    Xc = np.concatenate([a for a, _ in errs])
    X_refcal = (Xc - T_world_refcal[:3, 3]) @ T_world_refcal[:3, :3]
    Xt = np.concatenate([b for _, b in errs])
    direct = np.linalg.norm(Xc - Xt, axis=1)
    Ta, _ = kabsch(Xc, Xt)
    e = np.linalg.norm(Xc @ Ta[:3, :3].T + Ta[:3, 3] - Xt, axis=1)
    rng, band = _range_band(X_refcal, state)
    by_range = [RangeBand(b, int((band == i).sum()),
                          float(np.sqrt(np.mean(e[band == i] ** 2))) if (band == i).any() else None)
                for i, b in enumerate(RANGE_BANDS_MM)]
    return TriangulationScore(int(e.size), float(np.sqrt(np.mean(e ** 2))), None, float(np.median(e)), float(e.max()),
                              (float(rng.min()), float(rng.max())), tuple(b for b in by_range if b.n),
                              float(np.sqrt(np.mean(direct ** 2))), (int(pair[0]), int(pair[1])), X_refcal, band)


@dataclass(frozen=True, eq=False)
class ScorePrediction:
    """What the calibration's covariance (``<calib>.cov.npz``) predicts for every figure the score measures
    (SCORE.json's ``predicted``): the covariance ``part`` the headline figures are (``total`` with a pose prior,
    else ``noise``), the pixel noise (px), per mirror name its surface prediction over the same radii
    (:func:`~mirrorlab.calibrate.uncertainty.surface_uncertainty`), the test board fit, the triangulation of the
    same corners and per range band ``(total, noise)`` RMS (mm).  ``reason`` when there is no covariance."""

    part: str | None = None
    sigma_px: float | None = None
    mirrors: Mapping[str, Mapping[str, Any]] = field(default_factory=dict, repr=False)
    test_reprojection: ReprojectionUncertainty | None = None
    triangulation: TriangulationUncertainty | None = None
    by_range: tuple[tuple[float | None, float | None], ...] | None = None
    reason: str | None = None

    def surface(self, name: str) -> tuple[SurfacePrediction, SurfacePrediction]:
        """``(the part's, noise alone)`` surface prediction of mirror ``name``."""
        e = self.mirrors[name]
        return SurfacePrediction.of(e[self.part]), SurfacePrediction.of(e["noise"])

    def to_dict(self) -> dict[str, Any]:
        if self.reason is not None:
            return {"reason": self.reason}
        from ..calibrate.uncertainty import UNCERTAINTY_NOTE

        out: dict[str, Any] = {"part": self.part, "sigma_px": self.sigma_px, "assumptions": UNCERTAINTY_NOTE,
                               "mirrors": {n: {k: {kk: vv for kk, vv in v.items() if kk != "sigma_um"}
                                               if isinstance(v, dict) else v
                                               for k, v in e.items() if k not in ("r_mm", "phi_rad")}
                                           for n, e in self.mirrors.items()},
                               "test_reprojection": self.test_reprojection.to_dict()}
        if self.triangulation is not None:
            out["triangulation"] = self.triangulation.to_dict()
        return out


def _predicted(calibration: Calibration, state: RigState, r, bands, tri: TriangulationScore) -> ScorePrediction:
    """What the calibration's covariance (``<calib>.cov.npz``) predicts for every figure the score measures:
    per mirror over the same radii, the test board fit, the triangulation of the same corners."""
    from ..calibrate import uncertainty as U

    cov, why = calibration.covariance()
    if cov is None:
        return ScorePrediction(reason=why)
    part = "total" if cov.prior is not None else "noise"
    mirrors = {state.mirror_names[m]: e for m, e in U.surface_uncertainty(state, cov, bands).items()}
    test = U.reprojection_uncertainty(state, cov, r.T_ref_board, r.obs, r.obs.board_points.mean(0))
    X = tri.points_ref_cal
    if X is None or not len(X):
        return ScorePrediction(part, cov.sigma_px, mirrors, test)
    pair = tri.cameras
    whole = U.triangulation_uncertainty(state, cov, X, pair, max_points=1500)
    by_range = []
    for b in tri.by_range:
        i = RANGE_BANDS_MM.index(tuple(b.range_mm))
        t = U.triangulation_uncertainty(state, cov, X[tri.band_of_point == i], pair, max_points=400)
        by_range.append((t.rms_mm.get(part), t.rms_mm.get("noise")))
    return ScorePrediction(part, cov.sigma_px, mirrors, test, whole, tuple(by_range))
