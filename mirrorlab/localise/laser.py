"""Jud et al.'s laser dot in the monocular view (Sect. 5, Fig. 14): green and red dots on the floor near the camera
robot, seen through the inner rim of the downward-facing mirror, detected by colour and placed on the floor.

Assumptions (marked in ``laser.json``):

* the camera robot's body is Jud et al.'s 250 mm acrylic sphere (``body_diameter_mm``): its acrylic is taken as
  perfectly clear and is not rendered (the 200 mm chassis inside it stays in the scene); distances are measured on
  the floor from the sphere's outline, ``body_diameter_mm / 2`` from the rig axis;
* a laser dot is a glowing sphere of :data:`DOT_RADIUS_MM` resting on the floor (its image, seen from above, is the
  round spot of a laser; its centre that far above the floor), ten times as bright as an LED, green
  ``(0.05, 1, 0.05)`` or red;
* the floor plane is known from the rig's mounting: the calibration is placed in the world by its first camera at
  its nominal pose (as in the LED experiment), the floor is the world's ``z = 0``.

The calibration's mirror models describe the stereo part; the inner rim is calibrated here, from a floor target: dots
at known floor positions (blue, at positions and render seeds apart from the test dots') seen through the rim.  The
rim's profile is a cubic :class:`~mirrorlab.surfaces.polynomial.RadialPolynomial` plus a spline grid of deviations
(the print is not symmetric: with the as-built poses, the design's rim puts the dots 10-30 mm off), and its axis has an
offset in the calibration's mirror frame (:func:`rim_frame`); both are fitted, the calibration's camera and poses
fixed, so that the target's pixels land on their floor positions (``rim.calib.json``).  A board would be seen through
the 4 mm wide rim as a strip of some 15 px squares, squeezed by the rim's compression; dots are centroided without
that.  Test dots are placed through the fitted rim and through the truth (the as-built mirror exactly as rendered).
Units mm, rad, px.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

import numpy as np

from ..errors import InputError
from ..frames import apply_T
from ..serialize import DocumentResult, write_json_atomic
from .observe import azimuth_batches, detect_leds, led_frames, open_measurement

__all__ = ["laser_scene", "LaserSettings", "laser_measure", "LaserResult", "DotMeasurements", "LASER_SCHEMA", "LASER_EXPERIMENT", "floor_points", "fit_rim",
           "GREEN", "RED"]

#: the sequence's name in a dataset's scene
LASER_EXPERIMENT = "laser-dots"

LASER_SCHEMA = "mirrorlab.laser/1"
GREEN = (0.05, 1.0, 0.05)
RED = (1.0, 0.05, 0.05)
TARGET_COLOUR = (0.05, 0.25, 1.0)
DOT_RADIUS_MM = 2.0
#: radiance of a dot against the LEDs' 4: a laser pointer's dot outshines the room (an assumption; the real one saturates)
DOT_INTENSITY = 40.0
#: the detector's segmentation smoothing (px at scale 1, times the scale): the rim view is out of focus and a dot is a
#: speckled disc of some 10 px at full resolution, which unsmoothed splits into 2-20 blobs (1 px: half of them)
SMOOTH_PX = 2.5
#: dots rendered together are this far apart in azimuth (in the rim's small image, closer ones share a window)
BATCH_SEPARATION_DEG = 59.0
#: samples per pixel of the dot windows: a small bright emitter seen out of focus is Monte Carlo speckle at the
#: scene's 64 (centroids off by 0.3 px median, 0.8 max at full resolution); 1024 gives 0.12 and 0.29 px for 15 % more
#: time (a real bright dot is photon-noise limited, far below either)
DOT_SPP = 1024
#: the rim model's deviation grid (radii x angles) and its prior (mm of grid height per mm of floor residual)
RIM_GRID = (4, 24)
RIM_PRIOR_MM = 0.05
RIM_FIT_STEPS = 300
#: the issue's target: floor position error <= 3 mm out to 30 cm from the body
TARGET_ERROR_MM, TARGET_OUT_TO_MM = 3.0, 300.0


def floor_camera(model, designs) -> str:
    """The camera that sees the floor through an inner rim: its mirror faces down and has a rim (``model``: a
    world-frame :class:`~mirrorlab.geometry.rig.RigModel`; ``designs``: each mirror's design by name)."""
    for c in model.camera_names:
        m = model.mirror_names[model.mirror_of(c)]
        if designs[m].profile.has_rim and model.T_world_mirror(m)[2, 2] < 0:
            return c
    raise InputError("no camera views a downward-facing mirror with an inner rim: no monocular floor view",
                     field="rig.mirrors")


def floor_points(surface, K, T_mirror_cam: np.ndarray, T_world_mirror: np.ndarray, px: np.ndarray, plane_z_mm: float,
                 r_range: tuple[float, float]) -> np.ndarray:
    """Floor points ``(N, 2)`` (world x, y, mm) of pixels ``(N, 2)`` reflected by ``surface`` (in the mirror frame
    placed by ``T_world_mirror``) onto the plane ``z = plane_z_mm``; NaN where the camera ray does not meet the surface
    within ``r_range`` or the reflected ray does not go down to the plane."""
    from ..geometry.projection import backproject

    p = np.asarray(px, float).reshape(-1, 2)
    bp = backproject(surface, K, T_mirror_cam, np.nan_to_num(p))
    r = np.hypot(bp.origin[:, 0], bp.origin[:, 1])
    o = apply_T(T_world_mirror, bp.origin)
    d = bp.direction @ T_world_mirror[:3, :3].T
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (plane_z_mm - o[:, 2]) / d[:, 2]
    X = o[:, :2] + t[:, None] * d[:, :2]
    bad = ~(np.asarray(bp.hit, bool) & np.all(np.isfinite(p), 1) & (r >= r_range[0] - 1e-6) & (r <= r_range[1] + 1e-6)
            & (t > 0))
    X[bad] = np.nan
    return X


def rim_surface(q: np.ndarray, r_c: float, r_half: float, grid: tuple[int, int], r_range: tuple[float, float]):
    """The rim model of parameters ``q``: a cubic :class:`~mirrorlab.surfaces.polynomial.RadialPolynomial` (``q[:4]``)
    plus a cubic-B-spline deviation ``grid`` ``(n_r, n_phi)`` over ``r_range`` (``q[4:]``, mm): the print's departures
    from symmetry."""
    from ..surfaces.heightfield import HeightField
    from ..surfaces.polynomial import RadialPolynomial

    base = RadialPolynomial(tuple(q[:4]), r_c, r_half)
    return HeightField(np.asarray(q[4:], float).reshape(grid), r_range[0], r_range[1], base=base)


def rim_frame(T_mirror_cam: np.ndarray, T_world_mirror: np.ndarray, offset_xy_mm) -> tuple[np.ndarray, np.ndarray]:
    """The poses ``(T_rim_cam, T_world_rim)`` of a frame moved by ``offset_xy_mm`` (mm) in the mirror's plane: where
    the rim's axis is in the calibration's mirror frame (a calibrated stereo surface fixes its frame only up to a
    gauge, which its height field absorbs; the rim is a separate surface and must be located in that frame)."""
    T = np.eye(4)
    T[:2, 3] = np.asarray(offset_xy_mm, float)
    return np.linalg.inv(T) @ T_mirror_cam, T_world_mirror @ T


def fit_rim(model, camera: str, design, px: np.ndarray, X_floor: np.ndarray, plane_z_mm: float,
            grid: tuple[int, int] = RIM_GRID, smooth_mm: float = RIM_PRIOR_MM,
            max_steps: int = RIM_FIT_STEPS) -> tuple[Any, dict[str, Any]]:
    """The rim's profile (:func:`rim_surface`) and its axis's offset in the calibration's mirror frame
    (:func:`rim_frame`) fitted to target pixels ``(N, 2)`` and their floor positions ``(N, 2)`` (mm), the calibration's
    camera and poses fixed; starts from the design's rim, centred.  The deviation grid has a Gaussian prior of
    ``smooth_mm`` on each value and on each difference of neighbours (in units of a 1 mm floor residual), which keeps
    it where the dots do not reach; a robust loss keeps a wrong detection from bending it; at most ``max_steps``
    evaluations of the residuals (the record says whether it converged).  Returns the surface, with ``offset_xy_mm``
    in the record."""
    from scipy.optimize import least_squares

    from ..surfaces.design import DesignSurface
    from ..surfaces.polynomial import RadialPolynomial

    c = model.camera_index(camera)
    m = model.mirror_of(c)
    prof = design.profile
    lo, hi = float(prof.aperture_radius), float(prof.rim_junction_radius)
    r = np.linspace(lo, hi, 40)
    r_c, r_half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    start = RadialPolynomial.fit(r, DesignSurface.of(design).sag(r, 0 * r), 3, r_c, r_half)
    # the grid spans the design's rim and a little more; a reflection point is accepted farther out (the rim's image in
    # the calibration's frame, its gauge, can sit off the design's radii), the same range in the fit and after it
    grid_r = (lo - 0.5, hi + 0.5)
    wide = (0.5 * lo, hi + 2.0)
    ok = np.all(np.isfinite(px), 1) & np.all(np.isfinite(X_floor), 1)
    n_par = 6 + grid[0] * grid[1]
    if ok.sum() * 2 < 10:
        raise ValueError(f"only {int(ok.sum())} target dots were detected through the rim (need 5)")
    P, Xf = px[ok], X_floor[ok]
    T_mc, T_wm, K = model.T_mirror_cam(c), model.T_world_mirror(m), model.intrinsics[c]
    q0 = np.concatenate([[0.0, 0.0], start.params, np.zeros(grid[0] * grid[1])])

    def floor(q, rng):
        T_rc, T_wr = rim_frame(T_mc, T_wm, q[:2])
        return floor_points(rim_surface(q[2:], r_c, r_half, grid, grid_r), K, T_rc, T_wr, P, plane_z_mm, rng)

    def resid(q):
        e = (floor(q, wide) - Xf).ravel()
        g = q[6:].reshape(grid)
        prior = np.concatenate([g.ravel(), np.diff(g, axis=0).ravel(), (np.roll(g, -1, axis=1) - g).ravel()]) / smooth_mm
        return np.concatenate([np.where(np.isfinite(e), e, 100.0), prior])

    # robust (soft L1 beyond 3 mm): a dot detected on a reflection or a speckle must not bend the rim
    # (at most max_steps evaluations: an underdetermined fit from few dots would otherwise crawl for minutes)
    sol = least_squares(resid, q0, x_scale=np.r_[0.2, 0.2, np.full(len(q0) - 2, 0.02)], method="trf", loss="soft_l1",
                        f_scale=3.0, max_nfev=int(max_steps))
    surf = rim_surface(sol.x[2:], r_c, r_half, grid, grid_r)
    e = np.linalg.norm(floor(sol.x, wide) - Xf, axis=1)
    e0 = np.linalg.norm(floor(q0, wide) - Xf, axis=1)
    return surf, {"dots": int(ok.sum()), "parameters": n_par, "grid": list(grid), "prior_mm": smooth_mm,
                  "offset_xy_mm": [float(v) for v in sol.x[:2]],
                  "r_range_mm": list(wide), "rms_mm": float(np.sqrt(np.nanmean(e ** 2))), "median_mm": float(np.nanmedian(e)),
                  "max_mm": float(np.nanmax(e)), "placed": int(np.isfinite(e).sum()),
                  "design_rim_rms_mm": float(np.sqrt(np.nanmean(e0 ** 2))), "converged": bool(sol.status > 0),
                  "steps": int(sol.nfev), "solver": str(sol.message),
                  "surface": surf.to_dict(), "mirror": model.mirror_names[m], "camera": camera}


def _ring(d_from_body: np.ndarray, n_az: int, body_r: float, centre: np.ndarray, az0_deg: float, h: float):
    rows = []
    for i, d in enumerate(d_from_body):
        for j in range(n_az):
            a = math.radians(az0_deg + 360.0 * j / n_az + (180.0 / n_az) * (i % 2))
            rows.append((float(d), a, centre[0] + (body_r + d) * math.cos(a), centre[1] + (body_r + d) * math.sin(a), h))
    return np.array(rows)


def _rings(centre, st: "LaserSettings") -> tuple[np.ndarray, np.ndarray]:
    """The test dots (rings ``step_mm`` apart out to ``max_distance_mm`` from the body) and the floor target's dots
    (rings between them): rows ``(distance from the body, azimuth rad, x, y, z)``."""
    body_r = 0.5 * st.body_diameter_mm
    d_test = np.arange(0.0, st.max_distance_mm + 1e-9, st.step_mm)
    d_target = np.arange(0.5 * st.step_mm, st.max_distance_mm, 2 * st.step_mm)
    return (_ring(d_test, st.azimuths, body_r, centre, 15.0, DOT_RADIUS_MM),
            _ring(d_target, st.target_azimuths, body_r, centre, 0.0, DOT_RADIUS_MM))


def _names(what: str, n: int) -> list[str]:
    return [f"{what}-{k}" for k in range(n)]


@dataclass(frozen=True)
class LaserSettings:
    """The laser-dot experiment's dots: rings ``step_mm`` apart from the ``body_diameter_mm`` body out to
    ``max_distance_mm`` (``azimuths`` test dots per ring, ``target_azimuths`` floor-target dots per ring between
    them), their windows at ``spp`` samples per pixel, render seeds from ``seed``."""

    seed: int = 0
    body_diameter_mm: float = 250.0
    max_distance_mm: float = 300.0
    step_mm: float = 15.0
    azimuths: int = 6
    target_azimuths: int = 24
    spp: int = DOT_SPP

    def __post_init__(self) -> None:
        for name, v in (("--max-distance-mm", self.max_distance_mm), ("--step-mm", self.step_mm),
                        ("--body-diameter-mm", self.body_diameter_mm), ("azimuths", self.azimuths),
                        ("target_azimuths", self.target_azimuths), ("spp", self.spp)):
            if not v > 0:
                raise InputError(f"must be > 0, got {v:g}", field=name)

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "body_diameter_mm": self.body_diameter_mm, "max_distance_mm": self.max_distance_mm,
                "step_mm": self.step_mm, "azimuths": self.azimuths, "target_azimuths": self.target_azimuths,
                "spp": int(self.spp), "dot_radius_mm": DOT_RADIUS_MM, "dot_intensity": DOT_INTENSITY}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LaserSettings":
        return cls(int(d["seed"]), float(d["body_diameter_mm"]), float(d["max_distance_mm"]), float(d["step_mm"]),
                   int(d["azimuths"]), int(d["target_azimuths"]), int(d["spp"]))


