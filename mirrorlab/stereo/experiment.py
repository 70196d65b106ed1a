"""Ozawa et al.'s distance experiment (Sensors 2023, Sect. 3.2), rendered with ground truth.

A flat textured target (their cardboard) stands at each distance from the rig axis; each
distance is measured ``repeats`` times, each time with its own sensor-noise seed and a small
random jitter of the target's pose (distance, azimuth, height, yaw: the actual distance of
every repeat is recorded).  The frame is rendered once per distance (only the part of the image
the mirror covers); each repeat re-renders the target's window with the jittered pose.  Every
geometry (``nominal``: Ozawa's exact central expansion with the catalogue mirror about the nominal
image centre; ``nominal-centred``: the same about the image centre measured in one frame, the
centre of the mirror's rim, as a user of the method finds ``(x_c, y_c)``; ``truth``:
the model-based expansion of the as-built, deformed, mis-assembled rig, i.e. what a perfect
calibration gives; or a CALIB.json) measures the same images.  The measured distance of a
repeat is the median over the matched pixels of the target's central part (60 % of its width
and height) of the panorama distance.

``DIR/distance.json`` (per geometry and distance: actual, mean measured, mean absolute error,
relative error, standard deviation, repeats), ``DIR/table.md`` beside Ozawa Table 2,
``DIR/distance.png`` (errors with the analytic depth resolution), and per distance the
panoramas and depth image of the first repeat under ``DIR/examples/``.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zlib
from pathlib import Path
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from ..frames import apply_T, invert_T
from ..serialize import DocumentResult, write_json_atomic
from .depth import MatcherSettings, StereoPipeline, depth_colour, refine_region
from ..render.dataset import film_window
from .geometry import CENTRED
from .panorama import PanoramaSpec

__all__ = ["OZAWA_TABLE2", "Jitter", "ExperimentSettings", "DistanceSummary", "distance_experiment", "depth_resolution", "target_region", "target_centre_px"]

# Ozawa et al. 2023, Table 2, proposed method: actual (m) -> measured (m), mean abs. error (m), relative error (%)
OZAWA_TABLE2 = {1.0: (1.00, 0.00, 0.0), 2.0: (2.02, 0.02, 1.0), 3.0: (3.06, 0.06, 2.0), 4.0: (4.10, 0.10, 2.5),
                5.0: (4.87, 0.13, 2.6)}


@dataclasses.dataclass(frozen=True)
class Jitter:
    """Uniform half-ranges of the target-pose jitter between repeats (mm, degrees)."""

    distance_mm: float = 10.0
    azimuth_deg: float = 1.0
    height_mm: float = 10.0
    yaw_deg: float = 3.0

    def draw(self, rng: np.random.Generator) -> dict[str, float]:
        u = rng.uniform(-1.0, 1.0, 4)
        return {"distance_mm": u[0] * self.distance_mm, "azimuth_deg": u[1] * self.azimuth_deg,
                "height_mm": u[2] * self.height_mm, "yaw_deg": u[3] * self.yaw_deg}


def depth_resolution(distance_mm: np.ndarray, baseline_mm: float, f_v: float, step_px: float = 1.0) -> np.ndarray:
    """Change of the distance (mm) for a disparity step of ``step_px``: ``Y^2 step / (B f_v)``."""
    Y = np.asarray(distance_mm, float)
    return Y * Y * step_px / (baseline_mm * f_v)


def target_region(spec: PanoramaSpec, target, T_world_rig: np.ndarray, viewpoint_rig: np.ndarray,
                  fraction: float = 0.6) -> np.ndarray:
    """Mask ``(H, W)`` of the panorama pixels that see the central ``fraction`` (of width and height)
    of ``target`` (a :class:`~mirrorlab.scene.world.FlatTarget`) from ``viewpoint_rig``."""
    import cv2

    T_rig_target = invert_T(T_world_rig) @ target.T_world_target(T_world_rig)
    pts = target.outline_target(16) * np.array([fraction, fraction, 1.0])
    uv = spec.pixel_of(apply_T(T_rig_target, pts) - viewpoint_rig)
    mask = np.zeros((spec.height, spec.width), np.uint8)
    if np.all(np.isfinite(uv)):
        cv2.fillPoly(mask, [np.rint(uv).astype(np.int32)], 1)
    return mask.astype(bool)


def target_centre_px(spec: PanoramaSpec, target, T_world_rig: np.ndarray, viewpoint_rig: np.ndarray) -> tuple[float, float]:
    """Panorama pixel ``(u, v)`` of the target's centre seen from ``viewpoint_rig``."""
    c = (invert_T(T_world_rig) @ target.T_world_target(T_world_rig))[:3, 3]
    uv = spec.pixel_of(c - viewpoint_rig)
    return float(uv[0]), float(uv[1])


def _target_window(rr, camera: str, target, margin_px: float) -> tuple[int, int, int, int] | None:
    """Window (x0, y0, w, h) around the target's image in ``camera`` (ground-truth projection)."""
    from ..geometry.projection import project_points

    c = rr.cameras[camera]
    m = rr.mirrors[c.mirror]
    p = m.design.profile
    X_w = apply_T(target.T_world_target(rr.T_world_rig), target.outline_target(12))
    px, _ = project_points(m.surface, c.intrinsics, rr.T_mirror_cam(camera), apply_T(invert_T(m.T_world_mirror), X_w),
                           (p.stereo_inner_radius, p.outer_radius))
    return film_window(px, c.intrinsics.width, c.intrinsics.height, margin_px)


