"""mirrorlab: a testbench for custom mirrors of catadioptric omnidirectional stereo cameras.

Pipeline, one subpackage per stage: ``design`` -> ``cad`` -> ``deform`` ->
``scene`` (scene files, the as-built rig) -> ``render`` -> ``dataset`` (the rendered
folders: one format, one reader, one writer, the truth as rendered) -> ``detect`` ->
``calibrate`` -> ``score``; ``stereo`` (panoramas, depth, the distance experiment)
consumes them.  On the shared core: ``surfaces``, ``geometry`` (projection, the
pinhole camera, the one rig type :class:`~mirrorlab.geometry.rig.RigModel`),
``frames`` (conventions: frames, units), ``errors`` / ``serialize`` / ``atomic`` /
``provenance`` / ``io``.  On top: ``cli``, ``pipeline`` (the demo) and ``reports``
(what ``results/`` holds).  Imports point down only.
"""

__version__ = "0.1.0"