def laser_scene(scene, settings: LaserSettings | None = None):
    """``scene`` with the laser dots of ``settings`` as its sequence: the floor target's blue dots (render seeds from
    ``seed + 7919``) and the green and red test dots (from ``seed``), each in batches :data:`BATCH_SEPARATION_DEG`
    apart in azimuth, seen by the floor camera through its mirror's inner rim in windows of 48 px."""
    from ..scene.realise import realise
    from ..scene.scene import load_scene
    from ..scene.world import Sequence

    st = settings or LaserSettings()
    sc = load_scene(scene)
    nominal = realise(sc, deform=False, assembly=False)
    cam = floor_camera(nominal.model(nominal=True), {n: m.design for n, m in nominal.mirrors.items()})
    centre = sc.rig.T_world_rig[:3, 3]
    test, target = _rings(centre, st)
    frames = ()
    for what, P, cols, s in (("target", target, [TARGET_COLOUR] * len(target), st.seed + 7919),
                             ("dot", test, [GREEN if k % 2 == 0 else RED for k in range(len(test))], st.seed)):
        X = P[:, 2:5]
        frames += led_frames(X, cols, _names(what, len(P)), azimuth_batches(X, centre, BATCH_SEPARATION_DEG), s,
                             radius_mm=DOT_RADIUS_MM, intensity=DOT_INTENSITY)
    seq = Sequence(frames, views="led-windows", cameras=(cam,), window_px=48, region="rim", spp=int(st.spp),
                   experiment=LASER_EXPERIMENT, parameters=st.to_dict())
    return dataclasses.replace(sc, world=dataclasses.replace(sc.world, boards=False, leds=(), sequence=seq))


