"""Render stage (Mitsuba 3).  Only this package imports mitsuba (through :mod:`.mitsuba_adapter`), on demand.

* :mod:`.backend`: the variant choice (a working one, never an abort) and libLLVM;
* :mod:`.scene_dict`: the as-built rig and world as a Mitsuba scene description;
* :mod:`.assets`: render meshes (analytic normals), CAD bodies, textures;
* :mod:`.truth`: exact ground truth of corners, LEDs and per-pixel maps;
* :mod:`.sensor`: the camera's noise and quantisation;
* :mod:`.dataset`: ``render dataset`` (render request, render session; the folder's format and writer
  are :mod:`mirrorlab.dataset`'s); :mod:`.pinhole`: ``render pinhole``; :mod:`.check`: ``render check``.
"""

from .backend import VariantChoice, llvm_candidates, load_mitsuba, probe_llvm, select_variant

__all__ = ["VariantChoice", "llvm_candidates", "load_mitsuba", "probe_llvm", "select_variant"]
