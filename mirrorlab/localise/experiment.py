"""Jud et al.'s LED localisation experiment (Sect. 4, Fig. 11) on renders, through a calibration and the truth.

A satellite's LED is placed at ``N`` positions along a spiral around the camera robot (0.2-1.6 m; the LED 170 mm
above the floor: on top of the paper's 160 mm sphere, an assumption; the sphere itself is not modelled, so
nothing of the satellite but its LED is in the images).  What is rendered: the LEDs go into the scene in batches
of positions at least ``min_separation_deg`` apart in azimuth (one scene load per batch), and for each LED and
camera only a window of 64 x 64 px around its true image (at the scene's window spp, through the sensor model):
the detector searches that window, and the rest of the frame holds nothing for it.  Each window is searched by
:func:`mirrorlab.localise.leds.detect_led`; an LED found by both cameras is triangulated through the calibration
and through the truth (the as-built rig exactly as rendered); a position seen by only one camera, or not found,
is a row with the reason.
"""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from ..serialize import write_json_atomic
from .leds import bearing_and_radial_error, detect_led, spiral_positions, triangulate

__all__ = ["localise_experiment", "open_experiment", "ExperimentSetup",
           "LOCALISATION_SCHEMA", "JUD_BEARING"]

LOCALISATION_SCHEMA = "mirrorlab.localisation/1"
#: Jud et al. Sect. 4: 50 % of the bearing errors within 0.02 rad, 90 % within 0.04 rad, sd 0.9 deg
JUD_BEARING = {"p50_rad": 0.02, "p90_rad": 0.04, "sd_rad": math.radians(0.9)}
DISTANCE_BANDS_MM = ((200.0, 500.0), (500.0, 800.0), (800.0, 1100.0), (1100.0, 1400.0), (1400.0, 1600.0))
LED_COLOUR = (1.0, 0.05, 0.05)


def _batches(X: np.ndarray, centre: np.ndarray, min_sep_deg: float) -> list[list[int]]:
    """Positions in groups whose azimuths (about ``centre``) are at least ``min_sep_deg`` apart."""
    az = np.degrees(np.arctan2(X[:, 1] - centre[1], X[:, 0] - centre[0]))
    left = list(range(len(X)))
    out = []
    while left:
        b: list[int] = []
        for i in list(left):
            if all(abs((az[i] - az[j] + 180) % 360 - 180) >= min_sep_deg for j in b):
                b.append(i)
                left.remove(i)
        out.append(b)
    return out


class ExperimentSetup(NamedTuple):
    """What every localisation experiment starts from (:func:`open_experiment`)."""

    scene: Any              # the Scene
    base: Any               # its as-built rig (RealRig) at the experiment's scale
    model: Any              # the calibration's RigModel, placed in that rig's world
    doc: Any                # the Calibration
    placed: str             # how the calibration was placed
    out: Path               # the output folder (made)


def open_experiment(scene, calib: str | Path, out: str | Path, scale: float) -> ExperimentSetup:
    """The scene, its as-built rig at ``scale``, the calibration (refused when made at another scale:
    :func:`load_calibration_at_scale`) placed in that rig's world (:func:`place_calibration`), and ``out``, made."""
    from ..scene.realise import realise
    from ..scene.scene import load_scene

    from ..calibrate.calibration import Calibration

    sc = load_scene(scene)
    cal = Calibration.load(calib).require_scale(scale)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    base = realise(sc, scale=scale)
    model_cal, placed = cal.placed(base.model(nominal=True))
    return ExperimentSetup(sc, base, model_cal, cal, placed, out)


