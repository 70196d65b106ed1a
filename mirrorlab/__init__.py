"""mirrorlab: a testbench for custom mirrors of catadioptric omnidirectional stereo cameras.

The pipeline, one subpackage per stage, imports pointing down only:

* ``design``: parametric mirror designs (hyperbola, inner rim, aperture, body) and their presets;
* ``cad``: the exact B-rep (cadquery), STEP/STL export for printing;
* ``deform``: seeded manufacturing deformations (print layers, sanding, coat, form; manufacturing classes) and
  assembly errors: the known ground-truth surface;
* ``scene``: scene files (rig, world, sensor, render settings; an experiment's frames as world content), the
  as-built rig (:func:`~mirrorlab.scene.realise.realise`), the rig's solids and sight, the rig check, the sensor
  model;
* ``render``: Mitsuba 3 (the only package importing it): board frames and experiment sequences into datasets;
* ``dataset``: the rendered folders: one format, one reader (:func:`mirrorlab.dataset.open`), one writer, the truth
  exactly as rendered (``as_built_rig()``);
* ``detect``: checkerboard corners, the mirror's rim, coloured LEDs in the images;
* ``calibrate``: mirror models, the non-central least-squares problem and solver, CALIB.json (one type:
  :class:`~mirrorlab.calibrate.calibration.Calibration`), the planner, the uncertainty, exports;
* ``score``: a calibration against the ground truth (SCORE.json);
* consumers that read datasets and calibrations: ``stereo`` (panoramas, vertical-disparity depth, Ozawa's distance
  experiment), ``localise`` (Jud et al.'s LED localisation, tracking, laser dots), ``sweep`` (the design loop on
  Dask, Optuna).

On the shared core: ``surfaces`` (every mirror model behind one interface), ``geometry`` (rays, projection, the
pinhole camera, the one rig type :class:`~mirrorlab.geometry.rig.RigModel`), ``frames`` (conventions: frames,
units), ``errors`` / ``serialize`` / ``atomic`` / ``provenance`` / ``cache`` / ``io``.  On top: ``cli``,
``pipeline`` (the demo), ``experiments`` (plan, render, measure) and ``reports`` (what ``results/`` holds).
"""

__version__ = "0.1.0"