def _summary(actual: np.ndarray, measured: np.ndarray) -> dict[str, Any]:
    ok = np.isfinite(measured)
    if not ok.any():
        return {"n": 0, "failed": int((~ok).sum())}
    a, m = actual[ok], measured[ok]
    err = m - a
    return {"n": int(ok.sum()), "failed": int((~ok).sum()), "actual_m": float(a.mean()) / 1000,
            "measured_m": float(m.mean()) / 1000, "mean_abs_error_m": float(np.abs(err).mean()) / 1000,
            "mean_error_m": float(err.mean()) / 1000,
            "relative_error_pct": float(np.mean(np.abs(err) / a) * 100),
            "relative_error_of_mean_pct": float(abs(m.mean() - a.mean()) / a.mean() * 100),
            "std_m": float(m.std(ddof=1)) / 1000 if ok.sum() > 1 else 0.0}


@dataclasses.dataclass(frozen=True)
class ExperimentSettings:
    """Everything that determines a distance experiment besides the scene (what its redo command passes).

    ``geometries``: ``nominal``, ``nominal-centred`` (the nominal one with the image centres measured
    from a frame: :func:`_centred_geometry`), ``truth`` and/or CALIB.json paths, each measuring the same images;
    the panorama: ``width`` x ``height`` px (default: square pixels at the horizon) over
    ``elevation_deg`` (default: the scene's stereo band), or ``spec`` given whole; ``matcher``: default from
    the nearest distance; target size, height, azimuth, finest texture (mm, deg); ``scale`` of the
    cameras; ``spp`` of the frame (default the scene's) and ``window_spp`` of the target's window;
    ``deform`` / ``assembly`` / ``noise``: None takes the scene's."""

    distances_m: tuple[float, ...] = (1.0, 2.0, 3.0, 4.0, 5.0)
    repeats: int = 20
    geometries: tuple[str, ...] = ("nominal", "truth")
    width: int = 2048
    height: int | None = None
    elevation_deg: tuple[float, float] | None = None
    spec: PanoramaSpec | None = None
    matcher: MatcherSettings | None = None
    target_size_mm: tuple[float, float] = (450.0, 350.0)
    target_height_mm: float = 450.0
    target_azimuth_deg: float = 60.0
    target_feature_mm: float = 6.0
    jitter: Jitter = dataclasses.field(default_factory=Jitter)
    scale: float = 1.0
    spp: int | None = None
    window_spp: int | None = 16
    seed: int = 0
    deform: bool | None = None
    assembly: bool | None = None
    noise: bool | None = None
    variant: str | None = None

    def __post_init__(self) -> None:
        d = tuple(float(x) for x in self.distances_m)
        if not d or min(d) <= 0:
            raise InputError("distances must be > 0 m", field="--distances")
        if self.repeats < 1:
            raise InputError("must be >= 1", field="--repeats")
        object.__setattr__(self, "distances_m", d)
        object.__setattr__(self, "geometries", tuple(self.geometries))


@dataclass(frozen=True)
class DistanceSummary(DocumentResult):
    """A distance experiment (distance.json is :meth:`to_dict`).  ``relative_error_pct[geometry][distance]``:
    the relative error of the mean measured distance (%), None where no repeat was measured."""

    scene: str
    distances_m: tuple[float, ...]
    relative_error_pct: Mapping[str, Mapping[str, float | None]]
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "DistanceSummary":
        return cls(d["scene"], tuple(d["settings"]["distances_m"]),
                   {g: {k: r.get("relative_error_pct") for k, r in res.items()} for g, res in d["results"].items()}, dict(d))


def distance_experiment(scene, out: str | Path, settings: ExperimentSettings | None = None,
                        echo: Callable[[str], None] | None = None, progress: bool = True, **overrides) -> DistanceSummary:
    """Run the experiment into ``out``; returns the ``distance.json`` document.  ``overrides``: fields of
    :class:`ExperimentSettings` (``distance_experiment(scene, out, repeats=2, scale=0.25)``)."""
    st = dataclasses.replace(settings or ExperimentSettings(), **overrides)
    sc, rr, tgt0 = _experiment_scene(scene, st)
    geoms = _experiment_geometries(sc, rr, st)
    return _run_experiment(scene, sc, rr, tgt0, geoms, st, Path(out), echo or (lambda m: None), progress)