@dataclass(frozen=True)
class LaserResult(DocumentResult):
    """The laser-dot experiment (``laser.json`` is :meth:`to_dict`)."""

    scene: str
    detected: int
    in_view: int
    target_met: bool
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LaserResult":
        return cls(str(d["scene"]), int(d["detected"]), int(d["in_view"]), bool(d["target"]["met"]), dict(d))

    def summary_lines(self) -> list[str]:
        d = self.document
        rim = d["rim_calibration"]
        t = d["target"]
        return ["rim calibration: " + (rim.get("failed") or f"{rim['dots']} target dots, floor rms {rim['rms_mm']:.2f} mm"),
                f"{d['detected']} of {d['in_view']} dots in the rim view detected ({d['dots']} placed); nearest in view "
                f"{d['nearest_in_view_mm']} mm, nearest detected {d['nearest_detected_mm']} mm from the body",
                f"floor position error out to {t['out_to_mm']:g} mm through the calibration: max {t['measured_max_mm']}, "
                f"p95 {t['measured_p95_mm']} mm (target <= {t['error_mm_max']:g}: {'met' if t['met'] else 'NOT met'})"]


def laser_measure(dataset, calibration, out: str | Path, fit_steps: int = RIM_FIT_STEPS,
                  echo: Callable[[str], None] | None = None) -> LaserResult:
    """Measure the laser dots of ``dataset`` (rendered from :func:`laser_scene`) through ``calibration`` and the truth
    into ``out`` (``laser.json``, ``laser.png``, ``rim.calib.json``).  ``fit_steps``: the rim fit's most evaluations
    (:data:`RIM_FIT_STEPS`; fewer only for a quick check)."""
    say = echo or (lambda m: None)
    t0 = time.perf_counter()
    m = open_measurement(dataset, calibration)
    ds, cal, model_cal, truth = m.dataset, m.calibration, m.model, m.truth
    seq = ds.scene().world.sequence
    if seq is None or seq.experiment != LASER_EXPERIMENT:
        raise InputError(f"not a laser-dot dataset (its sequence is {getattr(seq, 'experiment', None)!r})",
                         field="world.sequence.experiment", source=str(ds.scene_path))
    st = LaserSettings.from_dict(seq.parameters)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cam = seq.cameras[0]
    mir = truth.mirror_names[truth.mirror_of(cam)]
    design = ds.designs[mir]
    centre = m.T_world_rig[:3, 3]
    h = DOT_RADIUS_MM
    test, target = _rings(centre, st)
    say(f"{len(target)} floor-target dots and {len(test)} laser dots, {test[0, 0]:g}-{test[-1, 0]:g} mm from the "
        f"{st.body_diameter_mm:g} mm body, seen by camera {cam!r} through mirror {mir!r}'s inner rim")
    names_t, names_d = _names("target", len(target)), _names("dot", len(test))
    obs = detect_leds(ds, names_t + names_d, smooth_px=SMOOTH_PX * ds.scale, echo=say)
    tgt, dots = obs.subset(names_t), obs.subset(names_d)
    # the rim, calibrated from the target
    try:
        rim, rim_fit = fit_rim(model_cal, cam, design, tgt.px[cam], tgt.X_world[:, :2], h, max_steps=fit_steps)
        rim_doc = {"schema": "mirrorlab.rim-calibration/1", "calibration": cal.where, "placed": m.placed, **rim_fit}
    except ValueError as e:
        rim, rim_doc = None, {"schema": "mirrorlab.rim-calibration/1", "calibration": cal.where, "failed": str(e)}
    write_json_atomic(out / "rim.calib.json", rim_doc)
    # the test dots through the fitted rim and through the truth
    P, X, px, tpx = test, dots.X_world, dots.px[cam], dots.truth_px[cam]
    ti, mi = truth.camera_index(cam), truth.mirror_index(mir)
    prof = design.profile
    F_truth = floor_points(truth.surfaces[mi], truth.intrinsics[ti], truth.T_mirror_cam(cam), truth.T_world_mirror(mi),
                           px, h, (prof.aperture_radius, prof.rim_junction_radius))
    F_cal = np.full((len(P), 2), np.nan)
    if rim is not None:
        ci = model_cal.camera_index(cam)
        T_rc, T_wr = rim_frame(model_cal.T_mirror_cam(ci), model_cal.T_world_mirror(model_cal.mirror_of(ci)),
                               rim_doc["offset_xy_mm"])
        F_cal = floor_points(rim, model_cal.intrinsics[ci], T_rc, T_wr, px, h, tuple(rim_doc["r_range_mm"]))
    dm = DotMeasurements(P, X, px, tpx, F_cal, F_truth, dots.reasons)
    d = _laser_document(ds, cal, m.placed, cam, mir, st, rim, rim_doc, dm)
    d["seconds"] = time.perf_counter() - t0
    write_json_atomic(out / "laser.json", d)
    _plot(out / "laser.png", d, P, X, F_cal, F_truth, centre, 0.5 * st.body_diameter_mm)
    return LaserResult.from_dict(d)


