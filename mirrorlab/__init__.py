"""mirrorlab: a testbench for custom mirrors of catadioptric omnidirectional stereo cameras.

Pipeline, one subpackage per stage: ``design`` -> ``cad`` -> ``deform`` ->
``render`` -> ``detect`` -> ``calibrate`` -> ``score``, on the shared
geometric core ``surfaces`` / ``geometry``.  Conventions (frames, units) are
in :mod:`mirrorlab.frames`.
"""

__version__ = "0.1.0"
