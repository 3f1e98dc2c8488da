"""Synthetic RGB-D scenes with ground truth, for tests and benchmarks (see scene.py for conventions)."""

from .habitat import write_replica_habitat
from .scene import PROBE_COLORS, SceneObject, SyntheticScene, look_at, make_room_scene, pinhole
from .writers import REPLICA_DEPTH_SCALE, make_archive, write_7scenes, write_instances, write_replica

__all__ = [
    "PROBE_COLORS",
    "REPLICA_DEPTH_SCALE",
    "SceneObject",
    "SyntheticScene",
    "look_at",
    "make_archive",
    "make_room_scene",
    "pinhole",
    "write_7scenes",
    "write_instances",
    "write_replica",
    "write_replica_habitat",
]
