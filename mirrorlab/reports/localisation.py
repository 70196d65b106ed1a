"""``mirrorlab report localisation``: Jud et al.'s localisation experiments (Sect. 4-5) on the compact rig, through
its calibrations and the truth, beside the paper: ``results/localisation/localisation.md`` and ``.json`` and the
figures.

The LED spiral and the laser dots are rendered once each as datasets in ``work`` (``WORK/localise/dataset``,
``WORK/laser/dataset``: :mod:`mirrorlab.experiments`) and measured through every calibration (default: the compact
rig's ``hyperbola:4``, Jud et al.'s model, and ``spline:8,64``, the best, both from ``mirrorlab report targets`` in
``runs/protocol``); the tracking runs through each calibration and through the truth, the LED dataset's as-built rig.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping, NamedTuple

from ..errors import InputError
from ..provenance import code_commit, redo_command
from ..serialize import DocumentResult, write_json_atomic

__all__ = ["localisation_report", "LocalisationReport", "LocalisationFigures", "DEFAULT_CALIBRATIONS"]

DEFAULT_CALIBRATIONS = {"hyperbola:4": "runs/protocol/jud2014-compact-train.hyperbola-4.calib.json",
                        "spline:8,64": "runs/protocol/jud2014-compact-train.spline-8_64.calib.json"}
_SLUG = {"hyperbola:4": "h4", "spline:8,64": "spline"}


def _slug(model: str) -> str:
    return _SLUG.get(model) or model.replace(":", "-").replace(",", "_")


def _rim_view_predicted(scene: str) -> dict[str, Any] | None:
    """How near the floor the rim shows it, as the design metrics predict (nominal rig, analytic occluders), against
    the laser experiment's 250 mm body."""
    from ..scene.metrics import design_metrics
    from ..scene.scene import load_scene

    mono = design_metrics(load_scene(scene)).to_dict()["cameras"]
    floor = next((v["monocular"]["floor"] for v in mono.values() if (v.get("monocular") or {}).get("floor")), None)
    body_r = 0.5 * 250.0
    return None if floor is None else {"nearest_floor_from_axis_mm": floor["nearest_mm"],
                                       "farthest_floor_from_axis_mm": floor["farthest_mm"],
                                       "nearest_from_250mm_body_mm": floor["nearest_mm"] - body_r,
                                       "farthest_from_250mm_body_mm": floor["farthest_mm"] - body_r}


class LocalisationFigures(NamedTuple):
    """Through one calibration: the LED bearing error's median and 90th percentile (rad), the tracking's position
    gain at 1-1.6 m over the raw fixes, the laser dots' largest floor error out to 300 mm (mm; None: none placed)."""

    bearing_p50_rad: float
    bearing_p90_rad: float
    tracking_gain: float
    laser_max_error_mm: float | None


@dataclass(frozen=True)
class LocalisationReport(DocumentResult):
    """The localisation report (``localisation.json`` is :meth:`to_dict`): per calibration model its headline
    figures; ``out_dir`` as the caller named it."""

    scene: str
    models: Mapping[str, LocalisationFigures]
    out_dir: str = ""
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], out_dir: str | Path = "") -> "LocalisationReport":
        models = {}
        for m, led in d["led"].items():
            b = led["summary"]["bearing_error_rad"]
            models[m] = LocalisationFigures(b["p50"], b["p90"], d["track"][m]["position_gain_in_band"],
                                            d["laser"][m]["target"]["measured_max_mm"])
        return cls(d["scene"], models, str(out_dir), dict(d))

    def summary_lines(self) -> list[str]:
        """What ``mirrorlab report localisation`` prints."""
        return [f"{m}: LED bearing p50 {f.bearing_p50_rad:.4f}, p90 {f.bearing_p90_rad:.4f} rad; tracking gain "
                f"{f.tracking_gain:.2f}x; laser max error to 300 mm {f.laser_max_error_mm} mm"
                for m, f in self.models.items()] + [f"wrote {self.out_dir}/localisation.md, localisation.json and figures"]


#: what the report keeps of each experiment's document
_LED_KEYS = ("found_by_both", "led_centroid_error_px", "summary", "calibration_placed", "jud2014")
_TRACK_KEYS = ("mean_over_runs", "position_gain_in_band", "targets", "consistency", "noise_profile", "centroid_sigma_px",
               "fixes_from")
_LASER_KEYS = ("rim_calibration", "nearest_in_view_mm", "nearest_detected_mm", "detected", "in_view", "dots", "px_error",
               "target", "bands", "assumptions")


