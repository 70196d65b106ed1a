"""The design profile as a surface: hyperbola with radial offset plus polynomial rim."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..design.mirror import MirrorDesign, ProfileDesign
from ..serialize import dataclass_from_dict, dataclass_to_dict
from .base import Sag, Surface, register_surface

__all__ = ["DesignSurface"]

_PARAMS = ("a", "b", "r0", "rim_inner_slope")


@register_surface
@dataclass(frozen=True)
class DesignSurface(Surface):
    """Rotationally symmetric design surface ``z = profile(r)`` (mm), see :class:`ProfileDesign`.

    Parameter vector: ``[a, b, r0]`` (mm) plus ``rim_inner_slope`` when the
    profile has a rim.  The aperture, junction and outer radii are fixed.
    """

    profile: ProfileDesign
    kind = "design"

    @classmethod
    def of(cls, design: MirrorDesign | ProfileDesign) -> "DesignSurface":
        return cls(design.profile if isinstance(design, MirrorDesign) else design)

    def derivatives(self, r: np.ndarray, phi: np.ndarray, order: int = 1) -> Sag:
        r, phi = np.broadcast_arrays(np.asarray(r, float), np.asarray(phi, float))
        z, dz, d2z = self.profile.derivs(r)
        zero = np.zeros_like(z)
        if order < 2:
            return Sag(z, dz, zero)
        return Sag(z, dz, zero, d2z, zero, zero)

    @property
    def param_names(self) -> tuple[str, ...]:
        return _PARAMS if self.profile.has_rim else _PARAMS[:3]

    @property
    def params(self) -> np.ndarray:
        return np.array([getattr(self.profile, n) for n in self.param_names], dtype=float)

    def with_params(self, params: np.ndarray) -> "DesignSurface":
        params = np.asarray(params, dtype=float)
        return DesignSurface(dataclasses.replace(self.profile, **dict(zip(self.param_names, map(float, params)))))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "profile": dataclass_to_dict(self.profile)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "DesignSurface":
        return cls(dataclass_from_dict(ProfileDesign, d["profile"], prefix="profile"))
