"""A synthetic RGB-D room with six solid-coloured objects, rendered by open3d ray casting.

World frame: z up, metres. Cameras: OpenCV convention (x right, y down, z forward), poses are
world_T_camera. Ids: 0 = nothing/unknown, floor 1, walls 2-5, ceiling 6, coloured objects 7-12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import open3d as o3d

from .meshes import box_mesh, cylinder_mesh, room_meshes
from .sensor import SensorModel

# Probe-model hues (ARCHITECTURE.md, "Probe model"); saturation ~0.86 survives shading and JPEG.
PROBE_COLORS: dict[str, tuple[int, int, int]] = {
    "red": (220, 30, 30),
    "yellow": (220, 220, 30),
    "green": (30, 200, 30),
    "cyan": (30, 200, 200),
    "blue": (30, 30, 220),
    "magenta": (200, 30, 200),
}
# Light direction for Lambertian shading; shade = 0.6 + 0.4 |n . l| scales all channels alike, so hue
# and saturation are kept and every surface stays classifiable.
_LIGHT = np.array([0.4, 0.3, 0.87]) / np.linalg.norm([0.4, 0.3, 0.87])
_NO_HIT = np.iinfo(np.uint32).max


@dataclass
class SceneObject:
    id: int
    name: str
    class_name: str
    color: tuple[int, int, int]
    color_name: str | None  # probe hue of a coloured object; None for floor, walls, ceiling
    mesh: o3d.geometry.TriangleMesh


@dataclass
class SyntheticScene:
    objects: list[SceneObject]
    width: int
    height: int
    K: np.ndarray  # 3x3 pinhole intrinsics
    poses: list[np.ndarray]  # world_T_camera, 4x4, OpenCV camera axes: what a capture records
    # With a sensor: frames are rendered from true_poses and corrupted by the sensor model (seeded by
    # sensor_seed and the frame index, so a frame renders the same every time); poses carry its error.
    sensor: SensorModel | None = None
    sensor_seed: int = 0
    true_poses: list[np.ndarray] | None = None
    _raycaster: o3d.t.geometry.RaycastingScene = field(init=False, repr=False)
    _object_of_geometry: np.ndarray = field(init=False, repr=False)  # geometry id -> object id
    _colors: np.ndarray = field(init=False, repr=False)  # object id -> RGB
    _pixel_dirs: np.ndarray = field(init=False, repr=False)  # (H*W, 3) camera-frame ray directions

    def __post_init__(self) -> None:
        self._raycaster = o3d.t.geometry.RaycastingScene()
        geometry_ids = [
            self._raycaster.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(obj.mesh))
            for obj in self.objects
        ]
        self._object_of_geometry = np.zeros(max(geometry_ids) + 1, np.int64)
        self._object_of_geometry[geometry_ids] = [obj.id for obj in self.objects]
        self._colors = np.zeros((max(obj.id for obj in self.objects) + 1, 3))
        for obj in self.objects:
            self._colors[obj.id] = obj.color
        u, v = np.meshgrid(np.arange(self.width), np.arange(self.height))
        # Camera-frame ray directions with z = 1: open3d's t_hit is in units of the direction's length,
        # so t_hit is directly the depth along the optical axis (not the distance along the ray).
        self._pixel_dirs = np.stack(
            [(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u, float)], -1
        ).reshape(-1, 3)

    def render(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame i -> (colour uint8 HxWx3, depth float32 metres with 0 = no hit, instance ids uint16)."""
        pose = (self.true_poses or self.poses)[i]
        dirs = self._pixel_dirs @ pose[:3, :3].T
        rays = np.concatenate([np.broadcast_to(pose[:3, 3], dirs.shape), dirs], 1).astype(np.float32)
        hit = self._raycaster.cast_rays(o3d.core.Tensor.from_numpy(rays))
        geometry = hit["geometry_ids"].numpy()
        valid = geometry != _NO_HIT
        instance = np.zeros(len(rays), np.int64)
        instance[valid] = self._object_of_geometry[geometry[valid]]
        depth = np.where(valid, hit["t_hit"].numpy(), 0.0).astype(np.float32)
        shade = 0.6 + 0.4 * np.abs(hit["primitive_normals"].numpy() @ _LIGHT)
        color = self._colors[instance] * shade[:, None]
        shape = (self.height, self.width)
        depth = depth.reshape(shape)
        if self.sensor is not None:
            depth = self.sensor.corrupt_depth(depth, np.random.default_rng([self.sensor_seed, i]))
        return (
            np.clip(np.rint(color), 0, 255).astype(np.uint8).reshape(*shape, 3),
            depth,
            instance.astype(np.uint16).reshape(shape),
        )

    def instance_at(self, points: np.ndarray, tol: float = 0.03) -> np.ndarray:
        """(N, 3) world points -> (N,) object ids of the nearest surface; 0 where it is farther than tol."""
        query = o3d.core.Tensor.from_numpy(np.ascontiguousarray(points, np.float32))
        closest = self._raycaster.compute_closest_points(query)
        ids = self._object_of_geometry[closest["geometry_ids"].numpy()]
        distance = np.linalg.norm(closest["points"].numpy() - points, axis=1)
        return np.where(distance <= tol, ids, 0)

    def object_by_color(self, color_name: str) -> SceneObject:
        """The coloured object of a probe hue ("red", ..., "magenta"); KeyError for any other name."""
        for obj in self.objects:
            if obj.color_name == color_name:
                return obj
        raise KeyError(f"no object coloured {color_name!r}; colours: {', '.join(PROBE_COLORS)}")


