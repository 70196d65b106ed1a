"""Reports: the commands that regenerate what ``results/`` holds (orchestration and formatting, on top of every stage).

``foundation`` (CAD export, deformations, polynomial capacity), ``render`` (render fidelity), ``lens`` and
``realism`` (defocus and each piece of realism on corners and calibrations), ``calibration`` (Jud Table 1 on
renders, real images), ``jud_fit`` (the printed-sanded class against Table 1 on synthetic corners; the method is
:mod:`mirrorlab.score.jud_fit`), ``targets`` (the default protocol against the targets and the planner),
``uncertainty`` and ``uncertainty_rendered`` (the predicted uncertainty against the truth), ``design`` (figures of
merit and example sweeps), ``localisation`` (Jud et al.'s localisation experiments), ``depth`` (dense depth of both
rigs).  Each report function returns a frozen :class:`~mirrorlab.serialize.DocumentResult` whose ``to_dict`` is the
JSON it writes and whose ``summary_lines`` is what the command line prints.
"""
