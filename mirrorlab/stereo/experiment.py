"""Ozawa et al.'s distance experiment (Sensors 2023, Sect. 3.2) as a rendered dataset, measured with ground truth.

The plan (:func:`distance_scene`): a flat textured target (their cardboard) stands at each distance from the rig
axis; each distance is measured ``repeats`` times, each time with its own sensor-noise seed and a small random
jitter of the target's pose (distance, azimuth, height, yaw: the actual distance of every repeat is recorded).  One
frame of the scene's ``[world.sequence]`` per repeat: the image of the mirror and its holder is rendered once per
distance (the target at its nominal pose there), the target's window again at the repeat's jittered pose
(``render dataset`` renders it: :mod:`mirrorlab.render.sequence`; the digital images are synthesised through the
sensor model when the dataset is read).

The measurement (:func:`measure_distances`): every geometry (``nominal``: Ozawa's exact central expansion with the
catalogue mirror about the nominal image centre; ``nominal-centred``: the same about the image centre measured in
one frame, the centre of the mirror's rim, as a user of the method finds ``(x_c, y_c)``; ``truth``: the model-based
expansion of the rig exactly as rendered, i.e. what a perfect calibration gives; or a CALIB.json) measures the same
images.  The measured distance of a repeat is the median over the matched pixels of the target's central part (60 %
of its width and height) of the panorama distance.

``DIR/distance.json`` (per geometry and distance: actual, mean measured, mean absolute error, relative error,
standard deviation, repeats), ``DIR/table.md`` beside Ozawa Table 2, ``DIR/distance.png`` (errors with the analytic
depth resolution), and per distance the panoramas and depth image of the first repeat under ``DIR/examples/``
(:mod:`.experiment_figures`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from ..frames import apply_T, invert_T
from ..provenance import code_commit
from ..serialize import DocumentResult, write_json_atomic
from .depth import MatcherSettings, StereoPipeline, depth_colour, refine_region
from .experiment_figures import depth_resolution, distance_plot, distance_table, examples_figure
from .geometry import CENTRED
from .panorama import PanoramaSpec

__all__ = ["OZAWA_TABLE2", "Jitter", "ExperimentSettings", "DistanceSummary", "distance_scene", "measure_distances",
           "calibration_geometries", "distance_redo", "depth_resolution", "target_region", "target_centre_px", "DISTANCE_EXPERIMENT"]

# Ozawa et al. 2023, Table 2, proposed method: actual (m) -> measured (m), mean abs. error (m), relative error (%)
OZAWA_TABLE2 = {1.0: (1.00, 0.00, 0.0), 2.0: (2.02, 0.02, 1.0), 3.0: (3.06, 0.06, 2.0), 4.0: (4.10, 0.10, 2.5),
                5.0: (4.87, 0.13, 2.6)}
#: the sequence's name in a dataset's scene
DISTANCE_EXPERIMENT = "distance-targets"
TARGET_NAME = "target"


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

    The plan: ``distances_m``, ``repeats``, the target's size, height, azimuth and finest texture (mm, deg), its
    ``jitter``, ``seed``; ``noise``: the sensor noise (None: the scene's).  The render: ``scale`` of the cameras,
    ``spp`` of the background (default the scene's) and ``window_spp`` of the target's windows; ``deform`` /
    ``assembly``: None takes the scene's.  The measurement: ``geometries`` (``nominal``, ``nominal-centred``,
    ``truth`` and/or CALIB.json paths, each measuring the same images); the panorama: ``width`` x ``height`` px
    (default: square pixels at the horizon) over ``elevation_deg`` (default: the scene's stereo band), or ``spec``
    given whole; ``matcher``: default from the nearest distance."""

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
        if min(self.target_size_mm) <= 0:
            raise InputError("must be > 0", field="--target-size")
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

    def summary_lines(self) -> list[str]:
        out = []
        for n, errs in self.relative_error_pct.items():
            e = [float("nan") if v is None else v for v in errs.values()]
            out.append(f"{n}: relative error per distance " + ", ".join(f"{x:.2f} %" for x in e) + f" (max {max(e):.2f} %)")
        return out


