"""The rendered experiments end to end: plan the frames, render them into a dataset, measure the dataset.

Each experiment is a scene whose ``[world.sequence]`` holds its frames (the plan, made by the consumer that knows
the experiment: :func:`mirrorlab.localise.experiment.led_spiral_scene`, :func:`mirrorlab.localise.laser.laser_scene`,
:func:`mirrorlab.stereo.experiment.distance_scene`), rendered by the one dataset renderer
(:func:`mirrorlab.render.dataset.render_dataset`: resumable, hash-checked, refusing a folder of other settings) and
measured from the dataset alone (:func:`mirrorlab.dataset.open`, the truth from ``as_built_rig()``).  A calibration
is checked (its scale, its rig) before anything is rendered.  The dataset folder (default ``OUT/dataset``) can be
given again to measure another calibration on the same images: nothing is rendered or detected twice.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

__all__ = ["led_experiment", "laser_experiment", "distance_experiment", "dataset_folder"]


def dataset_folder(out: str | Path, dataset: str | Path | None) -> Path:
    """Where an experiment's frames are rendered: ``dataset``, or ``OUT/dataset``."""
    return Path(dataset) if dataset is not None else Path(out) / "dataset"


def led_experiment(scene, calib, out: str | Path, *, dataset: str | Path | None = None, positions: int = 200,
                   seed: int = 0, scale: float = 1.0, min_separation_deg: float = 30.0,
                   echo: Callable[[str], None] | None = None, progress: bool = False):
    """Jud et al.'s LED spiral (:mod:`mirrorlab.localise.experiment`) through ``calib`` and the truth;
    returns its :class:`~mirrorlab.localise.experiment.LocalisationResult`."""
    from .calibrate.calibration import Calibration
    from .localise.experiment import led_spiral_scene, localise_leds
    from .render.dataset import render_dataset

    cal = Calibration.load(calib).require_scale(scale)
    sc = led_spiral_scene(scene, positions=positions, seed=seed, min_separation_deg=min_separation_deg)
    ds = dataset_folder(out, dataset)
    render_dataset(sc, ds, scale=scale, seed=seed, echo=echo, progress=progress)
    return localise_leds(ds, cal, out, echo=echo)


def laser_experiment(scene, calib, out: str | Path, *, dataset: str | Path | None = None, seed: int = 0,
                     scale: float = 1.0, body_diameter_mm: float = 250.0, max_distance_mm: float = 300.0,
                     step_mm: float = 15.0, azimuths: int = 6, target_azimuths: int = 24, spp: int | None = None,
                     fit_steps: int | None = None, echo: Callable[[str], None] | None = None, progress: bool = False):
    """Jud et al.'s laser dots through the inner rim (:mod:`mirrorlab.localise.laser`); returns its
    :class:`~mirrorlab.localise.laser.LaserResult`.  ``spp`` and ``fit_steps``: fewer only for a quick check."""
    from .calibrate.calibration import Calibration
    from .localise.laser import DOT_SPP, RIM_FIT_STEPS, laser_measure, laser_scene
    from .render.dataset import render_dataset

    cal = Calibration.load(calib).require_scale(scale)
    sc = laser_scene(scene, seed=seed, body_diameter_mm=body_diameter_mm, max_distance_mm=max_distance_mm,
                     step_mm=step_mm, azimuths=azimuths, target_azimuths=target_azimuths,
                     spp=DOT_SPP if spp is None else spp)
    ds = dataset_folder(out, dataset)
    render_dataset(sc, ds, scale=scale, seed=seed, echo=echo, progress=progress)
    return laser_measure(ds, cal, out, fit_steps=RIM_FIT_STEPS if fit_steps is None else fit_steps, echo=echo)


def distance_experiment(scene, out: str | Path, settings=None, *, dataset: str | Path | None = None,
                        echo: Callable[[str], None] | None = None, progress: bool = True, **overrides):
    """Ozawa et al.'s distance experiment (:mod:`mirrorlab.stereo.experiment`); returns its
    :class:`~mirrorlab.stereo.experiment.DistanceSummary`.  ``overrides``: fields of
    :class:`~mirrorlab.stereo.experiment.ExperimentSettings` (``distance_experiment(scene, out, repeats=2)``)."""
    import dataclasses

    from .render.dataset import render_dataset
    from .stereo.experiment import (ExperimentSettings, calibration_geometries, distance_redo, distance_scene,
                                    measure_distances)

    st = dataclasses.replace(settings or ExperimentSettings(), **overrides)
    calibration_geometries(st)          # a calibration of another scale is refused before anything is rendered
    sc = distance_scene(scene, st)
    ds = dataset_folder(out, dataset)
    render_dataset(sc, ds, echo=echo, progress=progress, **st.render_options())
    return measure_distances(ds, out, st, echo=echo, progress=progress,
                             redo=distance_redo(out, scene, st, dataset))
