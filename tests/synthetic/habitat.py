"""Replica's own ground-truth files for a SyntheticScene: habitat/mesh_semantic.ply + info_semantic.json.

Format as in the Replica dataset's habitat export (read by Replica evaluation code with plyfile):
binary PLY, vertex x y z + red green blue, face `vertex_indices` (list uchar int) and per-face int
`object_id`; info_semantic.json {"classes": [{id, name}], "objects": [{id, class_id, class_name}]}.
The mesh is the one the frames are rendered from (tessellated to ~4 cm edges), so its vertices serve
as a ground-truth point set. open3d cannot write per-face properties, hence the hand-written PLY.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .scene import SyntheticScene

_VERTEX = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")])
_FACE = np.dtype([("n", "u1"), ("vertex_indices", "<i4", (3,)), ("object_id", "<i4")])
_HEADER = """ply
format binary_little_endian 1.0
element vertex {n_vertices}
property float x
property float y
property float z
property uchar red
property uchar green
property uchar blue
element face {n_faces}
property list uchar int vertex_indices
property int object_id
end_header
"""


def write_replica_habitat(scene: SyntheticScene, out_dir: Path) -> Path:
    """Write out_dir/habitat/{mesh_semantic.ply, info_semantic.json}; returns the habitat folder."""
    habitat = Path(out_dir) / "habitat"
    habitat.mkdir(parents=True, exist_ok=True)
    vertex_parts, face_parts, offset = [], [], 0
    for obj in scene.objects:
        xyz, triangles = np.asarray(obj.mesh.vertices), np.asarray(obj.mesh.triangles)
        vertices = np.zeros(len(xyz), _VERTEX)
        for axis, name in enumerate("xyz"):
            vertices[name] = xyz[:, axis]
        for channel, name in enumerate(("red", "green", "blue")):
            vertices[name] = obj.color[channel]
        faces = np.zeros(len(triangles), _FACE)
        faces["n"], faces["vertex_indices"], faces["object_id"] = 3, triangles + offset, obj.id
        vertex_parts.append(vertices)
        face_parts.append(faces)
        offset += len(xyz)
    vertices, faces = np.concatenate(vertex_parts), np.concatenate(face_parts)
    header = _HEADER.format(n_vertices=len(vertices), n_faces=len(faces))
    with open(habitat / "mesh_semantic.ply", "wb") as ply:
        ply.write(header.encode("ascii"))
        ply.write(vertices.tobytes())
        ply.write(faces.tobytes())

    class_ids = {name: i + 1 for i, name in enumerate(dict.fromkeys(obj.class_name for obj in scene.objects))}
    info = {
        "classes": [{"id": cid, "name": name} for name, cid in class_ids.items()],
        "objects": [
            {"id": obj.id, "class_id": class_ids[obj.class_name], "class_name": obj.class_name}
            for obj in scene.objects
        ],
    }
    (habitat / "info_semantic.json").write_text(json.dumps(info, indent=1))
    return habitat