class DotMeasurements(NamedTuple):
    """The test dots as measured: rows ``P`` ``(N, 5)`` (distance from the body, azimuth, x, y, z), true positions
    ``X`` ``(N, 3)``, detected and true pixels ``px``, ``tpx`` ``(N, 2)``, floor points through the calibration and
    the truth ``F_cal``, ``F_truth`` ``(N, 2)`` (NaN: none), and per dot the reasons it was not seen or found."""

    P: np.ndarray
    X: np.ndarray
    px: np.ndarray
    tpx: np.ndarray
    F_cal: np.ndarray
    F_truth: np.ndarray
    why: Mapping[int, tuple[str, ...]]


def _laser_document(ds, cal, placed: str, cam: str, mir: str, st: "LaserSettings", rim, rim_doc,
                    dm: DotMeasurements) -> dict[str, Any]:
    """``laser.json`` (without its ``seconds``): the dots' rows, the bands, the target."""
    P, X, px, tpx, F_cal, F_truth, why = dm
    max_distance_mm, step_mm, body_diameter_mm = st.max_distance_mm, st.step_mm, st.body_diameter_mm
    body_r = 0.5 * body_diameter_mm
    colours = [GREEN if k % 2 == 0 else RED for k in range(len(P))]
    e_truth = np.linalg.norm(F_truth - X[:, :2], axis=1)
    e_cal = np.linalg.norm(F_cal - X[:, :2], axis=1)
    e_px = np.linalg.norm(px - tpx, axis=1)
    rows = []
    for k in range(len(P)):
        seen = bool(np.all(np.isfinite(tpx[k])))
        found = bool(np.all(np.isfinite(px[k])))
        rows.append({"index": k, "colour": "green" if colours[k] == GREEN else "red", "distance_from_body_mm": P[k, 0],
                     "azimuth_deg": math.degrees(P[k, 1]), "true_mm": X[k].tolist(), "in_view": seen, "detected": found,
                     "px": px[k].tolist() if found else None, "px_error": float(e_px[k]) if found and seen else None,
                     "floor_error_mm": {"calibration": None if not np.isfinite(e_cal[k]) else float(e_cal[k]),
                                        "truth": None if not np.isfinite(e_truth[k]) else float(e_truth[k])},
                     "reasons": (list(why.get(k, ())) + ([] if not found or np.isfinite(e_cal[k]) else
                                                        ["the calibrated rim gives this pixel no floor point (outside its "
                                                         "fitted radii)" if rim is not None else "no rim calibration"]))
                     or None})
    bands = []
    edges = np.arange(0.0, max_distance_mm + step_mm, 2 * step_mm)
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (P[:, 0] >= lo) & (P[:, 0] < hi + (1e-6 if hi >= max_distance_mm else 0))
        seen = m & np.all(np.isfinite(tpx), 1)
        det = m & np.all(np.isfinite(px), 1)
        ec, et = e_cal[det & np.isfinite(e_cal)], e_truth[det & np.isfinite(e_truth)]
        bands.append({"band_mm": [float(lo), float(hi)], "dots": int(m.sum()), "in_view": int(seen.sum()),
                      "detected": int(det.sum()), "detection_rate_in_view": (float(det.sum() / seen.sum()) if seen.any() else None),
                      "floor_error_mm": {"calibration": _stats(ec), "truth": _stats(et)}})
    seen_all = np.all(np.isfinite(tpx), 1)
    det_all = np.all(np.isfinite(px), 1)
    within = det_all & (P[:, 0] <= TARGET_OUT_TO_MM)
    inside = within & np.isfinite(e_cal)
    worst = float(np.max(e_cal[inside])) if inside.any() else None
    return {"schema": LASER_SCHEMA, "scene": ds.scene_name, "calibration": cal.where, "calibration_model": cal.model,
            "dataset": str(ds.folder), "calibration_placed": placed, "scale": ds.scale, "seed": st.seed,
            "spp": int(st.spp), "camera": cam, "mirror": mir,
            "assumptions": {"body": f"Jud et al.'s {body_diameter_mm:g} mm acrylic sphere, taken as perfectly clear and not "
                                    f"rendered; distances from its outline, {body_r:g} mm from the rig axis",
                            "dot": f"a glowing sphere of {DOT_RADIUS_MM} mm radius resting on the floor, radiance "
                                   f"{DOT_INTENSITY:g} (the LEDs': 4); green and red",
                            "floor": "the world's z = 0, known from the mounting; the calibration placed by " + placed},
            "rim_calibration": rim_doc,
            "nearest_in_view_mm": float(P[seen_all, 0].min()) if seen_all.any() else None,
            "nearest_detected_mm": float(P[det_all, 0].min()) if det_all.any() else None,
            "detected": int(det_all.sum()), "in_view": int(seen_all.sum()), "dots": len(P),
            "px_error": _stats(e_px[det_all & seen_all]),
            "target": {"error_mm_max": TARGET_ERROR_MM, "out_to_mm": TARGET_OUT_TO_MM, "detected": int(within.sum()),
                       "placed": int(inside.sum()),
                       "measured_median_mm": float(np.median(e_cal[inside])) if inside.any() else None,
                       "measured_max_mm": worst,
                       "measured_p95_mm": float(np.percentile(e_cal[inside], 95)) if inside.any() else None,
                       "met": (worst is not None and worst <= TARGET_ERROR_MM and int(inside.sum()) == int(within.sum()))},
            "bands": bands, "rows": rows}


