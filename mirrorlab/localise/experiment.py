"""Jud et al.'s LED localisation experiment (Sect. 4, Fig. 11) as a rendered dataset, through a calibration and the truth.

The plan (:func:`led_spiral_scene`): a satellite's LED at ``N`` positions along a spiral around the camera robot
(0.2-1.6 m; the LED 170 mm above the floor: on top of the paper's 160 mm sphere, an assumption; the sphere itself is
not modelled, so nothing of the satellite but its LED is in the images), in batches of positions at least
``min_separation_deg`` apart in azimuth: one frame of the scene's ``[world.sequence]`` per batch, each LED seen by
each camera as a 64 x 64 px window around its true image at the scene's window spp, through the sensor model
(``mirrorlab render dataset`` renders it: :mod:`mirrorlab.render.sequence`).

The measurement (:func:`localise_leds`): the dataset read with :func:`mirrorlab.dataset.open`, each window searched
by :func:`mirrorlab.detect.leds.detect_led` (:func:`~.observe.detect_leds`: the detections are kept in the dataset);
an LED found by both cameras is triangulated through the calibration and through the truth (the as-built rig exactly
as rendered, :meth:`~mirrorlab.dataset.Dataset.as_built_rig`); a position seen by only one camera, or not found, is a
row with the reason.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..serialize import DocumentResult, write_json_atomic
from .leds import bearing_and_radial_error, spiral_positions, triangulate
from .observe import azimuth_batches, detect_leds, led_frames, open_measurement

__all__ = ["led_spiral_scene", "localise_leds", "LocalisationResult", "LOCALISATION_SCHEMA", "JUD_BEARING",
           "LED_EXPERIMENT"]

LOCALISATION_SCHEMA = "mirrorlab.localisation/1"
#: the sequence's name in a dataset's scene
LED_EXPERIMENT = "led-spiral"
#: Jud et al. Sect. 4: 50 % of the bearing errors within 0.02 rad, 90 % within 0.04 rad, sd 0.9 deg
JUD_BEARING = {"p50_rad": 0.02, "p90_rad": 0.04, "sd_rad": math.radians(0.9)}
DISTANCE_BANDS_MM = ((200.0, 500.0), (500.0, 800.0), (800.0, 1100.0), (1100.0, 1400.0), (1400.0, 1600.0))
LED_COLOUR = (1.0, 0.05, 0.05)


def _name(k: int) -> str:
    return f"emitter-{k}"


def led_spiral_scene(scene, *, positions: int = 200, seed: int = 0, min_separation_deg: float = 30.0):
    """``scene`` (a :class:`~mirrorlab.scene.scene.Scene`, a name or a file) with the LED spiral as its sequence: no
    board, one frame per batch of positions (see the module)."""
    from ..errors import InputError
    from ..scene.scene import load_scene
    from ..scene.world import Sequence

    if positions < 2:
        raise InputError(f"a spiral needs at least 2 positions, got {positions}", field="--positions")
    sc = load_scene(scene)
    centre = sc.rig.T_world_rig[:3, 3]
    X = spiral_positions(positions, centre_xy_mm=(centre[0], centre[1]))
    batches = azimuth_batches(X, centre, min_separation_deg)
    seq = Sequence(led_frames(X, [LED_COLOUR] * positions, [_name(k) for k in range(positions)], batches, seed),
                   views="led-windows", window_px=64, region="stereo", experiment=LED_EXPERIMENT,
                   parameters={"positions": positions, "seed": seed, "min_separation_deg": min_separation_deg,
                               "led_colour": list(LED_COLOUR), "led_height_mm": 170.0})
    return dataclasses.replace(sc, world=dataclasses.replace(sc.world, boards=False, leds=(), sequence=seq))


@dataclass(frozen=True)
class LocalisationResult(DocumentResult):
    """The LED experiment (``localisation.json`` is :meth:`to_dict`)."""

    scene: str
    calibration_model: str
    found_by_both: int
    summary: Mapping[str, Any] = field(repr=False, default_factory=dict)
    document: Mapping[str, Any] = field(repr=False, default_factory=dict)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "LocalisationResult":
        return cls(str(d["scene"]), str(d.get("calibration_model") or ""), int(d["found_by_both"]), dict(d["summary"]),
                   dict(d))

    def summary_lines(self) -> list[str]:
        """What the command line prints: the bearing and far radial errors through the calibration, within its
        support and through the truth, beside Jud et al.'s."""
        S, jud = self.summary, self.document["jud2014"]
        out = []
        for name, s in (("calibration", S), ("within its support", S["within_support"]), ("truth", S["truth"])):
            if s is None:
                continue
            if s["n"] <= 1:
                out.append(f"{name}: fewer than 2 positions found by both cameras")
                continue
            b, far = s["bearing_error_rad"], s["radial_error_pct"][-1]
            out.append(f"{name}: {s['n']} positions; bearing error p50 {b['p50']:.4f} rad, p90 {b['p90']:.4f} rad, "
                       f"sd {b['sd']:.4f} rad (Jud et al.: 0.02, 0.04, {jud['sd_rad']:.4f}); radial at "
                       f"{far['band_mm'][0] / 1000:g}-{far['band_mm'][1] / 1000:g} m: bias {far['bias_pct']} %, "
                       f"sd {far['sd_pct']} %")
        return out + [S["support"]]


