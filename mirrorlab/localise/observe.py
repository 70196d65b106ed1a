"""What the localisation experiments share: LEDs planned as an experiment's frames, found again in its dataset.

* :func:`azimuth_batches` and :func:`led_frames`: emitters at known positions as the frames of a scene's
  ``[world.sequence]`` (each frame a batch of emitters far enough apart in azimuth that their windows hold one
  each), with the seed of each one's windows;
* :func:`detect_leds`: every LED window of a rendered sequence (:func:`mirrorlab.dataset.open`) searched for its
  LED's colour (:func:`mirrorlab.detect.leds.detect_led`), beside the true pixel the dataset stores; the records are
  kept in the dataset (``detections/leds.json``, keyed by the detector's settings and the windows' checksums), so a
  second calibration measured on the same dataset detects nothing again;
* :func:`open_measurement`: the dataset, a calibration of its rig at its scale placed in its world
  (:meth:`~mirrorlab.calibrate.calibration.Calibration.placed`), and the truth exactly as rendered
  (:meth:`~mirrorlab.dataset.Dataset.as_built_rig`).

Units mm, rad, px; world frame.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np

from ..errors import InputError

__all__ = ["azimuth_batches", "led_frames", "LedObservations", "detect_leds", "MeasurementInputs", "open_measurement",
           "led_seed"]

#: name of the LED detections a dataset keeps (``detections/leds.json``)
DETECTIONS_NAME = "leds"


def azimuth_batches(X: np.ndarray, centre: np.ndarray, min_sep_deg: float) -> list[list[int]]:
    """Positions ``X`` ``(N, 3)`` in groups whose azimuths (about ``centre``) are at least ``min_sep_deg`` apart."""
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


def led_seed(seed: int, index: int) -> int:
    """The render seed of emitter ``index``'s windows (camera ``i`` of the recording cameras adds ``i``, its sensor
    noise one more): the seeds these experiments rendered with before they were datasets, so that their results
    regenerate bit for bit."""
    return int(seed) * 100003 + int(index) * 7


def led_frames(X: np.ndarray, colours, names, batches: list[list[int]], seed: int, radius_mm: float | None = None,
               intensity: float | None = None):
    """The :class:`~mirrorlab.scene.world.SequenceFrame` s of emitters at ``X`` ``(N, 3)`` (world, mm; ``colours[k]``
    RGB, ``names[k]``), one frame per batch; ``seed``: the base of their windows' seeds (:func:`led_seed`) and the
    renderer's sampler seed of their frames."""
    from ..scene.world import Led, SequenceFrame

    kw = {**({} if radius_mm is None else {"radius_mm": float(radius_mm)}),
          **({} if intensity is None else {"intensity": float(intensity)})}
    return tuple(SequenceFrame(leds=tuple(Led(name=names[k], position_mm=tuple(float(v) for v in X[k]),
                                              colour=tuple(float(c) for c in colours[k]), **kw) for k in b),
                               led_seeds=tuple(led_seed(seed, k) for k in b), sampler_seed=int(seed)) for b in batches)


@dataclass(frozen=True, eq=False)
class LedObservations:
    """The LEDs of a rendered sequence as its recording cameras saw them: per LED (``names``, in the order asked)
    its true position ``X_world`` ``(N, 3)`` mm; per camera the detected pixels ``px[camera]`` ``(N, 2)`` and the
    true ones ``truth_px[camera]`` (NaN where none), and per LED the reasons it was not seen or not found."""

    names: tuple[str, ...]
    cameras: tuple[str, ...]
    X_world: np.ndarray
    px: Mapping[str, np.ndarray]
    truth_px: Mapping[str, np.ndarray]
    reasons: Mapping[int, tuple[str, ...]] = field(default_factory=dict)

    def subset(self, names) -> "LedObservations":
        idx = [self.names.index(n) for n in names]
        return LedObservations(tuple(names), self.cameras, self.X_world[idx], {c: v[idx] for c, v in self.px.items()},
                               {c: v[idx] for c, v in self.truth_px.items()},
                               {i: self.reasons.get(k, ()) for i, k in enumerate(idx)})


def _detection_key(ds, smooth_px: float) -> str:
    """What the detections depend on: the detector's settings, the sensor model and every exposure's layers."""
    items = []
    for f, v in ds.views():
        for e in v.exposures:
            items.append([f.index, v.camera, e.label, e.sensor_seed, list(e.region),
                          [v.layer(n).sha256 for n in e.layers]])
    from ..cache import code_identity

    # the detector's own code is part of the key: a changed detect_led never reuses older detections
    doc = {"detector": "detect_led", "code": code_identity("mirrorlab.detect.leds"), "smooth_px": float(smooth_px),
           "sensor": ds.manifest.scene.get("sensor") if ds.manifest.scene else None, "exposures": items}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _detect_all(ds, smooth_px: float, say) -> dict[str, Any]:
    from ..detect.leds import detect_led

    seq = ds.scene().world.sequence
    out: dict[str, Any] = {}
    for f in ds.frames:
        colour = {led.name: led.colour for led in seq.frames[f.index].leds}
        for v in f.views:
            for e in v.exposures:
                img, (x0, y0, _w, _h) = ds.exposure(v, e.label)
                det = detect_led(img.astype(float), tuple(colour[e.label]), smooth_px=smooth_px)
                out[f"{f.index}/{v.camera}/{e.label}"] = {"px": None if not det.found else [float(det.px[0] + x0),
                                                                                           float(det.px[1] + y0)],
                                                          "reason": det.reason}
        if (f.index + 1) % 10 == 0:
            say(f"LEDs detected in {f.index + 1} of {len(ds.frames)} frames")
    return out


