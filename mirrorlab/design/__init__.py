"""Design stage: parametric mirror designs and their presets."""

from .mirror import BodyDesign, MirrorDesign, ProfileDesign
from .presets import cad_dir, load_design, preset_names, resolve_design_path

__all__ = ["BodyDesign", "MirrorDesign", "ProfileDesign", "cad_dir", "load_design", "preset_names", "resolve_design_path"]