def _experiment_scene(scene, st: ExperimentSettings):
    """The scene with the target instead of the boards, the sensor noise as asked; its as-built rig."""
    from ..render.scene_dict import camera_render_intrinsics
    from ..scene.realise import realise
    from ..scene.scene import load_scene
    from ..scene.world import FlatTarget

    sc = load_scene(scene)
    dists, jit = st.distances_m, st.jitter
    tgt0 = FlatTarget("target", dists[0] * 1000, st.target_azimuth_deg, st.target_height_mm, tuple(st.target_size_mm),
                      texture_seed=1, feature_mm=st.target_feature_mm)
    world = dataclasses.replace(sc.world, boards=False, targets=(tgt0,))
    T_wr = sc.rig.T_world_rig
    for D in dists:
        t = dataclasses.replace(tgt0, distance_mm=D * 1000 + jit.distance_mm)
        edge = apply_T(t.T_world_target(T_wr), t.outline_target(4))
        if not np.all(world.room.contains(edge, 10.0)):
            raise InputError(f"a target at {D:g} m (azimuth {st.target_azimuth_deg:g} deg) does not fit in the room "
                             f"({' x '.join(f'{v / 1000:g}' for v in world.room.size_mm)} m)", field="--distances",
                             source=sc.source)
    sens = sc.sensor if st.noise is None else dataclasses.replace(sc.sensor, noise=bool(st.noise))
    sc = dataclasses.replace(sc, world=world, sensor=sens)
    rr = realise(sc, scale=st.scale, deform=st.deform, assembly=st.assembly)
    for c in rr.cameras.values():
        if camera_render_intrinsics(c) is not c.intrinsics:
            raise InputError(f"camera {c.name!r} has lens distortion, non-square pixels or (with a thin lens) an "
                             "off-centre principal point; the experiment renders "
                             "windows of the ideal image only", field="rig.cameras")
    return sc, rr, tgt0


def _experiment_geometries(sc, rr, st: ExperimentSettings) -> dict[str, Any]:
    """Nominal / truth of this very rig (scale, deformation and assembly as rendered), or CALIB.json files."""
    from .geometry import from_real, load_geometry

    geoms = {}
    for g in st.geometries:
        if g in ("nominal", "truth"):
            geoms[g] = from_real(rr, g, sc.source or sc.name)
        elif g == CENTRED:
            geoms[g] = None      # needs an image: made by _centred_geometry once the renderer is up
        else:
            geo = load_geometry(g, sc)
            for name, c in rr.cameras.items():
                try:
                    K = geo.sensor(name).intrinsics
                except (KeyError, InputError):
                    raise InputError(f"the calibration has no camera {name!r} of rig {sc.name!r}", field="--geometry",
                                     source=str(g)) from None
                if (K.width, K.height) != (c.intrinsics.width, c.intrinsics.height):
                    raise InputError(f"camera {name!r} is {K.width}x{K.height} px in the calibration but "
                                     f"{c.intrinsics.width}x{c.intrinsics.height} px at --scale {st.scale:g}: calibrate "
                                     "at the scale the experiment renders at (or pass that --scale)",
                                     field="--geometry", source=str(g))
            geoms[Path(g).stem] = geo
    return geoms


def _centred_geometry(renderer, key: str, sc, rr, tgt0, spp: int, seed: int, out: Path, say):
    """The ``nominal-centred`` geometry: the nominal one with each camera's image centre ``(x_c, y_c)``
    measured in a picture, as a user of Ozawa's method does once after assembly.  The picture: the
    first distance's scene (target at its nominal pose), rendered over the mirror and its holder and
    read through the sensor model (its own noise seed); the centre: :func:`mirrorlab.detect.rim.detect_rim`,
    searched from the nominal rim's image, between it and the holder flange's outer edge.  Only the
    image is used; the as-built rim's true image centre and the image of its axis point are recorded
    beside it for checking (``image_centre`` of the geometry in distance.json), never used."""
    from ..detect.rim import detect_rim
    from ..io.images import write_png
    from ..render.scene_dict import target_to_world
    from ..render.sensor import apply_sensor
    from ..surfaces.design import DesignSurface
    from .geometry import from_real, rim_centre_px, with_image_centres

    nominal = from_real(rr, "nominal", sc.source or sc.name)
    renderer.set_transform(key, target_to_world(tgt0, rr.T_world_rig))
    found: dict[str, Any] = {}
    t0 = time.perf_counter()
    for cam, c in rr.cameras.items():
        m = rr.mirrors[c.mirror]
        prof, body = m.design.profile, m.design.body
        K = c.intrinsics
        T_mc_nom = invert_T(m.T_world_mirror_nominal) @ c.T_world_cam_nominal
        guess, r_rim, _ = rim_centre_px(DesignSurface.of(m.design), K, T_mc_nom, prof.outer_radius)
        if not body.flange_radius > prof.outer_radius:
            raise InputError(f"the image centre is found at the mirror's edge against its holder; mirror {m.name!r} has "
                             f"none beyond its rim (body.flange_radius = profile.outer_radius)", field="body.flange_radius",
                             source=m.design.name)
        fl = K.project(apply_T(invert_T(T_mc_nom), np.array([[body.flange_radius, 0.0, body.flange_top_z]])))[0]
        r_fl = float(np.hypot(fl[0] - guess[0], fl[1] - guess[1]))
        q = 0.5 * (r_fl - r_rim)          # the search covers centres within q / 2 of the nominal one
        win = film_window(np.array([[guess[0] - r_fl, guess[1] - r_fl], [guess[0] + r_fl, guess[1] + r_fl]]),
                          K.width, K.height, 8.0)
        x0, y0, w, h = win
        lin = renderer.render(cam, spp=spp, seed=zlib.crc32(f"centre:{seed}:{cam}".encode()) & 0x7FFFFFFF, crop=win)
        digital = apply_sensor(lin, sc.sensor, zlib.crc32(f"noise:centre:{seed}:{cam}".encode()) & 0x7FFFFFFF)
        (out / "examples").mkdir(exist_ok=True)
        write_png(out / "examples" / f"centre_frame.{cam}.png", digital if digital.dtype == np.uint8 else
                  (digital >> 8).astype(np.uint8))
        fit = detect_rim(digital, (guess[0] - x0, guess[1] - y0), (r_rim - q, r_rim + q))
        det = (fit.centre[0] + x0, fit.centre[1] + y0)
        true_c, true_r, axis = rim_centre_px(m.surface, K, rr.T_mirror_cam(cam), prof.outer_radius)
        found[cam] = {"detected_px": list(det), "nominal_px": list(guess), "true_rim_centre_px": list(true_c),
                      "true_axis_px": list(axis),
                      "detected_minus_true_px": [det[0] - true_c[0], det[1] - true_c[1]],
                      "detected_minus_nominal_px": [det[0] - guess[0], det[1] - guess[1]],
                      "radius_px": {"detected": float(math.sqrt(fit.ellipse.axes[0] * fit.ellipse.axes[1])),
                                    "true": true_r, "nominal": r_rim},
                      "search_px": [r_rim - q, r_rim + q], "window": [int(v) for v in win],
                      "fit": {**fit.to_dict(), "centre_px": list(det),
                              "guess_px": list(guess)},
                      "frame": {"distance_m": tgt0.distance_mm / 1000, "spp": spp}}
        say(f"image centre of {cam}: detected ({det[0]:.2f}, {det[1]:.2f}) px, nominal ({guess[0]:.2f}, {guess[1]:.2f}), "
            f"as-built rim ({true_c[0]:.2f}, {true_c[1]:.2f}): detected - true ({det[0] - true_c[0]:+.3f}, "
            f"{det[1] - true_c[1]:+.3f}) px; {fit.n_edges} of {fit.n_rays} rays, rms {fit.ellipse.rms_px:.2f} px")
    say(f"image centres found in {time.perf_counter() - t0:.1f} s")
    return with_image_centres(nominal, {c: tuple(v["detected_px"]) for c, v in found.items()}), found


