"""Preset designs: the design files in the top-level ``cad/`` folder.

A DESIGN argument anywhere in mirrorlab is either a path to a design file or
the name of a preset (the file stem in ``cad/``).  The folder is found next
to the package source (editable install / checkout), inside the package
(``mirrorlab/_cad`` in a wheel), or wherever ``MIRRORLAB_CAD_DIR`` points.
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import DesignError
from .mirror import MirrorDesign

__all__ = ["cad_dir", "preset_names", "load_design", "resolve_design_path"]


def cad_dir() -> Path:
    """The folder holding preset design files."""
    env = os.environ.get("MIRRORLAB_CAD_DIR")
    if env:
        return Path(env)
    pkg = Path(__file__).resolve().parents[1]
    for cand in (pkg.parent / "cad", pkg / "_cad"):
        if cand.is_dir():
            return cand
    return pkg.parent / "cad"


def preset_names() -> list[str]:
    """Names of the preset designs (design files in :func:`cad_dir`)."""
    return sorted(p.stem for p in cad_dir().glob("*.toml"))


def resolve_design_path(design: str | os.PathLike) -> Path:
    """Path of a design given as a file path or a preset name."""
    p = Path(design)
    if p.suffix == ".toml" and p.exists():
        return p
    cand = cad_dir() / f"{design}.toml"
    if cand.exists():
        return cand
    if p.exists():
        return p
    raise DesignError(f"no design file or preset of that name (presets: {', '.join(preset_names())})",
                      source=str(design))


def load_design(design: str | os.PathLike | MirrorDesign) -> MirrorDesign:
    """Load a design from a file path or preset name (a :class:`MirrorDesign` passes through)."""
    if isinstance(design, MirrorDesign):
        return design
    return MirrorDesign.load(resolve_design_path(design))
