"""Replica ground truth from a scene's ``habitat`` folder: ``mesh_semantic.ply`` (vertex x y z ...,
face ``vertex_indices`` + per-face ``object_id``) and ``info_semantic.json`` (``objects`` [{id,
class_id}], ``classes`` [{id, name}]). The ground-truth points are the mesh vertices, each with the
class of the object of the first face that uses it; vertices of no face, and of objects or
classes the JSON does not know, have no class (index -1)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from plyfile import PlyData, PlyElementParseError

from ..common.errors import InvalidInput


@dataclass(frozen=True)
class GroundTruth:
    xyz: np.ndarray  # (N, 3) float64
    object_id: np.ndarray  # (N,) int64, -1 for a vertex of no face
    class_index: np.ndarray  # (N,) int64 into class_names, -1 = no class
    class_names: list[str]


def _read_ply(path: Path) -> PlyData:
    # Lists of a known length are memory-mapped in one go (about 1000x faster than plyfile's
    # per-face parsing for Replica's ~10^6 faces); plyfile checks every face's length.
    for corners in (4, 3):  # Replica's habitat meshes are quads; triangles are the other common case
        try:
            return PlyData.read(str(path), known_list_len={"face": {"vertex_indices": corners}})
        except PlyElementParseError:
            continue
    return PlyData.read(str(path))


def _face_object_per_vertex(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    lists = faces["vertex_indices"]
    if lists.dtype != object:  # fixed-length lists: an (F, n) array
        corners = np.asarray(lists, np.int64).reshape(-1)
        lengths = np.full(len(lists), lists.shape[1] if lists.ndim == 2 else 0, np.int64)
    else:
        lengths = np.fromiter((len(f) for f in lists), np.int64, count=len(lists))
        corners = np.concatenate(list(lists)).astype(np.int64) if len(lists) else np.zeros(0, np.int64)
    face_of_corner = np.repeat(np.arange(len(lists)), lengths)
    if corners.size and (corners.min() < 0 or corners.max() >= n_vertices):
        raise InvalidInput("mesh_semantic.ply: a face refers to a vertex that does not exist")
    # The first face (lowest index) that uses a vertex decides its object.
    no_face = len(lists)
    first_face = np.full(n_vertices, no_face, np.int64)
    np.minimum.at(first_face, corners, face_of_corner)
    object_of_face = np.append(np.asarray(faces["object_id"], np.int64), -1)
    return object_of_face[first_face]


def load_replica_gt(habitat: str | Path) -> GroundTruth:
    habitat = Path(habitat)
    ply_path, info_path = habitat / "mesh_semantic.ply", habitat / "info_semantic.json"
    for path in (ply_path, info_path):
        if not path.is_file():
            raise InvalidInput(f"{path} does not exist (expected a Replica habitat folder)")
    ply = _read_ply(ply_path)
    vertices, faces = ply["vertex"].data, ply["face"].data
    xyz = np.stack([vertices["x"], vertices["y"], vertices["z"]], axis=1).astype(np.float64)
    object_id = _face_object_per_vertex(faces, len(xyz))

    info = json.loads(info_path.read_text())
    class_ids = {int(c["id"]): str(c["name"]) for c in info["classes"]}
    names = list(dict.fromkeys(class_ids.values()))
    name_index = {name: i for i, name in enumerate(names)}
    class_of_object = {
        int(o["id"]): name_index[class_ids[int(o["class_id"])]]
        for o in info["objects"]
        if int(o["class_id"]) in class_ids
    }
    lookup = np.vectorize(lambda oid: class_of_object.get(int(oid), -1), otypes=[np.int64])
    unique_objects, inverse = np.unique(object_id, return_inverse=True)
    class_index = lookup(unique_objects)[inverse] if len(unique_objects) else np.zeros(0, np.int64)
    return GroundTruth(xyz, object_id, class_index.reshape(-1), names)
