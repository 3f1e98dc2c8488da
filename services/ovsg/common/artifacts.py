"""Names and encodings of the per-scene artifacts, shared by their writers and readers.

No pickle anywhere: matrices are ``.npy`` loaded with ``allow_pickle=False``, objects are JSON.
"""

from __future__ import annotations

import io
import json

import numpy as np

from .schemas import ObjectNode, SceneGraphEdges

OBJECTS = "objects.json"  # list of ObjectNode, row i of FEATURES belongs to objects[i]
FEATURES = "features.npy"  # float32 (n_objects, dim), L2-normalised
POINTCLOUD = "pointcloud.ply"  # binary PLY: x y z red green blue segment
GRAPH = "graph.json"  # SceneGraphEdges: relations between objects (ovsg.core.relations)


def thumbnail(object_id: int) -> str:
    return f"thumbnails/{int(object_id)}.jpg"


def is_bulky(name: str) -> bool:
    """Artifacts a deployment keeps as files on the data volume rather than in Redis memory: the
    point cloud (MBs), the feature matrix (objects x dim floats) and the thumbnails. Records,
    object rows and graph edges stay in Redis."""
    return name in (FEATURES, POINTCLOUD) or name.startswith("thumbnails/")


def encode_matrix(m: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(m, dtype=np.float32), allow_pickle=False)
    return buf.getvalue()


def decode_matrix(data: bytes) -> np.ndarray:
    return np.load(io.BytesIO(data), allow_pickle=False)


def encode_objects(objects: list[ObjectNode]) -> bytes:
    return json.dumps([o.model_dump() for o in objects]).encode()


def decode_objects(data: bytes) -> list[ObjectNode]:
    return [ObjectNode.model_validate(o) for o in json.loads(data)]


def encode_graph(graph: SceneGraphEdges) -> bytes:
    return graph.model_dump_json().encode()


def decode_graph(data: bytes) -> SceneGraphEdges:
    return SceneGraphEdges.model_validate_json(data)


_PLY_DTYPE = np.dtype(
    [
        ("x", "<f4"),
        ("y", "<f4"),
        ("z", "<f4"),
        ("red", "u1"),
        ("green", "u1"),
        ("blue", "u1"),
        ("segment", "<i4"),
    ]
)


def encode_ply(xyz: np.ndarray, rgb: np.ndarray, segment: np.ndarray) -> bytes:
    """Binary little-endian PLY; ``segment`` is the object id, -1 for unassigned points."""
    n = len(xyz)
    rows = np.empty(n, dtype=_PLY_DTYPE)
    rows["x"], rows["y"], rows["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rows["red"], rows["green"], rows["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    rows["segment"] = segment
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        f"element vertex {n}\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "property int segment\nend_header\n"
    )
    return header.encode() + rows.tobytes()


def decode_ply(data: bytes) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`encode_ply` (only that exact layout)."""
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode()
    n = int(next(line.split()[2] for line in header.splitlines() if line.startswith("element vertex")))
    rows = np.frombuffer(data, dtype=_PLY_DTYPE, count=n, offset=end)
    xyz = np.stack([rows["x"], rows["y"], rows["z"]], axis=1)
    rgb = np.stack([rows["red"], rows["green"], rows["blue"]], axis=1)
    return xyz, rgb, rows["segment"].copy()


def decimate_ply(data: bytes, max_points: int) -> bytes:
    """Every k-th point of an :func:`encode_ply` cloud, k the smallest that leaves <= max_points
    (for display: a viewer draws 1 M points slowly and gains little from them)."""
    xyz, rgb, segment = decode_ply(data)
    step = -(-len(xyz) // max_points)
    if step <= 1:
        return data
    return encode_ply(xyz[::step], rgb[::step], segment[::step])
