"""Geometry on arrays: rays, intersection, reflection (:mod:`.rays`); non-central projection through a
mirror and its derivatives (:mod:`.projection`); the compiled reflection solve (:mod:`.kernels`, numba)."""

from .rays import RayHit, closest_distance_to_point, intersect_surface, reflect

__all__ = ["RayHit", "closest_distance_to_point", "intersect_surface", "reflect"]
