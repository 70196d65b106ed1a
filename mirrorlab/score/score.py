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
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..calibrate.calibration import Calibration
from ..calibrate.dataset import detect_dataset, load_dataset, observations_from_views
from ..calibrate.problem import RigState
from ..calibrate.run import fit_boards_to_rig
from ..calibrate.synthetic import board_grid
from ..calibrate.uncertainty import used_bands
from ..errors import InputError
from ..frames import invert_T, rotation_from_rotvec
from ..geometry.align import kabsch
from ..geometry.projection import backproject
from ..geometry.rays import ray_midpoints
from ..serialize import DocumentResult, read_json, write_json_atomic

__all__ = ["SCORE_SCHEMA", "ScoreSummary", "MirrorScore", "score_calibration", "fit_test_boards", "align_gauge", "surface_errors", "GAUGE_NOTE",
           "triangulate_corners"]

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


def align_gauge(state: RigState, T_true_ref: dict[int, np.ndarray], true_surfaces, samples, iters: int = 8) -> np.ndarray:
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


def surface_errors(state: RigState, T_true_ref, true_surfaces, G, r_bands: dict[int, tuple[float, float]],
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
    """A score (SCORE.json is :meth:`to_dict`: the fields below and the rest of ``document``)."""

    model: str
    test_reprojection_rms_px: float
    test_reprojection_rms_all_px: float | None
    triangulation_rms_mm: float | None
    mirrors: Mapping[str, MirrorScore]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ScoreSummary":
        return cls(str(d["model"]), float(d["test_reprojection_rms_px"]), d.get("test_reprojection_rms_all_px"),
                   d.get("triangulation_rms_mm"), {n: MirrorScore.from_dict(e) for n, e in d["mirrors"].items()}, dict(d))

    @classmethod
    def load(cls, path: str | Path) -> "ScoreSummary":
        return cls.from_dict(read_json(path))


def fit_test_boards(state: RigState, obs, pattern: tuple[int, int]):
    """Step 1 of the protocol: each test board's pose estimated with the calibrated rig ``state`` held
    fixed (both cameras): :func:`mirrorlab.calibrate.run.fit_boards_to_rig`."""
    return fit_boards_to_rig(state, obs, pattern)


def score_calibration(calib_path: str | Path, test_dir: str | Path, out: str | Path,
                      echo: Callable[[str], None] | None = None, workers: int = 2, plot: bool = True,
                      max_frames: int | None = None) -> ScoreSummary:
    t0 = time.perf_counter()
    say = echo or (lambda m: None)
    calib_path = Path(calib_path)
    calibration = Calibration.load(calib_path)
    if not calibration.ok:
        raise InputError(f"the calibration has no result to score ({calibration.reason or 'failed'})", field="state",
                         source=str(calib_path))
    state, cal = calibration.rig, calibration.document
    ds = load_dataset(test_dir, max_frames)
    d = ds.folder
    if ds.scene_name != calibration.scene:
        raise InputError(f"the test dataset is of scene {ds.scene_name!r}, the calibration of "
                         f"{calibration.scene!r}", field="scene_name", source=str(ds.manifest_path))
    if sorted(state.camera_names) != sorted(ds.camera_names()):
        raise InputError("the test dataset's cameras differ from the calibration's", field="rig.cameras",
                         source=str(ds.manifest_path))
    cols, rows = ds.manifest.board.pattern
    board = board_grid(cols, rows, ds.manifest.board.square_mm)
    out = Path(out)
    from ..calibrate.dataset import detection_cache

    views = detect_dataset(ds, detection_cache(out, ds), workers, echo)
    obs = observations_from_views(views, state, board)
    r, obs, failed, rms_all, e_all = fit_test_boards(state, obs, (cols, rows))
    say(f"test: {r.obs.n} corners in {r.obs.n_frames} board poses, reprojection rms {r.rms_px:.4f} px "
        f"({rms_all:.4f} px over all {e_all.size} detected corners)")
    # -- truth ---------------------------------------------------------------------------------
    rt = ds.as_built_rig()     # the truth exactly as rendered, read from the dataset
    names = state.mirror_names
    T_world_true = {m: rt.T_world_mirror(n) for m, n in enumerate(names)}
    T_true_ref = {m: invert_T(T_world_true[m]) @ T_world_true[0] for m in range(len(names))}  # true ref -> true mirror m
    true_surf = {m: rt.surfaces[rt.mirror_index(n)] for m, n in enumerate(names)}
    # region the cameras use: radii of the test reflection points on each mirror
    bands = used_bands(r.state, r.T_ref_board, r.obs)
    samples = {}
    for m, (lo, hi) in bands.items():
        R, P = np.meshgrid(np.linspace(lo, hi, 24), 2 * np.pi * np.arange(96) / 96, indexing="ij")
        samples[m] = (R, P)
    G = align_gauge(state, T_true_ref, true_surf, samples)
    surf = surface_errors(state, T_true_ref, true_surf, G, bands)
    # -- triangulation of corners seen by two cameras --------------------------------------------
    tri = _triangulation(r, views, ds, state, G, T_world_true[0])
    doc: dict[str, Any] = {
        "schema": SCORE_SCHEMA, "calibration": str(calib_path), "model": cal["model"], "test_dataset": str(d),
        "test_reprojection_rms_px": r.rms_px, "n_test_points": int(r.obs.n), "n_test_boards": int(r.obs.n_frames),
        "test_reprojection_rms_all_px": rms_all, "n_test_points_all": int(e_all.size),
        "test_rejected": len(r.rejected), "test_fit_converged": r.converged,
        "train_reprojection_rms_px": cal.get("train_reprojection_rms_px"),
        "triangulation_rms_mm": tri.get("rms_mm"), "triangulation": tri,
        "mirrors": {names[m]: {k: v for k, v in e.items() if k not in ("r", "phi", "error_um")} for m, e in surf.items()},
        "gauge_removed": GAUGE_NOTE,
        "gauge_transform_ref_cal_to_ref_true": G.tolist(),
        "gauge_translation_mm": float(np.linalg.norm(G[:3, 3])),
        "gauge_rotation_mrad": float(np.arccos(np.clip((np.trace(G[:3, :3]) - 1) / 2, -1, 1)) * 1e3),
        "failed_frames": {obs.frame_labels[f]: w for f, w in failed.items()},
        "timing_s": time.perf_counter() - t0,
    }
    pred = _predicted(calibration, state, r, bands, tri)
    doc["predicted"] = pred
    if "reason" not in pred:
        tp = pred["test_reprojection"]
        doc["test_reprojection_rms_predicted_px"] = tp.get(pred["part"], {}).get("rms_px")
        t = pred.get("triangulation", {})
        doc["triangulation_rms_predicted_mm"] = t.get(pred["part"], {}).get("rms_mm")
        for m, e in pred["mirrors"].items():
            p_ = e[pred["part"]]
            me = doc["mirrors"][names[m]]
            me["height_rms_predicted_um"] = p_["height_rms_um"]
            me["piston_predicted_um"] = p_["piston_sigma_um"]
            me["shape_rms_predicted_um"] = p_["shape_rms_um"]
            me["normal_rms_predicted_mrad"] = p_["normal_rms_mrad"]
            me["height_rms_predicted_noise_um"] = e["noise"]["height_rms_um"]
        pred["mirrors"] = {names[m]: {k: {kk: vv for kk, vv in v.items() if kk != "sigma_um"} if isinstance(v, dict) else v
                                      for k, v in e.items() if k not in ("r_mm", "phi_rad")}
                           for m, e in pred["mirrors"].items()}
    for n, e in doc["mirrors"].items():
        say(f"mirror {n}: height rms {e['rms_um']:.2f} um, max {e['max_um']:.2f} um, normals {e['normal_rms_mrad']:.3f} mrad "
            f"over r {e['r_band_mm'][0]:.1f}..{e['r_band_mm'][1]:.1f} mm")
        e["height_rms_um"], e["height_max_um"] = e.pop("rms_um"), e.pop("max_um")
        if "height_rms_predicted_um" in e:
            say(f"  predicted: height rms {e['height_rms_predicted_um']:.2f} um (piston sigma {e['piston_predicted_um']:.2f}, "
                f"shape {e['shape_rms_predicted_um']:.2f}), normals {e['normal_rms_predicted_mrad']:.3f} mrad")
    tri.pop("points_ref_cal", None)
    tri.pop("band_of_point", None)
    for b in tri.get("by_range", []):
        say(f"triangulation at {b['range_mm'][0] / 1000:g}-{b['range_mm'][1] / 1000:g} m: rms {b['rms_mm']:.3f} mm over {b['n']} corners"
            + (f" (predicted {b['rms_predicted_mm']:.3f} mm)" if b.get("rms_predicted_mm") else ""))
    if tri.get("rms_mm") is not None:
        say(f"triangulation: rms {tri['rms_mm']:.3f} mm over {tri['n']} corners"
            + (f" (predicted {doc['triangulation_rms_predicted_mm']:.3f} mm)" if doc.get("triangulation_rms_predicted_mm") else ""))
    if doc.get("test_reprojection_rms_predicted_px") is not None:
        say(f"test reprojection: predicted {doc['test_reprojection_rms_predicted_px']:.4f} px "
            f"(measured {r.rms_px:.4f} px over the kept corners)")
    out.parent.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out, doc)
    if plot:
        from ..calibrate.plots import residual_maps, surface_error_maps

        residual_maps(r, out.with_name(out.stem + ".residuals.png"), f"test residuals, {cal['model']}")
        surface_error_maps({names[m]: e for m, e in surf.items()}, out.with_name(out.stem + ".surface.png"),
                           f"{cal['model']}: calibrated - true surface")
    return ScoreSummary.from_dict(doc)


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