def _run_experiment(scene, sc, rr, tgt0, geoms, st: ExperimentSettings, out: Path, say, progress: bool) -> DistanceSummary:
    from tqdm import tqdm

    from ..io.ply import read_ply
    from ..render.assets import prepare_assets
    from ..render.mitsuba_adapter import Renderer
    from ..render.scene_dict import build_scene_dict, target_to_world, valid_spp

    t_start = time.perf_counter()
    dists, repeats, jit, scale, seed = st.distances_m, st.repeats, st.jitter, st.scale, st.seed
    spec = st.spec or PanoramaSpec(st.width, st.height, st.elevation_deg or sc.stereo.panorama_elevation_deg)
    assets = prepare_assets(out, rr, say)
    bodies = {n: read_ply(Path(assets[f"mirror_body.{n}"])) for n in rr.mirrors}
    renderer = Renderer(build_scene_dict(rr, assets, sc.render, None, None, seed, bodies=bodies),
                        prefer=st.variant or sc.render.variant)
    say(f"variant {renderer.choice.variant}; scene loaded in {renderer.load_seconds:.1f} s")
    key = "target__target"
    spp = valid_spp(sc.render.frame_spp if st.spp is None else int(st.spp), sc.render.active_sampler)
    centres = None
    if CENTRED in geoms:
        geoms[CENTRED], centres = _centred_geometry(renderer, key, sc, rr, tgt0, spp, seed, out, say)
    any_g = next(iter(geoms.values()))
    up, lo = any_g.upper_lower()
    matcher = st.matcher
    if matcher is None:
        need = 1.3 * spec.f_v * any_g.baseline_mm / (min(dists) * 1000)
        matcher = MatcherSettings(num_disparities=int(max(64, 16 * math.ceil(need / 16))))
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "scene.json", sc.to_dict())
    say(f"rig {sc.name}: baseline {any_g.baseline_mm:.1f} mm, panorama {spec.width}x{spec.height}, f_v {spec.f_v:.1f} px, "
        f"{matcher.num_disparities} disparities")
    t0 = time.perf_counter()
    pipes = {name: StereoPipeline(g, spec, matcher, progress=say) for name, g in geoms.items()}
    say(f"expansions ready in {time.perf_counter() - t0:.1f} s")
    # render only where some expansion samples the image
    crops = {}
    for cam in (up, lo):
        K = rr.cameras[cam].intrinsics
        pts = []
        for p in pipes.values():
            e = p.exp_upper if cam == up else p.exp_lower
            pts.append(np.stack([e.map_x[e.valid], e.map_y[e.valid]], -1))
        crops[cam] = film_window(np.concatenate(pts), K.width, K.height, 4.0)
    wspp = valid_spp(sc.render.feature_spp if st.window_spp is None else int(st.window_spp), sc.render.sampler)
    f_v, B = spec.f_v, {n: p.baseline_mm for n, p in pipes.items()}
    per: dict[str, dict[str, Any]] = {n: {} for n in pipes}
    timing = {"render_frame": [], "render_window": [], "sensor": [], "depth": {n: [] for n in pipes}}
    (out / "examples").mkdir(exist_ok=True)
    redo = _redo(out, scene, st, spec)

    def document(status: str) -> dict[str, Any]:
        return _document(status, sc, rr, st, spec, matcher, spp, wspp, up, geoms, pipes, B, f_v, per, timing,
                         time.perf_counter() - t_start, redo, centres)

    with tqdm(total=len(dists) * repeats, desc="distance experiment", unit="repeat", disable=not progress) as bar:
        for di, D in enumerate(dists):
            tgt = dataclasses.replace(tgt0, distance_mm=D * 1000)
            renderer.set_transform(key, target_to_world(tgt, rr.T_world_rig))
            base = {}
            for cam in (up, lo):
                t1 = time.perf_counter()
                K = rr.cameras[cam].intrinsics
                img = np.zeros((K.height, K.width, 3), np.float32)
                x0, y0, w, h = crops[cam]
                img[y0:y0 + h, x0:x0 + w] = renderer.render(cam, spp=spp, seed=seed * 1000 + di, crop=crops[cam])
                base[cam] = img
                timing["render_frame"].append(time.perf_counter() - t1)
            rows = {n: [] for n in pipes}
            for r in range(repeats):
                rng = np.random.default_rng(np.random.SeedSequence([seed, di, r, 0xD157]))
                j = jit.draw(rng)
                tj = dataclasses.replace(tgt, distance_mm=tgt.distance_mm + j["distance_mm"],
                                         azimuth_deg=tgt.azimuth_deg + j["azimuth_deg"],
                                         height_mm=tgt.height_mm + j["height_mm"], yaw_deg=j["yaw_deg"])
                renderer.set_transform(key, target_to_world(tj, rr.T_world_rig))
                imgs = {cam: _repeat_image(renderer, rr, sc.sensor, cam, base[cam], crops[cam], tj, (seed, di, r), wspp,
                                           24.0 * scale + 8.0, timing) for cam in (up, lo)}
                for n, p in pipes.items():
                    res = p.run(imgs[up], imgs[lo])
                    timing["depth"][n].append(res.timing_s["total"])
                    mask = target_region(spec, tj, rr.T_world_rig, p.exp_upper.viewpoint_rig)
                    row = _measure(p, res, mask, spec, tj, rr.T_world_rig)
                    row = {"repeat": r, "actual_mm": float(tj.distance_mm), "jitter": j, **row}
                    rows[n].append(row)
                    if r == 0:
                        _write_example(out / "examples" / f"{D:g}m", n, n == next(iter(pipes)), res, mask)
                bar.update()
            for n in pipes:
                per[n][f"{D:g}"] = _distance_summary(rows[n], D, B[n], f_v)
            # what is finished stays on disk if a later distance fails
            write_json_atomic(out / "distance.json", document("running"))
            say("  " + "; ".join(f"{n}: {per[n][f'{D:g}'].get('measured_m', float('nan')):.3f} m "
                                 f"({per[n][f'{D:g}'].get('relative_error_pct', float('nan')):.2f} %; refined "
                                 f"{per[n][f'{D:g}']['refined'].get('relative_error_pct', float('nan')):.2f} %)" for n in pipes)
                + f" at {D:g} m")
    doc = document("complete")
    write_json_atomic(out / "distance.json", doc)
    (out / "table.md").write_text(distance_table(doc))
    distance_plot(doc, out / "distance.png")
    uc, _ = target_centre_px(spec, tgt0, rr.T_world_rig, next(iter(pipes.values())).exp_upper.viewpoint_rig)
    examples_figure(doc, out, int(round(uc)))
    return DistanceSummary.from_dict(doc)