def localisation_report(out: str | Path = "results/localisation", work: str | Path = "runs",
                        calibrations: dict[str, str] | None = None, *, scene: str = "jud2014-compact", seed: int = 0,
                        scale: float = 1.0, positions: int = 200, runs: int = 20,
                        echo: Callable[[str], None] | None = None) -> LocalisationReport:
    """The LED spiral, the tracking and the laser dots through every calibration (``MODEL -> CALIB.json``;
    default :data:`DEFAULT_CALIBRATIONS`), the tracking also through the truth; the figures copied into ``out``
    beside ``localisation.md`` / ``.json``."""
    from ..experiments import laser_experiment, led_experiment
    from ..localise.tracking import track_experiment

    say = echo or (lambda m: None)
    out_dir = out
    out, work = Path(out), Path(work)
    out.mkdir(parents=True, exist_ok=True)
    cals = dict(calibrations or DEFAULT_CALIBRATIONS)
    for model, path in cals.items():
        if not Path(path).is_file():
            raise InputError(f"no calibration {path} for {model}: `mirrorlab report targets --out results/calibration` "
                             f"renders the compact rig's protocol and calibrates it into runs/protocol (about 1.5 h)",
                             field="--calibs", source=str(path))
    led_ds, laser_ds = work / "localise" / "dataset", work / "laser" / "dataset"
    led, track, laser = {}, {}, {}
    for model, path in cals.items():
        s = _slug(model)
        say(f"{model}: LED spiral")
        led[model] = led_experiment(scene, path, work / "localise" / s, dataset=led_ds, positions=positions, seed=seed,
                                    scale=scale, echo=say).to_dict()
        say(f"{model}: tracking")
        track[model] = track_experiment(led_ds, path, work / "track" / s, seed=seed, runs=runs,
                                        localisation=work / "localise" / s / "localisation.json", echo=say).to_dict()
        say(f"{model}: laser dots")
        laser[model] = laser_experiment(scene, path, work / "laser" / s, dataset=laser_ds, seed=seed, scale=scale,
                                        echo=say).to_dict()
        for src, dst in ((work / "localise" / s / "localisation.png", f"led-{s}.png"),
                         (work / "track" / s / "track.png", f"track-{s}.png"),
                         (work / "laser" / s / "laser.png", f"laser-{s}.png")):
            shutil.copyfile(src, out / dst)
    track["truth"] = _track_truth(led_ds, work, _slug(next(iter(cals))), scene, seed=seed, runs=runs, say=say).to_dict()
    shutil.copyfile(work / "track" / "truth" / "track.png", out / "track-truth.png")
    doc = {"schema": "mirrorlab.localisation-report/1", "scene": scene, "scale": scale, "seed": seed,
           "rim_view_predicted": _rim_view_predicted(scene),
           "calibrations": cals,
           "led": {m: {k: d[k] for k in _LED_KEYS} for m, d in led.items()},
           "track": {m: {k: d[k] for k in _TRACK_KEYS} for m, d in track.items()},
           "laser": {m: {k: d[k] for k in _LASER_KEYS} for m, d in laser.items()},
           "redo": redo_command("report localisation", (), {"out": out, "work": work, "scale": scale, "seed": seed}),
           "commit": code_commit()}
    for m in doc["laser"]:
        doc["laser"][m]["rim_calibration"] = {k: v for k, v in doc["laser"][m]["rim_calibration"].items() if k != "surface"}
    write_json_atomic(out / "localisation.json", doc)
    (out / "localisation.md").write_text(_markdown(doc))
    return LocalisationReport.from_dict(doc, out_dir)


def _track_truth(led_ds: Path, work: Path, first: str, scene: str, *, seed: int, runs: int,
                 say: Callable[[str], None]):
    """The tracking through the truth (the LED dataset's rig exactly as rendered): what the filter does with white
    fixes (the detector's noise alone), with the first calibration's localisation
    (:class:`~mirrorlab.localise.tracking.TrackingResult`)."""
    from ..calibrate.calibration import Calibration
    from ..dataset import open as open_dataset
    from ..localise.tracking import track_experiment

    ds = open_dataset(led_ds)
    truth_cal = Calibration.of_rig(ds.as_built_rig(), scale=ds.scale, scene=ds.scene_name or scene).save(
        work / "track" / "truth.calib.json")
    return track_experiment(led_ds, truth_cal, work / "track" / "truth", seed=seed, runs=runs,
                            localisation=work / "localise" / first / "localisation.json", echo=say)


def _mm(s) -> str:
    return "-" if not s else "{:.2f} / {:.2f} mm".format(s["median"], s["max"])


