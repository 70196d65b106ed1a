"""Stereo consumers of the rig: panoramic expansion, vertical-disparity matching and depth, the distance experiment on a dataset."""

from .geometry import StereoGeometry, expand, from_calibration, from_scene, load_geometry
from .panorama import Expansion, PanoramaSpec, central_expansion, model_expansion

__all__ = ["StereoGeometry", "expand", "from_calibration", "from_scene", "load_geometry", "Expansion", "PanoramaSpec",
           "central_expansion", "model_expansion"]
