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


def data_dir(name: str, env_var: str) -> Path:
    """A top-level data folder of the project (``cad``, ``scenes``): ``env_var`` if set, else next
    to the package source (checkout, editable install), else inside the package as ``_<name>``
    (wheel)."""
    env = os.environ.get(env_var)
    if env:
        return Path(env)
    pkg = Path(__file__).resolve().parents[1]
    for cand in (pkg.parent / name, pkg / f"_{name}"):
        if cand.is_dir():
            return cand
    return pkg.parent / name


def cad_dir() -> Path:
    """The folder holding preset design files."""
    return data_dir("cad", "MIRRORLAB_CAD_DIR")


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