def _band_row(label: str, summary: Mapping[str, Any]) -> str:
    """A row of the radial-error table: bias and sd (%) per distance band of ``summary``."""
    return (f"| {label} | " + " | ".join(f"{_f(b['bias_pct'], '{:.2f}')}, {_f(b['sd_pct'], '{:.2f}')}"
                                         for b in summary["radial_error_pct"]) + " |")


def _f(v, fmt="{:.4f}") -> str:
    return "-" if v is None else fmt.format(v)


def _led_md(doc: Mapping[str, Any]) -> list[str]:
    """The LED spiral's section."""
    L = ["# Localisation on the compact rig (Jud et al. Sect. 4-5), through its calibrations and the truth", "",
         f"Regenerate: `{doc['redo']}` (the calibrations from `mirrorlab report targets`; the LED and laser datasets are "
         f"kept in the work folder and reused).  Scale {doc['scale']:g}, seed {doc['seed']}"
         + (f"; code at commit {doc['commit']}" if doc.get("commit") else "") + ".", "",
         "## LED localisation on the spiral (Sect. 4, Fig. 11)", "",
         "An LED 170 mm above the floor at 200 positions on a 0.2-1.6 m spiral; each LED rendered in a 64 px window "
         "around its true image in both cameras, detected by colour and triangulated.  *Within support*: positions whose "
         "pixels in both cameras lie within the calibration corners' radii and 3 deg of their azimuths "
         "(`mirrorlab/calibrate/support.py`); the rest fall in the sectors beside the standoffs where no board corner was "
         "seen.", "",
         "| through | positions | bearing p50 | bearing p90 | bearing sd | radial at 1.4-1.6 m: bias, sd |",
         "|---|---|---|---|---|---|"]
    jud = None
    for m, d in doc["led"].items():
        jud = d["jud2014"]
        S = d["summary"]
        for label, s in ((m, S), (f"{m}, within support", S.get("within_support")), ("the truth", S["truth"])):
            if s is None or (label == "the truth" and m != next(iter(doc["led"]))):
                continue
            b, far = s["bearing_error_rad"], s["radial_error_pct"][-1]
            L.append(f"| {label} | {s['n']} | {_f(b['p50'])} rad | {_f(b['p90'])} rad | {_f(b['sd'])} rad | "
                     f"{_f(far['bias_pct'], '{:.2f}')} %, {_f(far['sd_pct'], '{:.2f}')} % |")
    L.append(f"| Jud et al. (paper) | | {jud['p50_rad']} rad | {jud['p90_rad']} rad | {jud['sd_rad']:.4f} rad (0.9 deg) | |")
    L += ["", "Targets (issue 17) through the best calibration: bearing p50 < 0.005 rad, p90 < 0.01 rad; radial error "
          "<= 1 % at 1.6 m.", ""]
    L += ["Radial error per distance band (bias and sd, %):", "", "| through | " +
          " | ".join(f"{b['band_mm'][0] / 1000:g}-{b['band_mm'][1] / 1000:g} m" for b in
                     next(iter(doc["led"].values()))["summary"]["radial_error_pct"]) + " |",
          "|---|" + "---|" * len(next(iter(doc["led"].values()))["summary"]["radial_error_pct"])]
    for m, d in doc["led"].items():
        for label, s in ((m, d["summary"]), (f"{m}, within support", d["summary"].get("within_support"))):
            if s:
                L.append(_band_row(label, s))
    L.append(_band_row("the truth", next(iter(doc["led"].values()))["summary"]["truth"]))
    L += ["", "LED centroid against its ground-truth pixel: " + ", ".join(
        f"mean {d['led_centroid_error_px']['mean']:.3f} px, p90 {d['led_centroid_error_px']['p90']:.3f} px"
        for d in list(doc["led"].values())[:1]) + ".", ""]
    for m in doc["led"]:
        L.append(f"![LED localisation through {m}](led-{_slug(m)}.png)")
    return L