# -- the plan --------------------------------------------------------------------------------------------------------
def distance_scene(scene, st: ExperimentSettings):
    """``scene`` with the distance experiment as its sequence (see the module): no board, the target in the world,
    one frame per repeat of each distance, the sensor noise as asked."""
    from ..scene.scene import load_scene
    from ..scene.world import FlatTarget, Sequence, SequenceFrame

    sc = load_scene(scene)
    dists, jit = st.distances_m, st.jitter
    tgt0 = FlatTarget(TARGET_NAME, dists[0] * 1000, st.target_azimuth_deg, st.target_height_mm,
                      tuple(st.target_size_mm), texture_seed=1, feature_mm=st.target_feature_mm)
    world = dataclasses.replace(sc.world, boards=False, leds=(), targets=(tgt0,))
    T_wr = sc.rig.T_world_rig
    frames = []
    for di, D in enumerate(dists):
        tgt = dataclasses.replace(tgt0, distance_mm=D * 1000)
        edge = apply_T(dataclasses.replace(tgt, distance_mm=D * 1000 + jit.distance_mm).T_world_target(T_wr),
                       tgt.outline_target(4))
        if not np.all(world.room.contains(edge, 10.0)):
            raise InputError(f"a target at {D:g} m (azimuth {st.target_azimuth_deg:g} deg) does not fit in the room "
                             f"({' x '.join(f'{v / 1000:g}' for v in world.room.size_mm)} m)", field="--distances",
                             source=sc.source)
        for r in range(st.repeats):
            j = jit.draw(np.random.default_rng(np.random.SeedSequence([st.seed, di, r, 0xD157])))
            tj = dataclasses.replace(tgt, distance_mm=tgt.distance_mm + j["distance_mm"],
                                     azimuth_deg=tgt.azimuth_deg + j["azimuth_deg"],
                                     height_mm=tgt.height_mm + j["height_mm"], yaw_deg=j["yaw_deg"])
            frames.append(SequenceFrame(targets=(tj,), background_targets=(tgt,)))
    seq = Sequence(tuple(frames), views="target-windows", spp=int(st.window_spp or 0), experiment=DISTANCE_EXPERIMENT,
                   parameters={"distances_m": list(dists), "repeats": st.repeats, "seed": st.seed,
                               "jitter": dataclasses.asdict(jit),
                               "target": {"size_mm": list(st.target_size_mm), "height_mm": st.target_height_mm,
                                          "azimuth_deg": st.target_azimuth_deg, "feature_mm": st.target_feature_mm}})
    sens = sc.sensor if st.noise is None else dataclasses.replace(sc.sensor, noise=bool(st.noise))
    return dataclasses.replace(sc, world=dataclasses.replace(world, sequence=seq), sensor=sens)


def calibration_geometries(scene, st: ExperimentSettings):
    """The calibrations among ``st.geometries`` (:class:`~mirrorlab.calibrate.calibration.Calibration` by name),
    each refused when it is not one of ``scene``'s rig at ``st.scale`` (checked before anything is rendered)."""
    from ..calibrate.calibration import Calibration
    from ..scene.realise import realise
    from ..scene.scene import load_scene

    cals, nominal = {}, None
    for g in st.geometries:
        if g in ("nominal", "truth", CENTRED):
            continue
        p = Path(g)
        if p.suffix != ".json" or not p.is_file():
            raise InputError(f"{g!r} is neither nominal, nominal-centred, truth nor an existing CALIB.json",
                             field="--geometry")
        if nominal is None:
            sc = load_scene(scene)
            nominal = realise(sc, scale=st.scale, deform=False, assembly=False).model(nominal=True)
        cals[p.stem] = Calibration.load(p).require_fits(nominal, st.scale, name=sc.name)
    return cals


