"""Scene descriptions (pure data, no renderer): cameras, rigs, worlds, scene files."""

from ..geometry.camera import PinholeCamera
from .rig import CameraMount, MirrorMount, Part, Rig
from .scene import Scene, load_scene, scene_names, scenes_dir
from .world import BoardPlacement, BoardSpec, FlatTarget, Led, Room, World

__all__ = ["PinholeCamera", "CameraMount", "MirrorMount", "Part", "Rig", "Scene", "load_scene", "scene_names",
           "scenes_dir", "BoardPlacement", "BoardSpec", "FlatTarget", "Led", "Room", "World"]