def _track_md(doc: Mapping[str, Any]) -> list[str]:
    """The tracking's section."""
    L: list[str] = []
    L += ["", "## Tracking with odometry (Sect. 5, Figs. 12-13)", "",
          "A satellite at 0.1 m/s on a loop 1.2-1.5 m around the camera robot; odometry at 40 Hz (2 % of the distance, "
          "1 deg per metre), fixes at 5 Hz from the predicted-noise pipeline (the LED projected exactly through the "
          "as-built rig, the analytic occluders, the rendered experiment's centroid noise, triangulation through the "
          "calibration; a fix outside the calibration's support is not used); an EKF told the fixes' noise measured by "
          "Monte Carlo through the same pipeline, gating fixes at chi-square 99.9 %.  Means over the runs.", "",
          "| fixes through | heading RMSE | position RMSE at 1-1.6 m: filtered / raw | gain | average NEES (3) | inside 95 % bounds | rejected fixes |",
          "|---|---|---|---|---|---|---|"]
    for m, d in doc["track"].items():
        a, c = d["mean_over_runs"], d["consistency"]
        L.append(f"| {m} | {a['heading_rmse_deg']:.2f} deg | {a['position_rmse_band_mm']:.1f} / {a['raw_fix_rmse_band_mm']:.1f} mm | "
                 f"{d['position_gain_in_band']:.2f}x | {c['anees_mean']:.1f} | {100 * c['fraction_inside']:.0f} % | "
                 f"{a['rejected_fixes']:.1f} |")
    L += ["", "Targets: heading RMSE <= 5 deg after the first 2 s of motion; filtered position RMSE at least 2x below "
          "the raw fixes' at 1-1.6 m.  The paper gives these as plots (Figs. 12-13), not numbers.", ""]
    for m in doc["track"]:
        L.append(f"![tracking through {m}](track-{_slug(m) if m != 'truth' else 'truth'}.png)")
    return L


def _laser_md(doc: Mapping[str, Any]) -> list[str]:
    """The laser dots' section."""
    L: list[str] = []
    L += ["", "## Laser dots in the monocular view (Sect. 5, Fig. 14)", "",
          "Green and red dots on the floor 0-300 mm from Jud et al.'s 250 mm sphere (its acrylic taken as clear), seen by "
          "the bottom camera through the top mirror's inner rim, detected by colour and placed on the floor through the "
          "rim calibrated from a floor target of dots (the calibration's camera and poses, a cubic profile plus a spline "
          "grid for the print's asymmetry, the offset of its axis) and through the truth.", ""]
    pr = doc.get("rim_view_predicted")
    if pr:
        L += [f"The design metrics (`mirrorlab design metrics {doc['scene']}`) predict the rim's floor view from "
              f"{pr['nearest_floor_from_axis_mm']:.0f} to {pr['farthest_floor_from_axis_mm']:.0f} mm off the axis: "
              f"{pr['nearest_from_250mm_body_mm']:.0f} to {pr['farthest_from_250mm_body_mm']:.0f} mm from the 250 mm "
              f"sphere (the nominal rig; the renders are of the as-built one).", ""]
    L += ["| through | rim fit (target dots, floor rms) | detected / in view | nearest in view | nearest detected | "
          "floor error out to 300 mm: median, p95, max | target <= 3 mm |", "|---|---|---|---|---|---|---|"]
    for m, d in doc["laser"].items():
        rim = d["rim_calibration"]
        fit = rim.get("failed") or f"{rim['dots']} dots, {rim['rms_mm']:.2f} mm"
        t = d["target"]
        L.append(f"| {m} | {fit} | {d['detected']} / {d['in_view']} | {_f(d['nearest_in_view_mm'], '{:g}')} mm | "
                 f"{_f(d['nearest_detected_mm'], '{:g}')} mm | {_f(t['measured_median_mm'], '{:.2f}')}, "
                 f"{_f(t['measured_p95_mm'], '{:.2f}')}, {_f(t['measured_max_mm'], '{:.2f}')} mm "
                 f"({t['placed']} of {t['detected']} detected dots placed) | {'met' if t['met'] else 'not met'} |")
    m0, d0 = next(iter(doc["laser"].items()))
    L += ["", f"Per band of distance from the body (through {m0}; the dots in the rim view of those placed on the floor, "
          "the detection rate of those in view, the floor error median / max through the calibration and through the "
          "truth):", "",
          "| band | in view / dots | detected | through the calibration | through the truth |", "|---|---|---|---|---|"]
    for b in d0["bands"]:
        fc, ft = b["floor_error_mm"]["calibration"], b["floor_error_mm"]["truth"]
        L.append(f"| {b['band_mm'][0]:g}-{b['band_mm'][1]:g} mm | {b['in_view']} / {b['dots']} | "
                 f"{_f(b['detection_rate_in_view'], '{:.0%}')} | "
                 f"{_mm(fc)} | {_mm(ft)} |")
    L += ["", "Jud et al.: the bottom camera detects the dot as close as 5 cm to the robot body.", ""]
    for m in doc["laser"]:
        L.append(f"![laser dots through {m}](laser-{_slug(m)}.png)")
    return L


def _markdown(doc: Mapping[str, Any]) -> str:
    """``localisation.md`` from its JSON document."""
    return "\n".join(_led_md(doc) + _track_md(doc) + _laser_md(doc) + [""])