def _triangulation(r, views, ds, state: RigState, G: np.ndarray, T_world_reftrue: np.ndarray) -> dict[str, Any]:
    """Triangulate test corners seen by two cameras; compare with the true corners (ground truth)."""
    obs = r.obs
    gt = {}
    for f, v in ds.views():
        if (ds.folder / v.gt).is_file():      # a view whose truth file is gone is left out, as before
            g = ds.truth(v)
            gt[(f"frame{f.index:04d}", v.camera)] = (g.corners_px, g.corners_world)
    T_world_refcal = T_world_reftrue @ G
    errs = []
    pair = (0, 1)
    for f, lab in enumerate(obs.frame_labels):
        cams = sorted(set(obs.camera[obs.frame == f].tolist()))
        if len(cams) < 2:
            continue
        ca, cb = cams[:2]
        pair = (ca, cb)
        rays = {}
        for c in (ca, cb):
            s = np.nonzero((obs.frame == f) & (obs.camera == c))[0]
            m = state.camera_mirror[c]
            bp = backproject(state.surfaces[m], state.intrinsics[c], state.T_mirror_cam(c), obs.px[s])
            T = T_world_refcal @ state.T_ref_mirror[m]
            rays[c] = (obs.corner[s], bp.origin @ T[:3, :3].T + T[:3, 3], bp.direction @ T[:3, :3].T, obs.px[s], bp.hit)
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
        return {"n": 0, "rms_mm": None, "reason": "no test corner was seen by two cameras"}
    Xc = np.concatenate([a for a, _ in errs])
    X_refcal = (Xc - T_world_refcal[:3, 3]) @ T_world_refcal[:3, :3]
    Xt = np.concatenate([b for _, b in errs])
    direct = np.linalg.norm(Xc - Xt, axis=1)
    Ta, _ = kabsch(Xc, Xt)
    e = np.linalg.norm(Xc @ Ta[:3, :3].T + Ta[:3, 3] - Xt, axis=1)
    rng, band = _range_band(X_refcal, state)
    by_range = [{"range_mm": list(b), "n": int((band == i).sum()),
                 "rms_mm": float(np.sqrt(np.mean(e[band == i] ** 2))) if (band == i).any() else None}
                for i, b in enumerate(RANGE_BANDS_MM)]
    return {"n": int(e.size), "rms_mm": float(np.sqrt(np.mean(e ** 2))), "median_mm": float(np.median(e)),
            "max_mm": float(e.max()), "range_mm": [float(rng.min()), float(rng.max())],
            "by_range": [b for b in by_range if b["n"]], "band_of_point": band,
            "rms_in_surface_gauge_mm": float(np.sqrt(np.mean(direct ** 2))), "points_ref_cal": X_refcal,
            "cameras": [int(c) for c in pair],
            "rule": "midpoint of the two calibrated rays vs the true corner, after one rigid alignment of all test "
                    "corners (the rig's placement is not observed; with a nearly symmetric mirror the surface gauge "
                    "leaves the rotation about the axis loose, which moves far points by metres); "
                    "rms_in_surface_gauge_mm: the same in the surface-fitted gauge"}


