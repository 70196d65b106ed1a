"""Reports: the commands that regenerate what ``results/`` holds (orchestration, on top of every stage).

``foundation`` (CAD export, deformations, polynomial capacity), ``render`` (render fidelity),
``calibration`` (Jud Table 1 on renders, real images), ``depth`` (dense depth of both rigs).
"""