# -- the measurement -------------------------------------------------------------------------------------------------
def _geometries(ds, names: tuple[str, ...]) -> dict[str, Any]:
    """Nominal / truth of the dataset's rig (as rendered), or the calibrations (``None`` for ``nominal-centred``:
    made from a frame by :func:`_centred_geometry`)."""
    from .geometry import from_calibration, from_dataset

    geoms: dict[str, Any] = {}
    for g in names:
        if g in ("nominal", "truth"):
            geoms[g] = from_dataset(ds, g)
        elif g == CENTRED:
            geoms[g] = None
        else:
            from ..calibrate.calibration import Calibration

            cal = Calibration.load(g).require_fits(ds.nominal_rig(), ds.scale, option=None, name=ds.scene_name or "")
            geoms[Path(g).stem] = from_calibration(cal, ds.scene_path)
    return geoms


def _centred_geometry(ds, frame, out: Path, say):
    """The ``nominal-centred`` geometry: the nominal one with each camera's image centre ``(x_c, y_c)``
    measured in a picture, as a user of Ozawa's method does once after assembly.  The picture: the dataset's
    first frame (the mirror and its holder, read through the sensor model); the centre:
    :func:`mirrorlab.detect.rim.detect_rim`, searched from the nominal rim's image, between it and the holder
    flange's outer edge.  Only the image is used; the as-built rim's true image centre and the image of its axis
    point are recorded beside it for checking (``image_centre`` of the geometry in distance.json), never used."""
    from ..detect.rim import detect_rim
    from ..geometry.camera import film_window
    from ..io.images import write_png
    from ..surfaces.design import DesignSurface
    from .geometry import from_dataset, rim_centre_px, with_image_centres

    nominal_rig, truth = ds.nominal_rig(), ds.as_built_rig()
    found: dict[str, Any] = {}
    t0 = time.perf_counter()
    (out / "examples").mkdir(parents=True, exist_ok=True)
    for v in frame.views:
        cam = v.camera
        c = nominal_rig.camera_index(cam)
        mi = nominal_rig.mirror_of(cam)
        design = ds.designs[nominal_rig.mirror_names[mi]]
        prof, body = design.profile, design.body
        K = nominal_rig.intrinsics[c]
        T_mc_nom = nominal_rig.T_mirror_cam(cam)
        guess, r_rim, _ = rim_centre_px(DesignSurface.of(design), K, T_mc_nom, prof.outer_radius)
        if not body.flange_radius > prof.outer_radius:
            raise InputError(f"the image centre is found at the mirror's edge against its holder; mirror "
                             f"{nominal_rig.mirror_names[mi]!r} has none beyond its rim (body.flange_radius = "
                             "profile.outer_radius)", field="body.flange_radius", source=design.name)
        fl = K.project(apply_T(invert_T(T_mc_nom), np.array([[body.flange_radius, 0.0, body.flange_top_z]])))[0]
        r_fl = float(np.hypot(fl[0] - guess[0], fl[1] - guess[1]))
        q = 0.5 * (r_fl - r_rim)          # the search covers centres within q / 2 of the nominal one
        x0, y0, w, h = win = film_window(np.array([[guess[0] - r_fl, guess[1] - r_fl], [guess[0] + r_fl, guess[1] + r_fl]]),
                                         K.width, K.height, 8.0)
        digital = ds.image(v)[y0:y0 + h, x0:x0 + w]
        write_png(out / "examples" / f"centre_frame.{cam}.png", digital if digital.dtype == np.uint8 else
                  (digital >> 8).astype(np.uint8))
        fit = detect_rim(digital, (guess[0] - x0, guess[1] - y0), (r_rim - q, r_rim + q))
        det = (fit.centre[0] + x0, fit.centre[1] + y0)
        true_c, true_r, axis = rim_centre_px(truth.surfaces[mi], K, truth.T_mirror_cam(cam), prof.outer_radius)
        found[cam] = {"detected_px": list(det), "nominal_px": list(guess), "true_rim_centre_px": list(true_c),
                      "true_axis_px": list(axis),
                      "detected_minus_true_px": [det[0] - true_c[0], det[1] - true_c[1]],
                      "detected_minus_nominal_px": [det[0] - guess[0], det[1] - guess[1]],
                      "radius_px": {"detected": float(math.sqrt(fit.ellipse.axes[0] * fit.ellipse.axes[1])),
                                    "true": true_r, "nominal": r_rim},
                      "search_px": [r_rim - q, r_rim + q], "window": [int(x) for x in win],
                      "fit": {**fit.to_dict(), "centre_px": list(det), "guess_px": list(guess)},
                      "frame": {"index": frame.index, "distance_m": _frame_target(ds, frame.index).distance_mm / 1000}}
        say(f"image centre of {cam}: detected ({det[0]:.2f}, {det[1]:.2f}) px, nominal ({guess[0]:.2f}, {guess[1]:.2f}), "
            f"as-built rim ({true_c[0]:.2f}, {true_c[1]:.2f}): detected - true ({det[0] - true_c[0]:+.3f}, "
            f"{det[1] - true_c[1]:+.3f}) px; {fit.n_edges} of {fit.n_rays} rays, rms {fit.ellipse.rms_px:.2f} px")
    say(f"image centres found in {time.perf_counter() - t0:.1f} s")
    return with_image_centres(from_dataset(ds, "nominal"), {c: tuple(x["detected_px"]) for c, x in found.items()}), found


