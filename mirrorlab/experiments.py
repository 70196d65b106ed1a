"""The rendered experiments end to end: plan the frames, render them into a dataset, measure the dataset.

Each experiment is a scene whose ``[world.sequence]`` holds its frames (the plan, made by the consumer that knows
the experiment: :func:`mirrorlab.localise.experiment.led_spiral_scene`, :func:`mirrorlab.localise.laser.laser_scene`,
:func:`mirrorlab.stereo.experiment.distance_scene`), rendered by the one dataset renderer
(:func:`mirrorlab.render.dataset.render_dataset`: resumable, hash-checked, refusing a folder of other settings) and
measured from the dataset alone (:func:`mirrorlab.dataset.open`, the truth from ``as_built_rig()``).  A calibration
is checked (its scale, its rig's cameras, mirrors and image sizes) before anything is rendered.  The dataset folder (default ``OUT/dataset``) can be
given again to measure another calibration on the same images: nothing is rendered or detected twice.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

__all__ = ["led_experiment", "laser_experiment", "distance_experiment", "dataset_folder"]


def dataset_folder(out: str | Path, dataset: str | Path | None) -> Path:
    """Where an experiment's frames are rendered: ``dataset``, or ``OUT/dataset``."""
    return Path(dataset) if dataset is not None else Path(out) / "dataset"


def _calibration_of(scene, calib, scale: float):
    """``calib`` loaded and refused unless it is a calibration of ``scene``'s rig at ``scale`` (its cameras, mirrors
    and image sizes), before anything is rendered."""
    from .calibrate.calibration import Calibration
    from .scene.realise import realise
    from .scene.scene import load_scene

    sc = load_scene(scene)
    nominal = realise(sc, scale=scale, deform=False, assembly=False).model(nominal=True)
    return Calibration.load(calib).require_fits(nominal, scale, name=sc.name)


def led_experiment(scene, calib, out: str | Path, *, dataset: str | Path | None = None, positions: int = 200,
                   seed: int = 0, scale: float = 1.0, min_separation_deg: float = 30.0,
                   echo: Callable[[str], None] | None = None, progress: bool = False):
    """Jud et al.'s LED spiral (:mod:`mirrorlab.localise.experiment`) through ``calib`` and the truth;
    returns its :class:`~mirrorlab.localise.experiment.LocalisationResult`."""
    from .localise.experiment import led_spiral_scene, localise_leds
    from .render.dataset import render_dataset

    cal = _calibration_of(scene, calib, scale)
    sc = led_spiral_scene(scene, positions=positions, seed=seed, min_separation_deg=min_separation_deg)
    ds = dataset_folder(out, dataset)
    render_dataset(sc, ds, scale=scale, seed=seed, echo=echo, progress=progress)
    return localise_leds(ds, cal, out, echo=echo)


def laser_experiment(scene, calib, out: str | Path, settings=None, *, dataset: str | Path | None = None,
                     scale: float = 1.0, fit_steps: int | None = None, echo: Callable[[str], None] | None = None,
                     progress: bool = False, **asked):
    """Jud et al.'s laser dots through the inner rim (:mod:`mirrorlab.localise.laser`); returns its
    :class:`~mirrorlab.localise.laser.LaserResult`.  ``settings``: a :class:`~mirrorlab.localise.laser.LaserSettings`,
    or its fields by name in ``asked``; fewer ``spp`` and ``fit_steps`` only for a quick check."""
    import dataclasses

    from .localise.laser import RIM_FIT_STEPS, LaserSettings, laser_measure, laser_scene
    from .render.dataset import render_dataset

    st = dataclasses.replace(settings or LaserSettings(), **asked)
    cal = _calibration_of(scene, calib, scale)
    ds = dataset_folder(out, dataset)
    render_dataset(laser_scene(scene, st), ds, scale=scale, seed=st.seed, echo=echo, progress=progress)
    return laser_measure(ds, cal, out, fit_steps=RIM_FIT_STEPS if fit_steps is None else fit_steps, echo=echo)


def distance_experiment(scene, out: str | Path, settings=None, *, dataset: str | Path | None = None,
                        echo: Callable[[str], None] | None = None, progress: bool = True, **overrides):
    """Ozawa et al.'s distance experiment (:mod:`mirrorlab.stereo.experiment`); returns its
    :class:`~mirrorlab.stereo.experiment.DistanceSummary`.  ``overrides``: fields of
    :class:`~mirrorlab.stereo.experiment.ExperimentSettings` (``distance_experiment(scene, out, repeats=2)``)."""
    import dataclasses

    from .render.dataset import render_dataset
    from .render.session import RenderOptions
    from .stereo.experiment import (ExperimentSettings, calibration_geometries, distance_redo, distance_scene,
                                    measure_distances)

    st = dataclasses.replace(settings or ExperimentSettings(), **overrides)
    calibration_geometries(scene, st)   # a calibration of another rig or scale is refused before anything is rendered
    sc = distance_scene(scene, st)
    ds = dataset_folder(out, dataset)
    render_dataset(sc, ds, RenderOptions(scale=st.scale, spp=st.spp, seed=st.seed, deform=st.deform,
                                         assembly=st.assembly, variant=st.variant), echo=echo, progress=progress)
    return measure_distances(ds, out, st, echo=echo, progress=progress,
                             redo=distance_redo(out, scene, st, dataset))