def localise_leds(dataset, calibration, out: str | Path, echo: Callable[[str], None] | None = None) -> LocalisationResult:
    """Measure the LED spiral of ``dataset`` (a folder rendered from :func:`led_spiral_scene`, or its
    :class:`~mirrorlab.dataset.Dataset`) through ``calibration`` (a CALIB.json or a
    :class:`~mirrorlab.calibrate.calibration.Calibration`) and the truth, into ``out`` (``localisation.json``,
    ``localisation.png``)."""
    from ..calibrate.support import DEFAULT_MAX_GAP_DEG

    say = echo or (lambda m: None)
    t0 = time.perf_counter()
    m = open_measurement(dataset, calibration)
    ds, cal, model_cal = m.dataset, m.calibration, m.model
    seq = ds.scene().world.sequence
    pars = dict(seq.parameters) if seq is not None else {}
    positions = int(pars.get("positions", 0))
    if seq is None or seq.experiment != LED_EXPERIMENT:
        from ..errors import InputError

        raise InputError(f"not an LED spiral's dataset (its sequence is {getattr(seq, 'experiment', None)!r})",
                         field="world.sequence.experiment", source=str(ds.scene_path))
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    obs = detect_leds(ds, [_name(k) for k in range(positions)], echo=say)
    X, px, cams = obs.X_world, obs.px, list(obs.cameras)
    centre = m.T_world_rig[:3, 3]
    both = np.all(np.isfinite(px[cams[0]]), 1) & np.all(np.isfinite(px[cams[1]]), 1)
    results: dict[str, Any] = {}
    for name, model in (("calibration", model_cal), ("truth", m.truth)):
        Xm = np.full((positions, 3), np.nan)
        if both.any():
            Xm[both], _ = triangulate(model, {c: px[c][both] for c in cams}, cameras=tuple(cams))
        eb, er = bearing_and_radial_error(X, Xm, m.T_world_rig)
        results[name] = (Xm, eb, er)
    rho = np.hypot(X[:, 0] - centre[0], X[:, 1] - centre[1])
    rows = _rows(obs, results, both, rho)
    # the calibration's support: pixels within its corners' radii and azimuths (calibrate/support.py); a position
    # outside it in either camera is measured through an extrapolated part of the model
    sup = np.ones(positions, bool)
    sup_known = True
    for c in cams:
        ok = cal.support(c, px[c])
        if ok is None:
            sup_known = False
        else:
            sup &= ok
    for k, row in enumerate(rows):
        row["within_calibration_support"] = (bool(sup[k]) if sup_known and both[k] else None)
    _, eb_c, er_c = results["calibration"]
    summary = {**_summary(eb_c[both], er_c[both], rho[both]),
               "truth": _summary(results["truth"][1][both], results["truth"][2][both], rho[both]),
               "within_support": (_summary(eb_c[both & sup], er_c[both & sup], rho[both & sup]) if sup_known else None),
               "support": (f"{int((both & sup).sum())} of {int(both.sum())} positions seen through pixels within the "
                           f"calibration corners' radii and {DEFAULT_MAX_GAP_DEG:g} deg of their azimuths in both cameras"
                           if sup_known else "the calibration keeps no corners: its support is unknown")}
    pe = np.array([r["px_error"][c] for r in rows for c in cams if r["px_error"][c] is not None])
    doc_out = {"schema": LOCALISATION_SCHEMA, "scene": ds.scene_name, "calibration": cal.where,
               "calibration_model": cal.model, "dataset": str(ds.folder),
               "scale": ds.scale, "seed": pars.get("seed"), "positions": positions, "found_by_both": int(both.sum()),
               "calibration_placed": m.placed,
               "led_centroid_error_px": {"mean": float(pe.mean()) if pe.size else None,
                                         "p90": float(np.percentile(pe, 90)) if pe.size else None},
               "summary": summary, "jud2014": JUD_BEARING, "rows": rows,
               "rendered": "64 x 64 px windows around each LED's true image, at the scene's window spp, through the sensor model",
               "assumptions": {"led_height_mm": 170.0, "satellite": "the LED alone (Jud's 160 mm sphere not modelled)",
                               "spiral": "Archimedean, 3 turns, 0.2 to 1.6 m from the rig axis"},
               "seconds": time.perf_counter() - t0}
    write_json_atomic(out / "localisation.json", doc_out)
    _plot(out / "localisation.png", X, results, both, rho, ds.scene_name or "")
    return LocalisationResult.from_dict(doc_out)


