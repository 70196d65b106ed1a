"""Render stage (Mitsuba 3).  Only this package imports mitsuba, and only on demand.

For now: the backend choice (a working variant, never an abort).  Scenes,
sensors and datasets arrive with the rendering issue.
"""

from .backend import VariantChoice, llvm_candidates, load_mitsuba, probe_llvm, select_variant

__all__ = ["VariantChoice", "llvm_candidates", "load_mitsuba", "probe_llvm", "select_variant"]
