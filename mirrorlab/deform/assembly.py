"""Seeded assembly errors: how far mirrors and cameras sit from their nominal poses.

A rig (render stage) places each part by a nominal transform ``T_rig_part``;
the as-built part sits at ``T_rig_part @ T_nominal_actual`` where
``T_nominal_actual`` is drawn here.  Mirrors get tilt (about x and y of the
mirror frame), clocking (about the axis: it matters once the surface is not
rotationally symmetric), decentre (x, y) and an axial offset (z); cameras get
an offset of the pinhole and a small rotation.  Standard deviations in mm and
rad; draws are Gaussian, per part from ``SeedSequence([seed, crc32(name)])``,
so one part's error does not depend on which other parts exist.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping

import numpy as np

from ..errors import DeformationError
from ..frames import make_T, rotation_from_rotvec
from ..serialize import dataclass_from_dict, dataclass_to_dict

__all__ = ["AssemblyTolerance", "PoseError", "AssemblyErrors"]


@dataclass(frozen=True)
class AssemblyTolerance:
    """1-sigma assembly tolerances (mm, rad).  Defaults: a careful hand assembly of printed parts; a scene sets its
    own in ``[assembly.tolerance]`` (the Ozawa rig: bought sensors on a frame)."""

    mirror_tilt: float = 0.003
    mirror_clocking: float = 0.005
    mirror_decentre: float = 0.1
    mirror_axial: float = 0.1
    camera_offset: float = 0.2
    camera_rotation: float = 0.003

    def __post_init__(self) -> None:
        for k, v in dataclass_to_dict(self).items():
            if v < 0:
                raise DeformationError(f"must be >= 0, got {v}", field=f"assembly.{k}")


@dataclass(frozen=True)
class PoseError:
    """Small rigid error of one part: axis-angle ``rotvec`` (rad) and ``translation`` (mm), nominal frame."""

    rotvec: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def T_nominal_actual(self) -> np.ndarray:
        """``(4, 4)``: maps the actual part's frame to its nominal frame."""
        return make_T(rotation_from_rotvec(np.array(self.rotvec)), np.array(self.translation))


@dataclass(frozen=True)
class AssemblyErrors:
    """Realised assembly errors, keyed by part name (``mirror:top``, ``camera:bottom``, ...)."""

    seed: int
    tolerance: AssemblyTolerance
    parts: dict[str, PoseError] = field(default_factory=dict)

    @classmethod
    def sample(cls, tolerance: AssemblyTolerance, seed: int, mirrors: Iterable[str] = (), cameras: Iterable[str] = ()) -> "AssemblyErrors":
        """Draw errors for the named mirrors and cameras (names without the ``mirror:``/``camera:`` prefix)."""
        t = tolerance
        parts: dict[str, PoseError] = {}
        for kind, names in (("mirror", mirrors), ("camera", cameras)):
            for name in names:
                key = f"{kind}:{name}"
                g = np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(key.encode())]))
                if kind == "mirror":
                    rot = (t.mirror_tilt * g.standard_normal(), t.mirror_tilt * g.standard_normal(), t.mirror_clocking * g.standard_normal())
                    tr = (t.mirror_decentre * g.standard_normal(), t.mirror_decentre * g.standard_normal(), t.mirror_axial * g.standard_normal())
                else:
                    rot = tuple(t.camera_rotation * g.standard_normal(3))
                    tr = tuple(t.camera_offset * g.standard_normal(3))
                parts[key] = PoseError(tuple(map(float, rot)), tuple(map(float, tr)))  # type: ignore[arg-type]
        return cls(seed, tolerance, parts)

    def T_nominal_actual(self, part: str) -> np.ndarray:
        """Error transform of ``part`` (identity for parts without an error)."""
        pe = self.parts.get(part)
        return np.eye(4) if pe is None else pe.T_nominal_actual

    def to_dict(self) -> dict[str, Any]:
        return {"seed": self.seed, "tolerance": dataclass_to_dict(self.tolerance),
                "parts": {k: dataclass_to_dict(v) for k, v in self.parts.items()}}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "AssemblyErrors":
        tol = dataclass_from_dict(AssemblyTolerance, d.get("tolerance", {}), prefix="assembly", err=DeformationError)
        parts = {k: dataclass_from_dict(PoseError, v, prefix=f"assembly.parts.{k}", err=DeformationError)
                 for k, v in d.get("parts", {}).items()}
        return cls(int(d["seed"]), tol, parts)