def _frame_target(ds, k: int):
    """The target of frame ``k`` at its pose there (jittered)."""
    return ds.scene().world.sequence.frames[k].targets[0]


def _jitter_of(tj, tgt) -> dict[str, float]:
    """A repeat's jitter: its target's pose against the distance's nominal one."""
    return {"distance_mm": tj.distance_mm - tgt.distance_mm, "azimuth_deg": tj.azimuth_deg - tgt.azimuth_deg,
            "height_mm": tj.height_mm - tgt.height_mm, "yaw_deg": tj.yaw_deg}


@dataclass
class _Run:
    """A measurement under way: its pipelines and what they measured so far."""

    ds: Any
    spec: PanoramaSpec
    matcher: MatcherSettings
    geoms: dict[str, Any]
    pipes: dict[str, StereoPipeline]
    up: str
    lo: str
    centres: Mapping[str, Any] | None
    per: dict[str, dict[str, Any]] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=lambda: {"synthesis": [], "depth": {}})


def _open_run(ds, st: ExperimentSettings, out: Path, say) -> _Run:
    """The geometries, panorama, matcher and pipelines of a measurement of ``ds``; refused when a geometry samples
    image pixels the dataset did not render."""
    sc = ds.scene()
    spec = st.spec or PanoramaSpec(st.width, st.height, st.elevation_deg or sc.stereo.panorama_elevation_deg)
    geoms = _geometries(ds, st.geometries)
    centres = None
    if CENTRED in geoms:
        geoms[CENTRED], centres = _centred_geometry(ds, ds.frames[0], out, say)
    any_g = next(iter(geoms.values()))
    up, lo = any_g.upper_lower()
    matcher = st.matcher
    dists = ds.scene().world.sequence.parameters["distances_m"]
    if matcher is None:
        need = 1.3 * spec.f_v * any_g.baseline_mm / (min(dists) * 1000)
        matcher = MatcherSettings(num_disparities=int(max(64, 16 * math.ceil(need / 16))))
    say(f"rig {sc.name}: baseline {any_g.baseline_mm:.1f} mm, panorama {spec.width}x{spec.height}, f_v {spec.f_v:.1f} px, "
        f"{matcher.num_disparities} disparities")
    t0 = time.perf_counter()
    pipes = {name: StereoPipeline(g, spec, matcher, progress=say) for name, g in geoms.items()}
    say(f"expansions ready in {time.perf_counter() - t0:.1f} s")
    f0 = ds.frames[0]
    for cam in (up, lo):
        x0, y0, w, h = f0.view(cam).exposure().region
        for n, p in pipes.items():
            e = p.exp_upper if cam == up else p.exp_lower
            mx, my = e.map_x[e.valid], e.map_y[e.valid]
            if np.any((mx < x0) | (mx > x0 + w - 1) | (my < y0) | (my > y0 + h - 1)):
                raise InputError(f"geometry {n!r} samples camera {cam!r} outside the region the dataset rendered "
                                 f"({w}x{h} px at {x0}, {y0}: the mirror and its holder)", field="--geometry",
                                 source=str(ds.manifest_path))
    return _Run(ds, spec, matcher, geoms, pipes, up, lo, centres, {n: {} for n in pipes},
                {"synthesis": [], "depth": {n: [] for n in pipes}})