def _stats(e: np.ndarray) -> dict[str, Any] | None:
    if not len(e):
        return None
    return {"n": int(len(e)), "median": float(np.median(e)), "p90": float(np.percentile(e, 90)), "max": float(np.max(e))}


def _plot(path: Path, d, P, X, F_cal, F_truth, centre, body_r) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(12, 5))
    a = axs[0]
    th = np.linspace(0, 2 * np.pi, 200)
    a.plot(centre[0] + body_r * np.cos(th), centre[1] + body_r * np.sin(th), "k-", lw=0.8, label="body outline")
    col = np.array(["g" if r["colour"] == "green" else "r" for r in d["rows"]])
    seen = np.array([r["in_view"] for r in d["rows"]])
    det = np.array([r["detected"] for r in d["rows"]])
    a.scatter(X[~seen, 0], X[~seen, 1], s=6, c="0.7", label="not in the rim view")
    a.scatter(X[seen & ~det, 0], X[seen & ~det, 1], s=14, facecolors="none", edgecolors="k", label="in view, not detected")
    a.scatter(X[det, 0], X[det, 1], s=10, c=list(col[det]), label="detected (true position)")
    ok = np.all(np.isfinite(F_cal), 1)
    a.plot(F_cal[ok, 0], F_cal[ok, 1], "k+", ms=4, label="placed through the calibration")
    a.set(aspect="equal", xlabel="x (mm)", ylabel="y (mm)", title="laser dots on the floor (Jud Fig. 14)")
    a.legend(fontsize=7, loc="upper right")
    a = axs[1]
    for name, F, c in (("calibration", F_cal, "C3"), ("truth", F_truth, "C0")):
        e = np.linalg.norm(F - X[:, :2], axis=1)
        m = np.isfinite(e)
        a.plot(P[m, 0], e[m], ".", ms=4, color=c, label=f"through the {name}")
    a.axhline(TARGET_ERROR_MM, color="k", ls=":", lw=0.8, label="target 3 mm")
    a.set(xlabel="distance from the body (mm)", ylabel="floor position error (mm)", yscale="log",
          title=f"nearest detected {d['nearest_detected_mm']} mm from the body")
    a.legend(fontsize=8)
    fig.suptitle(f"{d['scene']}: laser dots through the inner rim of mirror {d['mirror']!r}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