def _mean(v) -> float | None:
    return float(np.mean(v)) if len(v) else None


def _document(status: str, sc, rr, st: ExperimentSettings, spec: PanoramaSpec, matcher, spp: int, wspp: int, up: str,
              geoms, pipes, B, f_v: float, per, timing, total_s: float, redo: str,
              centres: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The ``distance.json`` document (so far: ``status`` running, then complete)."""
    dists, repeats, jit, scale, seed = st.distances_m, st.repeats, st.jitter, st.scale, st.seed
    return {
        "schema": "mirrorlab.distance-experiment/1", "status": status, "scene": sc.name, "scene_file": "scene.json",
        "settings": {"distances_m": list(dists), "repeats": repeats, "scale": scale, "spp": spp, "window_spp": wspp,
                     "seed": seed, "deform": rr.mirrors[up].deformation is not None, "assembly": rr.assembly is not None,
                     "noise": sc.sensor.noise, "jitter": dataclasses.asdict(jit),
                     "target": {"size_mm": list(st.target_size_mm), "height_mm": st.target_height_mm,
                                "azimuth_deg": st.target_azimuth_deg, "feature_mm": st.target_feature_mm},
                     "panorama": spec.to_dict(), "matcher": matcher.to_dict(), "region_fraction": 0.6},
        "geometries": {n: {"source": g.source, "expansion": pipes[n].method, "distance": pipes[n].distance,
                           "baseline_mm": B[n], "f_v_px": f_v, **({"image_centre": centres} if n == CENTRED else {})}
                       for n, g in geoms.items()},
        "results": per, "ozawa_table2": {f"{k:g}": list(v) for k, v in OZAWA_TABLE2.items()},
        "timing_s": {"total": total_s,
                     "render_frame_mean": _mean(timing["render_frame"]),
                     "render_window_mean": _mean(timing["render_window"]),
                     "sensor_mean": _mean(timing["sensor"]),
                     "depth_per_frame_mean": {n: _mean(v) for n, v in timing["depth"].items()}},
        "redo": redo,
    }


def _repeat_image(renderer, rr, sensor, cam: str, base: np.ndarray, crop, tj, seeds: tuple[int, int, int], wspp: int,
                  margin_px: float, timing: dict) -> np.ndarray:
    """One repeat's digital image of ``cam``: the distance's frame ``base`` with the jittered target's
    window re-rendered, through the sensor model (only inside ``crop``, where the expansions sample)."""
    from ..render.sensor import apply_sensor

    seed, di, r = seeds
    t1 = time.perf_counter()
    lin = base.copy()
    win = _target_window(rr, cam, tj, margin_px)
    if win is not None:
        x0, y0, w, h = win
        vseed = zlib.crc32(f"{seed}:{di}:{r}:{cam}".encode()) & 0x7FFFFFFF
        lin[y0:y0 + h, x0:x0 + w] = renderer.render(cam, spp=wspp, seed=vseed, crop=win)
    timing["render_window"].append(time.perf_counter() - t1)
    t1 = time.perf_counter()
    x0, y0, w, h = crop
    digital = np.zeros(lin.shape, np.uint8 if sensor.bits == 8 else np.uint16)
    nseed = zlib.crc32(f"noise:{seed}:{di}:{r}:{cam}".encode()) & 0x7FFFFFFF
    digital[y0:y0 + h, x0:x0 + w] = apply_sensor(lin[y0:y0 + h, x0:x0 + w], sensor, nseed)
    timing["sensor"].append(time.perf_counter() - t1)
    return digital


def _measure(p: StereoPipeline, res, mask: np.ndarray, spec: PanoramaSpec, tj, T_world_rig: np.ndarray) -> dict[str, Any]:
    """One geometry's measurement of one repeat: the median distance over the matched target pixels,
    and the sub-pixel refinement at the target's centre (or the reason there is none)."""
    vals = res.distance_mm[mask]
    good = vals[np.isfinite(vals)]
    row: dict[str, Any] = {"region_px": int(vals.size), "matched_fraction": float(good.size / max(1, vals.size))}
    if good.size < max(10, 0.1 * vals.size):
        return {**row, "measured_mm": None, "refined_mm": None,
                "reason": f"only {good.size} of {vals.size} target pixels matched"}
    row["measured_mm"] = float(np.median(good))
    row["disparity_px"] = float(np.nanmedian(res.disparity[mask]))
    # sub-pixel: direct alignment of the target region, evaluated at the target centre
    uc, vc = target_centre_px(spec, tj, T_world_rig, p.exp_upper.viewpoint_rig)
    ref = refine_region(res.pano_upper, res.pano_lower_ext, p.exp_lower.extra_top, mask, res.disparity, (uc, vc))
    if ref is not None:
        row["refined_mm"] = p.distance_at(uc, vc, ref["d0_px"])
        row["refinement"] = ref
    else:
        row["refined_mm"] = None
    return row


def _distance_summary(rows: list[dict[str, Any]], D: float, baseline_mm: float, f_v: float) -> dict[str, Any]:
    a = np.array([x["actual_mm"] for x in rows])
    m = np.array([np.nan if x["measured_mm"] is None else x["measured_mm"] for x in rows])
    s = _summary(a, m)
    s["refined"] = _summary(a, np.array([np.nan if x.get("refined_mm") is None else x["refined_mm"] for x in rows]))
    s["nominal_m"] = D
    s["resolution_1px_mm"] = float(depth_resolution(D * 1000, baseline_mm, f_v))
    s["resolution_subpx_mm"] = float(depth_resolution(D * 1000, baseline_mm, f_v, 1 / 16))
    s["repeats"] = rows
    return s


def _write_example(ex: Path, name: str, with_panoramas: bool, res, mask: np.ndarray) -> None:
    """First repeat of a distance: the panoramas (once) and each geometry's depth image."""
    from ..io.images import write_png

    ex.mkdir(parents=True, exist_ok=True)
    if with_panoramas:
        write_png(ex / "pano_upper.png", res.pano_upper)
        write_png(ex / "pano_lower.png", res.pano_lower)
    col = depth_colour(res.distance_mm)
    col[mask & ~np.isfinite(res.distance_mm)] = (255, 255, 255)
    write_png(ex / f"depth.{name}.png", col)


def examples_figure(doc: dict[str, Any], out: Path, centre_col: int, half: int = 160) -> Path | None:
    """``examples.png``: per distance, the upper panorama around the target and each geometry's
    depth image (first repeat; hue = distance, black = no match, white = target pixels unmatched)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..io.images import read_png

    ex = Path(out) / "examples"
    keys = [k for k in doc["results"][next(iter(doc["results"]))]]
    names = list(doc["results"])
    if not keys or not (ex / f"{keys[0]}m" / "pano_upper.png").exists():
        return None
    cols = 1 + len(names)
    fig, ax = plt.subplots(len(keys), cols, figsize=(3.2 * cols, 1.6 * len(keys) + 0.6), squeeze=False)
    for i, k in enumerate(keys):
        pano = read_png(ex / f"{k}m" / "pano_upper.png")
        W = pano.shape[1]
        idx = np.arange(centre_col - half, centre_col + half) % W
        ax[i, 0].imshow(pano[:, idx], cmap="gray", aspect="auto")
        ax[i, 0].set_ylabel(f"{float(k):g} m", fontsize=9)
        for j, n in enumerate(names):
            f = ex / f"{k}m" / f"depth.{n}.png"
            if f.exists():
                ax[i, 1 + j].imshow(read_png(f)[:, idx], aspect="auto")
            if i == 0:
                ax[i, 1 + j].set_title(f"depth, {n}", fontsize=9)
        if i == 0:
            ax[i, 0].set_title("upper panorama", fontsize=9)
    for a in ax.ravel():
        a.set_xticks([])
        a.set_yticks([])
    fig.suptitle("distance experiment, first repeat per distance (hue: distance, log 0.3-10 m; black: no match; "
                 "white: target pixels without a match)", fontsize=9)
    fig.tight_layout()
    path = Path(out) / "examples.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _redo(out, scene, st: ExperimentSettings, spec: PanoramaSpec) -> str:
    """The command that redoes the experiment: every setting resolved (the panorama included)."""
    from ..provenance import redo_command
    from ..scene.scene import scenes_dir

    src = scene if isinstance(scene, (str, Path)) else getattr(scene, "source", None) or scene.name
    p = Path(str(src))
    if p.suffix and p.resolve().parent == scenes_dir().resolve():
        src = p.stem
    j = st.jitter
    return redo_command("distance-experiment", (), {
        "scene": src, "distances": ",".join(f"{d:g}" for d in st.distances_m), "repeats": st.repeats,
        "geometry": ",".join(st.geometries), "scale": st.scale, "seed": st.seed, "out": out,
        "width": spec.width, "height": spec.height, "elevation": f"{spec.elevation_deg[0]:g},{spec.elevation_deg[1]:g}",
        "target-size": f"{st.target_size_mm[0]:g}x{st.target_size_mm[1]:g}", "target-height": st.target_height_mm,
        "target-feature-mm": st.target_feature_mm, "target-azimuth": st.target_azimuth_deg,
        "jitter": f"{j.distance_mm:g},{j.azimuth_deg:g},{j.height_mm:g},{j.yaw_deg:g}",
        "deform": st.deform, "assembly": st.assembly, "noise": st.noise})


def distance_table(doc: dict[str, Any]) -> str:
    """Markdown table of a distance experiment beside Ozawa et al. Table 2."""
    st = doc["settings"]
    names = list(doc["results"])
    lines = [f"# Distance experiment: {doc['scene']}", "",
             f"{st['repeats']} repeats per distance (sensor noise {'on' if st['noise'] else 'off'}, target jitter "
             f"+-{st['jitter']['distance_mm']:g} mm / +-{st['jitter']['azimuth_deg']:g} deg / +-{st['jitter']['yaw_deg']:g} deg yaw), "
             f"scale {st['scale']:g}, deformation {'on' if st['deform'] else 'off'}, assembly errors "
             f"{'on' if st['assembly'] else 'off'}; panorama {st['panorama']['width']}x{st['panorama']['height']} "
             f"(elevation {st['panorama']['elevation_deg'][0]:g}..{st['panorama']['elevation_deg'][1]:g} deg), "
             f"StereoSGBM {st['matcher']['mode']} block {st['matcher']['block_size']}, {st['matcher']['num_disparities']} disparities.",
             "", "Geometries: " + "; ".join(f"`{n}` = {g['source']} geometry, {g['expansion']} expansion, distance by "
                                            f"{g['distance']}, baseline {g['baseline_mm']:.1f} mm"
                                            for n, g in doc["geometries"].items()), "",
             *_centre_lines(doc),
             "Measured: the median of the SGM distances over the target's central 60 % (Ozawa's method: "
             "semi-global matching, then distance); refined: the disparity of that region by direct photometric "
             "alignment (a plane of disparities with gain and offset, Gauss-Newton from the SGM values), at the "
             "target's centre.  Relative error (RE): mean over the repeats of |measured - actual| / actual, each "
             "repeat against its own jittered actual distance; sd: standard deviation of the measured distances; "
             "1 px: distance change for one pixel of disparity (Y^2 / (B f_v)).  (n of N): only n of the N repeats had "
             "enough matched target pixels (at least 10 % of the region); the others are failures with their reason "
             "in distance.json.", ""]
    head = "| actual (m) | Ozawa measured (m) | Ozawa MAE (m) | Ozawa RE (%) |"
    sep = "|---|---|---|---|"
    for n in names:
        head += f" {n} measured (m) | {n} MAE (m) | {n} RE (%) | {n} sd (m) | {n} refined RE (%) |"
        sep += "---|---|---|---|---|"
    head += " 1 px (m) |"
    sep += "---|"
    lines += [head, sep]
    keys = list(doc["results"][names[0]])
    for k in keys:
        oz = doc["ozawa_table2"].get(k)
        row = f"| {float(k):.2f} | " + (" | ".join(f"{v:.2f}" if i < 2 else f"{v:.1f}" for i, v in enumerate(oz)) if oz else "- | - | -") + " |"
        for n in names:
            s = doc["results"][n][k]
            if not s.get("n"):
                row += " failed | - | - | - | - |"
                continue
            rf = s.get("refined", {})
            fails = f" ({s['n']} of {s['n'] + s['failed']})" if s["failed"] else ""
            row += (f" {s['measured_m']:.3f}{fails} | {s['mean_abs_error_m']:.3f} | {s['relative_error_pct']:.2f} | {s['std_m']:.3f} |"
                    + (f" {rf['relative_error_pct']:.2f} |" if rf.get("n") else " - |"))
        row += f" {doc['results'][names[0]][k]['resolution_1px_mm'] / 1000:.3f} |"
        lines.append(row)
    def worst(n, key=None):
        vals = [(s.get(key, {}) if key else s).get("relative_error_pct", float("nan")) for s in doc["results"][n].values()]
        return max(vals) if vals else float("nan")

    lines += ["", "Max relative error: " + "; ".join(f"{n} {worst(n):.2f} % (refined {worst(n, 'refined'):.2f} %)"
                                                      for n in names)
              + "; Ozawa et al. 2.6 %.", "", f"Redo: `{doc['redo']}`", ""]
    return "\n".join(lines)


def _centre_lines(doc: dict[str, Any]) -> list[str]:
    """The image centres a ``nominal-centred`` geometry measured (none: no lines)."""
    c = doc["geometries"].get(CENTRED, {}).get("image_centre")
    if not c:
        return []
    return ["Image centres of `nominal-centred` (the mirror's rim found in one frame; x, y px): " + "; ".join(
        f"{cam}: detected ({v['detected_px'][0]:.2f}, {v['detected_px'][1]:.2f}), nominal ({v['nominal_px'][0]:.2f}, "
        f"{v['nominal_px'][1]:.2f}), as-built rim ({v['true_rim_centre_px'][0]:.2f}, {v['true_rim_centre_px'][1]:.2f}), "
        f"detected - true ({v['detected_minus_true_px'][0]:+.3f}, {v['detected_minus_true_px'][1]:+.3f})"
        for cam, v in c.items()) + ".", ""]


def distance_plot(doc: dict[str, Any], path: Path) -> Path:
    """Relative error against distance per geometry, Ozawa's, and the analytic depth resolution."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    oz = doc["ozawa_table2"]
    xs = np.array([float(k) for k in oz])
    a1.plot(xs, [v[0] for v in oz.values()], "k^--", label="Ozawa et al. (real)")
    a2.plot(xs, [max(v[2], 0.01) for v in oz.values()], "k^--", label="Ozawa et al. (real; 0.0 % drawn at 0.01)")
    a2.axhline(1.0, color="r", lw=0.8, ls="--", label="target 1 %")
    B, fv = None, None
    for n, res in doc["results"].items():
        ks = [k for k in res if res[k].get("n")]
        x = np.array([res[k]["actual_m"] for k in ks])
        a1.errorbar(x, [res[k]["measured_m"] for k in ks], yerr=[res[k]["std_m"] for k in ks], fmt="o-", capsize=3, label=n)
        line, = a2.plot(x, [res[k]["relative_error_pct"] for k in ks], "o-", label=f"{n} (SGM median)")
        kr = [k for k in ks if res[k].get("refined", {}).get("n")]
        if kr:
            a2.plot([res[k]["actual_m"] for k in kr], [res[k]["refined"]["relative_error_pct"] for k in kr], "s--",
                    color=line.get_color(), label=f"{n} (refined)")
        B, fv = doc["geometries"][n]["baseline_mm"], doc["geometries"][n]["f_v_px"]
    xx = np.linspace(0.5, max(xs.max(), 1.0) * 1.05, 100)
    a1.plot(xx, xx, color="0.7", lw=0.8)
    if B:
        for step, ls in ((1.0, ":"), (1 / 16, "-.")):
            a2.plot(xx, depth_resolution(xx * 1000, B, fv, step) / (xx * 1000) * 100, color="0.4", ls=ls,
                    label=f"{'1' if step == 1 else '1/16'} px disparity step")
    a1.set_xlabel("actual distance (m)")
    a1.set_ylabel("measured distance (m)")
    a2.set_xlabel("actual distance (m)")
    a2.set_ylabel("relative error (%)")
    a2.set_yscale("log")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    a1.grid(alpha=0.3)
    a2.grid(alpha=0.3, which="both")
    fig.suptitle(f"{doc['scene']}: distance experiment ({doc['settings']['repeats']} repeats per distance)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