def detect_led_windows(sc, X: np.ndarray, colours, batches: list[list[int]], scale: float, seed: int, out: Path,
                       region: str, cameras, key_doc: dict, say, radius_mm: float | None = None,
                       intensity: float | None = None, window_px: int = 64, smooth_px: float = 0.0,
                       spp: int | None = None) -> tuple[dict, dict, dict]:
    """Emitters at ``X`` ``(N, 3)`` (world, mm; ``colours[k]`` RGB) rendered batch by batch (one scene load per batch),
    each seen by each of ``cameras`` through ``region`` (``"stereo"`` or ``"rim"``) of its mirror: a ``window_px``
    window around its true image (at the scene's window spp, through the sensor model), searched by
    :func:`~mirrorlab.localise.leds.detect_led` for its colour (``smooth_px``: its segmentation's smoothing; ``spp``:
    the windows' samples per pixel, default the scene's window spp).  Returns per camera the detected and the true pixels
    ``(N, 2)`` (NaN where none) and the reasons per position.  Kept batch by batch in ``out/detections.json`` (keyed by
    ``key_doc``, which must hold all that makes the images), so a stopped run resumes and another calibration reuses them."""
    import hashlib
    import json

    from ..render.assets import prepare_assets
    from ..render.dataset import RenderSession, check_rig
    from ..render.sensor import apply_sensor
    from ..render.truth import led_truth
    from ..scene.realise import realise
    from ..scene.world import Led

    n = len(X)
    cams = list(cameras)
    px = {c: np.full((n, 2), np.nan) for c in cams}
    truth_px = {c: np.full((n, 2), np.nan) for c in cams}
    reasons: dict[int, list[str]] = {k: [] for k in range(n)}
    spp = int(spp or sc.render.window_spp)
    led_kw = {**({} if radius_mm is None else {"radius_mm": float(radius_mm)}),
              **({} if intensity is None else {"intensity": float(intensity)})}
    key = hashlib.sha256(json.dumps(key_doc, sort_keys=True, default=str).encode()).hexdigest()[:16]
    det_path = out / "detections.json"
    done: set[int] = set()
    if det_path.is_file():
        prev = json.loads(det_path.read_text())
        if prev.get("key") == key:
            done = set(prev["batches_done"])
            for c in cams:
                px[c] = np.array(prev["px"][c], float)
                truth_px[c] = np.array(prev["truth_px"][c], float)
            reasons = {int(k): v for k, v in prev["reasons"].items()}
            say(f"{len(done)} of {len(batches)} batches detected before (detections.json)")
    for bi, batch in enumerate(batches):
        if bi in done:
            continue
        leds = tuple(Led(name=f"emitter-{k}", position_mm=tuple(float(v) for v in X[k]), colour=tuple(colours[k]), **led_kw)
                     for k in batch)
        sb = dataclasses.replace(sc, world=dataclasses.replace(sc.world, leds=leds, boards=False))
        rr = realise(sb, scale=scale)
        if bi == 0:
            check_rig(rr)
        session = RenderSession(rr, prepare_assets(out, rr, say), seed, None, boards=False)
        for cam in cams:
            K = rr.cameras[cam].intrinsics
            for j, t in enumerate(led_truth(rr, session.renderer, cam)):
                k = batch[j]
                p = t.get(f"px_{region}")
                if p is None:
                    reasons[k].append(f"{cam}: {t.get(f'reason_{region}')}")
                    continue
                truth_px[cam][k] = p
                w, h = min(window_px, K.width), min(window_px, K.height)
                x0 = int(np.clip(round(p[0]) - w // 2, 0, K.width - w))
                y0 = int(np.clip(round(p[1]) - h // 2, 0, K.height - h))
                s0 = seed * 100003 + k * 7 + cams.index(cam)
                lin = session.renderer.render(cam, spp=spp, seed=s0, crop=(x0, y0, w, h))
                img = apply_sensor(lin, sb.sensor, s0 + 1, sb.rig.camera(cam).bayer).astype(float)
                det = detect_led(img, tuple(colours[k]), smooth_px=smooth_px)
                if det.found:
                    px[cam][k] = det.px + [x0, y0]
                else:
                    reasons[k].append(f"{cam}: {det.reason}")
        done.add(bi)
        write_json_atomic(det_path, {"key": key, "batches_done": sorted(done),
                                     "px": {c: np.where(np.isfinite(px[c]), px[c], None).tolist() for c in cams},
                                     "truth_px": {c: np.where(np.isfinite(truth_px[c]), truth_px[c], None).tolist() for c in cams},
                                     "reasons": {str(k): v for k, v in reasons.items()}})
        say(f"batch {bi + 1}/{len(batches)}: {len(batch)} emitters")
    return px, truth_px, reasons


def localise_experiment(scene, calib: str | Path, out: str | Path, positions: int = 200, seed: int = 0,
                        scale: float = 1.0, min_separation_deg: float = 30.0,
                        echo: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the experiment into ``out`` (``localisation.json``, ``localisation.png``); returns the document."""
    from ..calibrate.support import DEFAULT_MAX_GAP_DEG, corner_support

    say = echo or (lambda m: None)
    t0 = time.perf_counter()
    sc, base, model_cal, doc, placed, out = open_experiment(scene, calib, out, scale)
    centre = base.T_world_rig[:3, 3]
    X = spiral_positions(positions, centre_xy_mm=(centre[0], centre[1]))
    batches = _batches(X, centre, min_separation_deg)
    say(f"{positions} positions in {len(batches)} batches (LEDs at least {min_separation_deg:g} deg apart in azimuth)")
    cams = list(base.cameras)
    px, truth_px, reasons = detect_led_windows(sc, X, [LED_COLOUR] * positions, batches, scale, seed, out, "stereo",
                                               cams, {"scene": sc.to_dict(), "positions": positions, "seed": seed,
                                                      "scale": scale, "sep": min_separation_deg, "colour": LED_COLOUR}, say)
    both = np.all(np.isfinite(px[cams[0]]), 1) & np.all(np.isfinite(px[cams[1]]), 1)
    model_truth = base.model()
    rows = []
    results: dict[str, Any] = {}
    for name, model in (("calibration", model_cal), ("truth", model_truth)):
        Xm = np.full((positions, 3), np.nan)
        if both.any():
            Xm[both], _ = triangulate(model, {c: px[c][both] for c in cams}, cameras=tuple(cams))
        eb, er = bearing_and_radial_error(X, Xm, base.T_world_rig)
        results[name] = (Xm, eb, er)
    rho = np.hypot(X[:, 0] - centre[0], X[:, 1] - centre[1])
    for k in range(positions):
        row: dict[str, Any] = {"index": k, "true_mm": X[k].tolist(), "range_mm": float(rho[k]),
                               "px": {c: (None if not np.all(np.isfinite(px[c][k])) else px[c][k].tolist()) for c in cams},
                               "px_error": {c: (None if not (np.all(np.isfinite(px[c][k])) and np.all(np.isfinite(truth_px[c][k])))
                                                else float(np.hypot(*(px[c][k] - truth_px[c][k])))) for c in cams},
                               "reasons": reasons[k] or None}
        for name, (Xm, eb, er) in results.items():
            row[name] = None if not both[k] else {"measured_mm": Xm[k].tolist(), "bearing_error_rad": float(eb[k]),
                                                  "radial_error_pct": float(er[k])}
        rows.append(row)
    # the calibration's support: pixels within its corners' radii and azimuths (calibrate/support.py); a position
    # outside it in either camera is measured through an extrapolated part of the model
    sup = np.ones(positions, bool)
    sup_known = True
    for c in cams:
        ok = corner_support(doc.corners(c), model_cal, c, px[c])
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
    doc_out = {"schema": LOCALISATION_SCHEMA, "scene": sc.name, "calibration": str(calib), "calibration_model": doc.model,
               "scale": scale, "seed": seed, "positions": positions, "found_by_both": int(both.sum()),
               "calibration_placed": placed,
               "led_centroid_error_px": {"mean": float(pe.mean()) if pe.size else None,
                                         "p90": float(np.percentile(pe, 90)) if pe.size else None},
               "summary": summary, "jud2014": JUD_BEARING, "rows": rows,
               "rendered": "64 x 64 px windows around each LED's true image, at the scene's window spp, through the sensor model",
               "assumptions": {"led_height_mm": 170.0, "satellite": "the LED alone (Jud's 160 mm sphere not modelled)",
                               "spiral": "Archimedean, 3 turns, 0.2 to 1.6 m from the rig axis"},
               "seconds": time.perf_counter() - t0}
    write_json_atomic(out / "localisation.json", doc_out)
    _plot(out / "localisation.png", X, results, both, rho, sc.name)
    return doc_out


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
