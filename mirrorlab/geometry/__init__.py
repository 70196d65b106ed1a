"""Pure geometry on arrays: rays, intersection, reflection."""

from .rays import RayHit, closest_distance_to_point, intersect_surface, reflect

__all__ = ["RayHit", "closest_distance_to_point", "intersect_surface", "reflect"]