def _predicted(calibration: Calibration, state: RigState, r, bands, tri) -> dict[str, Any]:
    """What the calibration's covariance (``<calib>.cov.npz``) predicts for every figure the score measures:
    per mirror over the same radii, the test board fit, the triangulation of the same corners."""
    from ..calibrate import uncertainty as U

    cov, why = calibration.covariance()
    if cov is None:
        return {"reason": why}
    part = "total" if cov.prior is not None else "noise"
    out: dict[str, Any] = {"part": part, "sigma_px": cov.sigma_px, "assumptions": U.UNCERTAINTY_NOTE,
                           "mirrors": U.surface_uncertainty(state, cov, bands),
                           "test_reprojection": U.reprojection_uncertainty(state, cov, r.T_ref_board, r.obs,
                                                                           r.obs.board_points.mean(0))}
    X = tri.get("points_ref_cal")
    if X is not None and len(X):
        pair = tuple(tri.get("cameras", (0, 1)))
        out["triangulation"] = U.triangulation_uncertainty(state, cov, X, pair, max_points=1500)
        band = tri["band_of_point"]
        for b in tri.get("by_range", []):
            i = RANGE_BANDS_MM.index(tuple(b["range_mm"]))
            t = U.triangulation_uncertainty(state, cov, X[band == i], pair, max_points=400)
            b["rms_predicted_mm"] = t.get(part, {}).get("rms_mm")
            b["rms_predicted_noise_mm"] = t.get("noise", {}).get("rms_mm")
    return out