def with_sensor(scene: SyntheticScene, sensor: SensorModel, seed: int = 0) -> SyntheticScene:
    """The same scene seen by ``sensor``: noisy depth, and recorded poses off by the sensor's pose error."""
    rng = np.random.default_rng([seed, 1 << 20])
    truth = scene.true_poses or scene.poses
    return SyntheticScene(
        scene.objects,
        scene.width,
        scene.height,
        scene.K,
        [sensor.perturb_pose(pose, rng) for pose in truth],
        sensor=sensor,
        sensor_seed=seed,
        true_poses=truth,
    )


def look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """world_T_camera for a camera at eye looking at target, OpenCV axes, world z up (no roll)."""
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([right, down, forward])
    pose[:3, 3] = eye
    return pose


def pinhole(width: int, height: int, hfov_deg: float = 70.0) -> np.ndarray:
    f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


# (colour, class, footprint: box (sx, sy, height) or cylinder (radius, height)), in order round the ring;
# the order puts small objects between large ones so footprints stay >= 0.3 m apart.
_FURNITURE = [
    ("yellow", "bed", ("box", (0.8, 0.6, 0.35))),
    ("magenta", "lamp", ("cylinder", (0.15, 0.7))),
    ("blue", "sofa", ("box", (0.8, 0.4, 0.45))),
    ("cyan", "cabinet", ("box", (0.4, 0.35, 0.8))),
    ("green", "table", ("box", (0.7, 0.5, 0.6))),
    ("red", "chair", ("box", (0.45, 0.45, 0.5))),
]
_STRUCTURE = [  # (name, class, colour): desaturated, so the probe counts them as "none"
    ("floor", "floor", (135, 128, 120)),
    ("wall_east", "wall", (205, 200, 190)),
    ("wall_north", "wall", (195, 200, 205)),
    ("wall_west", "wall", (200, 200, 200)),
    ("wall_south", "wall", (210, 205, 200)),
    ("ceiling", "ceiling", (235, 235, 235)),
]


def make_room_scene(
    n_frames: int = 24, width: int = 160, height: int = 120, seed: int = 0, edge: float = 0.04
) -> SyntheticScene:
    """6 x 6 x 2.6 m room, six objects on a ring of radius ~1.2 m, cameras circling at radius 2.4 m.

    seed varies the ring's rotation, each object's yaw and radial offset; edge is the mesh tessellation.
    """
    rng = np.random.default_rng(seed)
    room = room_meshes(6.0, 6.0, 2.6, edge)
    objects = [
        SceneObject(i + 1, name, cls, color, None, room[name])
        for i, (name, cls, color) in enumerate(_STRUCTURE)
    ]
    ring_rotation = rng.uniform(0, 2 * math.pi)
    for k, (color_name, class_name, (shape, dims)) in enumerate(_FURNITURE):
        angle = ring_rotation + k * math.pi / 3
        radius = 1.2 + rng.uniform(-0.1, 0.1)
        center = (radius * math.cos(angle), radius * math.sin(angle))
        if shape == "box":
            mesh = box_mesh(center, dims, rng.uniform(0, math.pi), edge)
        else:
            mesh = cylinder_mesh(center, dims[0], dims[1], edge)
        objects.append(
            SceneObject(
                7 + k, f"{color_name}_{class_name}", class_name, PROBE_COLORS[color_name], color_name, mesh
            )
        )

    poses = []
    for i in range(n_frames):
        angle = 2 * math.pi * i / n_frames
        eye = np.array([2.4 * math.cos(angle), 2.4 * math.sin(angle), 1.5 + 0.1 * math.sin(2 * angle)])
        poses.append(look_at(eye, np.array([0.0, 0.0, 0.4])))
    return SyntheticScene(objects, width, height, pinhole(width, height), poses)