def detect_leds(ds, names, smooth_px: float = 0.0, echo: Callable[[str], None] | None = None) -> LedObservations:
    """The LEDs ``names`` of the rendered sequence ``ds`` (a :class:`~mirrorlab.dataset.Dataset`), detected in their
    windows (``smooth_px``: the segmentation's smoothing) beside their true pixels through the sequence's region; the
    detections are read from the dataset when it holds them for these settings, else made and kept there."""
    from ..dataset import write_detections

    say = echo or (lambda m: None)
    seq = ds.scene().world.sequence
    if seq is None:
        raise InputError("not an experiment's dataset (its scene has no [world.sequence])", field="world.sequence",
                         source=str(ds.scene_path))
    key = _detection_key(ds, smooth_px)
    found = ds.detections(DETECTIONS_NAME, key)
    if found is None:
        found = _detect_all(ds, smooth_px, say)
        write_detections(ds.folder, DETECTIONS_NAME, key, found)
    else:
        say(f"LED detections read from {ds.folder / 'detections'} (made before with these settings)")
    try:
        return _observations(ds, seq, names, found)
    except (KeyError, IndexError) as e:
        raise InputError(f"the dataset's frames, truth and detections do not agree ({type(e).__name__}: {e}); render it "
                         f"again: {ds.manifest.redo}", field="frames", source=str(ds.manifest_path)) from e


def _observations(ds, seq, names, found) -> LedObservations:
    """The LEDs ``names`` of ``ds`` from its truth and the detections ``found`` (see :func:`detect_leds`)."""
    cams = tuple(seq.cameras or ds.camera_names())
    index = {n: i for i, n in enumerate(names)}
    n = len(names)
    X = np.full((n, 3), np.nan)
    px = {c: np.full((n, 2), np.nan) for c in cams}
    tpx = {c: np.full((n, 2), np.nan) for c in cams}
    reasons: dict[int, list[str]] = {k: [] for k in range(n)}
    for f in ds.frames:
        for led in seq.frames[f.index].leds:
            if led.name in index:
                X[index[led.name]] = led.position_mm
        for cam in cams:
            v = f.view(cam)
            truth = {t["name"]: t for t in ds.truth(v).leds}
            for led in seq.frames[f.index].leds:
                k = index.get(led.name)
                if k is None:
                    continue
                t = truth[led.name]
                p = t.get(f"px_{seq.region}")
                if p is None:
                    reasons[k].append(f"{cam}: {t.get(f'reason_{seq.region}')}")
                    continue
                tpx[cam][k] = p
                d = found[f"{f.index}/{cam}/{led.name}"]
                if d["px"] is not None:
                    px[cam][k] = d["px"]
                else:
                    reasons[k].append(f"{cam}: {d['reason']}")
    missing = [nm for nm, k in index.items() if not np.all(np.isfinite(X[k]))]
    if missing:
        raise InputError(f"the dataset has no LED {missing[0]!r} ({len(missing)} of {n} missing)", field="frames",
                         source=str(ds.manifest_path))
    return LedObservations(tuple(names), cams, X, px, tpx, {k: tuple(v) for k, v in reasons.items()})


@dataclass(frozen=True, eq=False)
class MeasurementInputs:
    """What a localisation measurement starts from (:func:`open_measurement`)."""

    dataset: Any            # the Dataset
    calibration: Any        # the Calibration
    model: Any              # its RigModel, placed in the dataset's world
    placed: str             # how it was placed
    truth: Any              # the RigModel exactly as rendered (world frame)

    @property
    def T_world_rig(self) -> np.ndarray:
        return self.dataset.T_world_rig


def open_measurement(dataset, calibration) -> MeasurementInputs:
    """The dataset (a folder or a :class:`~mirrorlab.dataset.Dataset`), the calibration (a path or a
    :class:`~mirrorlab.calibrate.calibration.Calibration`: refused when made at another scale or of another rig)
    placed in the dataset's world, and the truth."""
    from ..calibrate.calibration import Calibration
    from ..dataset import Dataset, open as open_dataset

    ds = dataset if isinstance(dataset, Dataset) else open_dataset(Path(dataset), kind="rig")
    cal = calibration if isinstance(calibration, Calibration) else Calibration.load(calibration)
    nominal = ds.nominal_rig()
    cal.require_fits(nominal, ds.scale, option=None, name=ds.scene_name or "")
    model, how = cal.placed(nominal)
    return MeasurementInputs(ds, cal, model, how, ds.as_built_rig())