def _measure_frame(run: _Run, k: int, out: Path) -> dict[str, dict[str, Any]]:
    """Every geometry's measurement of frame ``k`` (one repeat)."""
    ds, f = run.ds, run.ds.frames[k]
    seq = ds.scene().world.sequence
    fr = seq.frames[f.index]
    tj, tgt = fr.targets[0], fr.background_targets[0]
    t1 = time.perf_counter()
    imgs = {cam: ds.image(f.view(cam)) for cam in (run.up, run.lo)}
    run.timing["synthesis"].append(time.perf_counter() - t1)
    repeats = int(seq.parameters["repeats"])
    di, r = divmod(f.index, repeats)
    D = float(seq.parameters["distances_m"][di])
    rows = {}
    for n, p in run.pipes.items():
        res = p.run(imgs[run.up], imgs[run.lo])
        run.timing["depth"][n].append(res.timing_s["total"])
        mask = target_region(run.spec, tj, ds.T_world_rig, p.exp_upper.viewpoint_rig)
        row = _measure(p, res, mask, run.spec, tj, ds.T_world_rig)
        rows[n] = {"repeat": r, "actual_mm": float(tj.distance_mm), "jitter": _jitter_of(tj, tgt), **row}
        if r == 0:
            _write_example(out / "examples" / f"{D:g}m", n, n == next(iter(run.pipes)), res, mask)
    return rows


def measure_distances(dataset, out: str | Path, settings: ExperimentSettings | None = None,
                      echo: Callable[[str], None] | None = None, progress: bool = True,
                      redo: str | None = None) -> DistanceSummary:
    """Measure the distance experiment of ``dataset`` (rendered from :func:`distance_scene`) with the geometries and
    panorama of ``settings`` into ``out`` (see the module); ``redo``: the command that redoes it (recorded)."""
    from tqdm import tqdm

    from ..dataset import Dataset, open as open_dataset

    st = settings or ExperimentSettings()
    say = echo or (lambda m: None)
    t_start = time.perf_counter()
    ds = dataset if isinstance(dataset, Dataset) else open_dataset(Path(dataset), kind="rig")
    seq = ds.scene().world.sequence
    if seq is None or seq.experiment != DISTANCE_EXPERIMENT:
        raise InputError(f"not a distance experiment's dataset (its sequence is {getattr(seq, 'experiment', None)!r})",
                         field="world.sequence.experiment", source=str(ds.scene_path))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "scene.json", ds.manifest.scene)
    run = _open_run(ds, st, out, say)
    dists, repeats = [float(x) for x in seq.parameters["distances_m"]], int(seq.parameters["repeats"])
    with tqdm(total=len(ds.frames), desc="distance experiment", unit="repeat", disable=not progress) as bar:
        for di, D in enumerate(dists):
            rows: dict[str, list] = {n: [] for n in run.pipes}
            for r in range(repeats):
                for n, row in _measure_frame(run, di * repeats + r, out).items():
                    rows[n].append(row)
                bar.update()
            for n, p in run.pipes.items():
                run.per[n][f"{D:g}"] = _distance_summary(rows[n], D, p.baseline_mm, run.spec.f_v)
            # what is finished stays on disk if a later distance fails
            write_json_atomic(out / "distance.json", _document("running", run, redo, time.perf_counter() - t_start))
            say("  " + "; ".join(f"{n}: {run.per[n][f'{D:g}'].get('measured_m', float('nan')):.3f} m "
                                 f"({run.per[n][f'{D:g}'].get('relative_error_pct', float('nan')):.2f} %; refined "
                                 f"{run.per[n][f'{D:g}']['refined'].get('relative_error_pct', float('nan')):.2f} %)"
                                 for n in run.pipes) + f" at {D:g} m")
    doc = _document("complete", run, redo, time.perf_counter() - t_start)
    write_json_atomic(out / "distance.json", doc)
    (out / "table.md").write_text(distance_table(doc))
    distance_plot(doc, out / "distance.png")
    uc, _ = target_centre_px(run.spec, _frame_target(ds, 0), ds.T_world_rig,
                             next(iter(run.pipes.values())).exp_upper.viewpoint_rig)
    examples_figure(doc, out, int(round(uc)))
    return DistanceSummary.from_dict(doc)


