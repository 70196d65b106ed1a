"""Jud et al.'s tracking experiment (Sect. 5, Figs. 12-13): a satellite driving waypoints, wheel odometry at 40 Hz,
the camera robot's position fixes at 5 Hz through a calibration, an EKF; ``mirrorlab track``.

The fixes come from the predicted-noise pipeline (:class:`~mirrorlab.localise.fixes.PixelFixes`): the satellite's
LED projected through the as-built rig (the exact reflection solve, the analytic occluders), Gaussian centroid noise
of the detector's size, triangulation through CALIB.json.  Not rendered: at 5 Hz over a loop of minutes that would be
thousands of renders, and the rendered experiment (``localise-experiment``) measures the same detector and
calibration; its ``localisation.json`` can set the centroid noise (``--localisation``).  The filter is told the fixes'
covariance measured by Monte Carlo through the same pipeline (:meth:`PixelFixes.noise_profile`).  ``runs`` repeats
the trajectory with fresh noise for the consistency check (the average NEES against its chi-square bounds).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError
from ..serialize import DocumentResult, write_json_atomic
from .ekf import OdometryNoise, wrap_angle
from .fixes import PixelFixes
from .track import DEFAULT_WAYPOINTS_MM, TrackSettings, consistency, simulate_tracking

__all__ = ["track_experiment", "TrackingResult", "TRACK_SCHEMA", "TRACK_TARGETS", "DEFAULT_CENTROID_SIGMA_PX"]

TRACK_SCHEMA = "mirrorlab.track/1"
#: the issue's targets: heading RMSE after the first 2 s of motion, filtered against raw position RMSE at 1-1.6 m
TRACK_TARGETS = {"heading_rmse_deg_max": 5.0, "position_gain_min": 2.0, "band_mm": [1000.0, 1600.0]}
#: per axis, at full resolution: the rendered LED experiment's centroid error (rms 0.16 px in all, so about 0.11 per
#: axis, through the compact rig at scale 1); scaled with the resolution
DEFAULT_CENTROID_SIGMA_PX = 0.11
#: the innovation gate: chi-square with 2 degrees of freedom at 99.9 % (a fix that far off is rejected)
GATE_NIS = 13.82


def _centroid_sigma(localisation: str | Path | None, scale: float) -> tuple[float, str]:
    if localisation is None:
        return DEFAULT_CENTROID_SIGMA_PX * scale, f"default {DEFAULT_CENTROID_SIGMA_PX} px per axis at scale 1, times {scale:g}"
    try:
        d = json.loads(Path(localisation).read_text())
        e = np.array([v for r in d["rows"] for v in (r.get("px_error") or {}).values() if v is not None], float)
        lscale = float(d["scale"])
    except (OSError, ValueError, KeyError, TypeError) as ex:
        raise InputError(f"not a localisation.json ({ex})", field="rows", source=str(localisation)) from ex
    if not abs(lscale - scale) < 1e-9:
        raise InputError(f"measured at scale {lscale:g}, the tracking is asked for --scale {scale:g}", field="scale",
                         source=str(localisation))
    if len(e) < 5:
        raise InputError(f"only {len(e)} LED centroid errors", field="rows", source=str(localisation))
    return float(np.sqrt(np.mean(e ** 2) / 2.0)), f"from {localisation}: rms {np.sqrt(np.mean(e ** 2)):.3f} px over {len(e)} centroids, per axis / sqrt 2"


def track_experiment(dataset, calibration, out: str | Path, *, seed: int = 0, runs: int = 20,
                     localisation: str | Path | None = None, speed_mm_s: float = 100.0,
                     odometry: OdometryNoise | None = None, echo: Callable[[str], None] | None = None) -> "TrackingResult":
    """Run the tracking into ``out`` (``track.json``, ``track.png``).  ``dataset``: a rendered dataset of the rig (the
    LED spiral's, say) whose truth the fixes are projected through; ``calibration``: a CALIB.json or a
    :class:`~mirrorlab.calibrate.calibration.Calibration` of it at its scale; the satellite drives
    :data:`~.track.DEFAULT_WAYPOINTS_MM` about the rig axis at ``speed_mm_s`` with ``odometry`` noise (default
    :class:`~.ekf.OdometryNoise`)."""
    from .observe import open_measurement

    say = echo or (lambda m: None)
    t0 = time.perf_counter()
    if runs < 2:
        raise InputError("the consistency check needs at least 2 runs", field="--runs")
    if not speed_mm_s > 0:
        raise InputError(f"must be > 0, got {speed_mm_s:g}", field="--speed-mm-s")
    m = open_measurement(dataset, calibration)
    sigma_px, sigma_from = _centroid_sigma(localisation, m.dataset.scale)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    model_cal, doc, placed = m.model, m.calibration, m.placed
    fixes = PixelFixes(m.dataset.real_rig(), model_cal, sigma_px, calibration_doc=doc)
    o = fixes.origin_mm
    st = TrackSettings(waypoints_mm=tuple((o[0] + x, o[1] + y) for x, y in DEFAULT_WAYPOINTS_MM), gate_nis=GATE_NIS,
                       speed_mm_s=float(speed_mm_s), odometry=odometry or OdometryNoise())
    prof = fixes.noise_profile(seed=seed)
    say(f"fixes through {doc.where}: bearing sigma {prof.sigma_bearing_rad:.4f} rad, radial sigma "
        f"{prof.sigma_radial_mm(1000):.1f} mm at 1 m, {prof.sigma_radial_mm(1600):.1f} mm at 1.6 m "
        f"(centroid noise {sigma_px:.3f} px per axis)")
    fix = fixes.fix_model()
    results = []
    for i in range(runs):
        results.append(simulate_tracking(fix, st, seed=seed * 1000 + i, origin_mm=o))
        if i == 0 or (i + 1) % 5 == 0:
            say(f"run {i + 1}/{runs}: {len(results[-1].t)} fixes")
    summaries = [r.summary(tuple(TRACK_TARGETS["band_mm"])) for r in results]
    con = consistency(results)
    first = results[0]
    agg = {k: float(np.mean([s[k] for s in summaries])) for k in
           ("rejected_fixes", "restarts", "heading_rmse_deg", "position_rmse_mm", "raw_fix_rmse_mm", "position_rmse_band_mm", "raw_fix_rmse_band_mm")}
    gain = agg["raw_fix_rmse_band_mm"] / agg["position_rmse_band_mm"]
    targets = {"heading_rmse_deg": {"measured": agg["heading_rmse_deg"], "target_max": TRACK_TARGETS["heading_rmse_deg_max"],
                                    "met": agg["heading_rmse_deg"] <= TRACK_TARGETS["heading_rmse_deg_max"]},
               "position_gain_in_band": {"measured": gain, "target_min": TRACK_TARGETS["position_gain_min"],
                                         "met": gain >= TRACK_TARGETS["position_gain_min"]}}
    scale, sc = m.dataset.scale, m.dataset.scene()
    d = {"schema": TRACK_SCHEMA, "scene": sc.name, "calibration": doc.where, "calibration_model": doc.model,
         "dataset": str(m.dataset.folder), "calibration_placed": placed, "scale": scale, "seed": seed, "runs": runs,
         "fixes_from": "predicted-noise pipeline: exact projection through the as-built rig, analytic occluders, "
                       "Gaussian centroid noise, triangulation through the calibration (not rendered)",
         "centroid_sigma_px": sigma_px, "centroid_sigma_from": sigma_from, "noise_profile": prof.to_dict(),
         "settings": {"waypoints_mm": [list(w) for w in st.waypoints_mm], "speed_mm_s": st.speed_mm_s,
                      "odometry_hz": st.odometry_hz, "fix_hz": st.fix_hz, "odometry": dataclasses.asdict(st.odometry),
                      "filter_odometry": dataclasses.asdict(st.filter_odometry or st.odometry), "init_s": st.init_s,
                      "gate_nis": st.gate_nis},
         "mean_over_runs": agg, "position_gain_in_band": gain, "targets": targets, "consistency": con,
         "runs_summary": summaries,
         "first_run": {"t_s": first.t.tolist(), "truth": first.truth.tolist(), "estimate": first.estimate.tolist(),
                       "fixes": first.fixes.tolist(), "nees": first.nees.tolist(), "range_mm": first.range_mm.tolist(),
                       "start_s": first.start_s},
         "seconds": time.perf_counter() - t0}
    write_json_atomic(out / "track.json", d)
    _plot(out / "track.png", results, con, sc.name)
    return TrackingResult.from_dict(d)


@dataclass(frozen=True)
class TrackingResult(DocumentResult):
    """The tracking experiment (``track.json`` is :meth:`to_dict`)."""

    scene: str
    heading_rmse_deg: float
    position_gain_in_band: float
    targets_met: bool
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrackingResult":
        t = d["targets"]
        return cls(str(d["scene"]), float(d["mean_over_runs"]["heading_rmse_deg"]), float(d["position_gain_in_band"]),
                   bool(t["heading_rmse_deg"]["met"] and t["position_gain_in_band"]["met"]), dict(d))

    def summary_lines(self) -> list[str]:
        d = self.document
        a, t, c = d["mean_over_runs"], d["targets"], d["consistency"]
        return [f"heading RMSE {a['heading_rmse_deg']:.2f} deg (target <= 5: "
                f"{'met' if t['heading_rmse_deg']['met'] else 'NOT met'}); at 1-1.6 m position RMSE filtered "
                f"{a['position_rmse_band_mm']:.1f} mm, raw {a['raw_fix_rmse_band_mm']:.1f} mm, "
                f"{d['position_gain_in_band']:.2f}x (target >= 2: {'met' if t['position_gain_in_band']['met'] else 'NOT met'})",
                f"consistency over {c['runs']} runs: average NEES {c['anees_mean']:.2f} (3 if consistent), "
                f"{100 * c['fraction_inside']:.0f} % of fixes inside the 95 % bounds"]


def _plot(path: Path, results, con, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    r = results[0]
    fig, axs = plt.subplots(2, 2, figsize=(12, 9))
    a = axs[0, 0]
    a.plot(r.fixes[:, 0], r.fixes[:, 1], ".", ms=2, color="C0", alpha=0.5, label="raw fixes")
    a.plot(r.truth[:, 0], r.truth[:, 1], "k-", lw=0.8, label="truth")
    a.plot(r.estimate[:, 0], r.estimate[:, 1], "-", color="C3", lw=1, label="filtered")
    k = slice(None, None, 10)                                   # an arrow every 2 s at 5 Hz
    a.quiver(r.estimate[k, 0], r.estimate[k, 1], 120 * np.cos(r.estimate[k, 2]), 120 * np.sin(r.estimate[k, 2]),
             color="C3", angles="xy", scale_units="xy", scale=1.0, width=0.004)        # 120 mm arrows
    a.plot([0], [0], "k+")
    a.set(aspect="equal", xlabel="x (mm)", ylabel="y (mm)", title="trajectory, estimated heading (Jud Fig. 12)")
    a.legend(fontsize=8)
    a = axs[0, 1]
    a.plot(r.t, r.fixes[:, 0], ".", ms=2, color="C0", label="raw fix")
    a.plot(r.t, r.estimate[:, 0], "-", color="C3", lw=1, label="filtered")
    a.plot(r.t, r.truth[:, 0], "k-", lw=0.6, label="truth")
    a.set(xlabel="t (s)", ylabel="x (mm)", title="raw against filtered x (Jud Fig. 13)")
    a.legend(fontsize=8)
    n = min(len(x.t) for x in results)
    t = r.t[:n]
    ep = np.sqrt(np.mean([np.sum((x.estimate[:n, :2] - x.truth[:n, :2]) ** 2, 1) for x in results], 0))
    er = np.sqrt(np.mean([np.sum((x.fixes[:n] - x.truth[:n, :2]) ** 2, 1) for x in results], 0))
    eh = np.sqrt(np.mean([np.degrees(wrap_angle(x.estimate[:n, 2] - x.truth[:n, 2])) ** 2 for x in results], 0))
    a = axs[1, 0]
    a.plot(t, er, color="C0", lw=0.8, label="raw fixes, position (mm)")
    a.plot(t, ep, color="C3", lw=0.8, label="filtered, position (mm)")
    a.plot(t, eh, color="C2", lw=0.8, label="filtered, heading (deg)")
    a.set(xlabel="t (s)", ylabel="RMSE over runs", title=f"RMSE against the truth ({len(results)} runs)", yscale="log")
    a.legend(fontsize=8)
    a = axs[1, 1]
    A = np.mean([x.nees[:n] for x in results], axis=0)
    a.plot(t, A, lw=0.7, color="C4", label="average NEES")
    lo, hi = con["bounds_95"]
    a.axhline(lo, color="k", ls=":", lw=0.8)
    a.axhline(hi, color="k", ls=":", lw=0.8, label="95 % bounds")
    a.axhline(3.0, color="k", lw=0.5)
    a.set(xlabel="t (s)", ylabel="NEES (3 dof)", yscale="log",
          title=f"consistency: {100 * con['fraction_inside']:.0f} % of the fixes inside the bounds")
    a.legend(fontsize=8)
    fig.suptitle(f"{name}: tracking with odometry and position fixes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def odometry_from_options(distance_pct: float, heading_deg_per_m: float) -> OdometryNoise:
    """The odometry noise of the CLI's options (percent of the distance, degrees per metre)."""
    if distance_pct < 0 or heading_deg_per_m < 0:
        raise InputError("odometry noise must be >= 0", field="--odometry-distance-pct")
    return OdometryNoise(distance_pct / 100.0, heading_deg_per_m)

