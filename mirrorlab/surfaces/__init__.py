"""The shared geometric core: mirror surface models with one interface.

Every model gives sag, gradient and unit normal over ``(...,)`` arrays of
``(r, phi)`` in the mirror frame (mm, rad) and a parameter-vector view.
"""

from .base import SURFACE_KINDS, Sag, Surface, register_surface, surface_from_dict
from .design import DesignSurface
from .heightfield import HeightField
from .hyperbolas import InterpolatedHyperbolas, periodic_weights
from .mesh import SurfaceMesh, surface_mesh
from .polynomial import EvenPolynomial, PolyFourier

__all__ = [
    "SURFACE_KINDS", "Sag", "Surface", "register_surface", "surface_from_dict",
    "DesignSurface", "HeightField", "InterpolatedHyperbolas", "periodic_weights",
    "EvenPolynomial", "PolyFourier", "SurfaceMesh", "surface_mesh",
]