def _mean(v) -> float | None:
    return float(np.mean(v)) if len(v) else None


def _document(status: str, run: _Run, redo: str | None, total_s: float) -> dict[str, Any]:
    """The ``distance.json`` document (so far: ``status`` running, then complete)."""
    ds = run.ds
    sc, st = ds.scene(), ds.settings
    seq = sc.world.sequence
    p = seq.parameters
    f_v = run.spec.f_v
    rt = ds.manifest.timing_s or {}
    return {
        "schema": "mirrorlab.distance-experiment/1", "status": status, "scene": sc.name, "scene_file": "scene.json",
        "dataset": str(ds.folder),
        "settings": {"distances_m": list(p["distances_m"]), "repeats": p["repeats"], "scale": st.scale, "spp": st.spp,
                     "window_spp": seq.spp or sc.render.window_spp, "seed": p["seed"], "deform": st.deform,
                     "assembly": st.assembly, "noise": sc.sensor.noise, "jitter": dict(p["jitter"]),
                     "target": dict(p["target"]), "panorama": run.spec.to_dict(), "matcher": run.matcher.to_dict(),
                     "region_fraction": 0.6},
        "geometries": {n: {"source": g.source, "expansion": run.pipes[n].method, "distance": run.pipes[n].distance,
                           "baseline_mm": run.pipes[n].baseline_mm, "f_v_px": f_v,
                           **({"image_centre": run.centres} if n == CENTRED else {})}
                       for n, g in run.geoms.items()},
        "results": run.per, "ozawa_table2": {f"{k:g}": list(v) for k, v in OZAWA_TABLE2.items()},
        "timing_s": {"total": total_s, "render_total": rt.get("total"), "render_per_view_mean": rt.get("render_per_view_mean"),
                     "synthesis_per_frame_mean": _mean(run.timing["synthesis"]),
                     "depth_per_frame_mean": {n: _mean(v) for n, v in run.timing["depth"].items()}},
        "redo": redo, "commit": code_commit(),
    }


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


def distance_redo(out, scene, st: ExperimentSettings, dataset=None) -> str:
    """The command that redoes the experiment (rendering into ``dataset`` if it is not there): every setting
    resolved (the panorama included)."""
    from ..provenance import redo_command
    from ..scene.scene import load_scene, scenes_dir

    spec = st.spec or PanoramaSpec(st.width, st.height, st.elevation_deg or load_scene(scene).stereo.panorama_elevation_deg)
    src = scene if isinstance(scene, (str, Path)) else getattr(scene, "source", None) or scene.name
    p = Path(str(src))
    if p.suffix and p.resolve().parent == scenes_dir().resolve():
        src = p.stem
    j = st.jitter
    return redo_command("distance-experiment", (), {
        "scene": src, "distances": ",".join(f"{d:g}" for d in st.distances_m), "repeats": st.repeats,
        "geometry": ",".join(st.geometries), "scale": st.scale, "seed": st.seed, "out": out, "dataset": dataset,
        "width": spec.width, "height": spec.height, "elevation": f"{spec.elevation_deg[0]:g},{spec.elevation_deg[1]:g}",
        "target-size": f"{st.target_size_mm[0]:g}x{st.target_size_mm[1]:g}", "target-height": st.target_height_mm,
        "target-feature-mm": st.target_feature_mm, "target-azimuth": st.target_azimuth_deg,
        "jitter": f"{j.distance_mm:g},{j.azimuth_deg:g},{j.height_mm:g},{j.yaw_deg:g}",
        "deform": st.deform, "assembly": st.assembly, "noise": st.noise})