def _rows(obs, results: Mapping[str, Any], both: np.ndarray, rho: np.ndarray) -> list[dict[str, Any]]:
    """One row of ``localisation.json`` per position: true and measured, pixels and their errors, reasons."""
    px, tpx, cams = obs.px, obs.truth_px, obs.cameras
    rows = []
    for k in range(len(obs.names)):
        row: dict[str, Any] = {"index": k, "true_mm": obs.X_world[k].tolist(), "range_mm": float(rho[k]),
                               "px": {c: (None if not np.all(np.isfinite(px[c][k])) else px[c][k].tolist()) for c in cams},
                               "px_error": {c: (None if not (np.all(np.isfinite(px[c][k])) and np.all(np.isfinite(tpx[c][k])))
                                                else float(np.hypot(*(px[c][k] - tpx[c][k])))) for c in cams},
                               "reasons": list(obs.reasons.get(k, ())) or None}
        for name, (Xm, eb, er) in results.items():
            row[name] = None if not both[k] else {"measured_mm": Xm[k].tolist(), "bearing_error_rad": float(eb[k]),
                                                  "radial_error_pct": float(er[k])}
        rows.append(row)
    return rows


def _summary(eb: np.ndarray, er: np.ndarray, rho: np.ndarray) -> dict[str, Any]:
    a = np.abs(eb)
    bands = []
    for lo, hi in DISTANCE_BANDS_MM:
        m = (rho >= lo) & (rho <= hi)
        bands.append({"band_mm": [lo, hi], "n": int(m.sum()),
                      "bias_pct": float(np.mean(er[m])) if m.any() else None,
                      "sd_pct": float(np.std(er[m])) if m.sum() > 1 else None,
                      "rms_pct": float(np.sqrt(np.mean(er[m] ** 2))) if m.any() else None})
    return {"n": int(len(eb)),
            "bearing_error_rad": {"p50": float(np.percentile(a, 50)) if a.size else None,
                                  "p90": float(np.percentile(a, 90)) if a.size else None,
                                  "sd": float(np.std(eb)) if eb.size > 1 else None},
            "radial_error_pct": bands}


def _plot(path: Path, X, results, both, rho, name: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 3, figsize=(15, 4.6))
    axs[0].plot(X[:, 0], X[:, 1], "k.", ms=3, label="true")
    for (n, (Xm, eb, er)), col in zip(results.items(), ("C3", "C0")):
        axs[0].plot(Xm[both, 0], Xm[both, 1], ".", ms=3, color=col, label=f"measured ({n})")
        axs[1].plot(rho[both] / 1000, rho[both] * (1 + er[both] / 100) / 1000, ".", ms=3, color=col, label=n)
    axs[0].set(aspect="equal", xlabel="x (mm)", ylabel="y (mm)", title="trajectory")
    axs[0].legend(fontsize=8)
    axs[1].plot([0, 1.7], [0, 1.7], "k-", lw=0.8)
    axs[1].set(xlabel="true distance (m)", ylabel="measured distance (m)", title="radial distance")
    axs[1].legend(fontsize=8)
    data, labels = [], []
    for lo, hi in DISTANCE_BANDS_MM:
        m = both & (rho >= lo) & (rho <= hi)
        for n, (_, eb, _) in results.items():
            data.append(np.abs(eb[m]))
            labels.append(f"{n[:5]}\n{lo / 1000:.1f}-{hi / 1000:.1f}")
    axs[2].boxplot(data, showfliers=False)
    axs[2].set_xticks(range(1, len(labels) + 1), labels, fontsize=6)
    axs[2].axhline(0.02, color="k", ls=":", lw=0.8)
    axs[2].set(ylabel="|bearing error| (rad)", title="bearing error (Jud: 50 % < 0.02 rad, dotted)")
    fig.suptitle(f"{name}: LED localisation")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
