"""Reading Replica's habitat ground truth (mesh_semantic.ply + info_semantic.json)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from ovsg.common.errors import InvalidInput
from ovsg.evaluation.protocols import evaluate
from ovsg.evaluation.replica_gt import load_replica_gt
from tests.synthetic import make_room_scene, write_replica_habitat


def write_habitat(folder, faces: list[tuple[list[int], int]], n_vertices: int, info: dict) -> None:
    """Replica's layout: vertex x y z nx ny nz red green blue; face list uchar int + int object_id."""
    vertex = np.zeros(
        n_vertices,
        [("x", "f4"), ("y", "f4"), ("z", "f4"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
        + [("red", "u1"), ("green", "u1"), ("blue", "u1")],
    )
    vertex["x"] = np.arange(n_vertices)
    face = np.empty(len(faces), [("vertex_indices", "O"), ("object_id", "i4")])
    for i, (corners, object_id) in enumerate(faces):
        face[i] = (np.array(corners, np.int32), object_id)
    ply = PlyData(
        [
            PlyElement.describe(vertex, "vertex"),
            PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"}),
        ]
    )
    folder.mkdir(parents=True, exist_ok=True)
    ply.write(str(folder / "mesh_semantic.ply"))
    (folder / "info_semantic.json").write_text(json.dumps(info))


def test_vertices_take_the_class_of_their_first_face(tmp_path):
    info = {
        "classes": [{"id": 1, "name": "chair"}, {"id": 2, "name": "table"}],
        "objects": [{"id": 10, "class_id": 1}, {"id": 11, "class_id": 2}, {"id": 12, "class_id": 7}],
    }
    # A quad and a triangle sharing vertices 2 and 3; object 99 is unknown, 12 has an unknown class;
    # vertex 7 is in no face.
    faces = [([0, 1, 2, 3], 10), ([2, 3, 4], 11), ([5, 5, 4], 99), ([6, 6, 6], 12)]
    write_habitat(tmp_path / "habitat", faces, 8, info)
    gt = load_replica_gt(tmp_path / "habitat")
    assert gt.class_names == ["chair", "table"]
    assert gt.object_id.tolist() == [10, 10, 10, 10, 11, 99, 12, -1]
    assert gt.class_index.tolist() == [0, 0, 0, 0, 1, -1, -1, -1]
    assert gt.xyz.shape == (8, 3) and gt.xyz[:, 0].tolist() == list(range(8))


def test_missing_files_are_reported(tmp_path):
    with pytest.raises(InvalidInput, match="mesh_semantic.ply does not exist"):
        load_replica_gt(tmp_path)


def test_synthetic_scene_scored_against_itself_is_perfect(tmp_path):
    scene = make_room_scene(n_frames=2, edge=0.2)
    habitat = write_replica_habitat(scene, tmp_path)
    gt = load_replica_gt(habitat)
    assert len(gt.xyz) > 100 and (gt.class_index >= 0).all()
    labels = {obj.id: obj.class_name for obj in scene.objects}
    s = evaluate(gt, gt.xyz, gt.object_id, labels, "conceptgraphs")
    assert (s.miou, s.fmiou, s.macc) == (1.0, 1.0, 1.0)
    # Room corners are vertices of two or three structure meshes at once: there the nearest point
    # may be the other mesh's, so only wall, floor and ceiling fall short of 1.
    s = evaluate(gt, gt.xyz, gt.object_id, labels, "paper")
    assert {c.name for c in s.classes if c.iou < 1} <= {"wall", "floor", "ceiling"} and s.miou > 0.9
    # HOV-SG ignores the structure classes, but their points still vote near the furniture.
    s = evaluate(gt, gt.xyz, gt.object_id, labels, "hovsg")
    assert {c.name for c in s.classes} == {"bed", "lamp", "sofa", "cabinet", "table", "chair"}
    # Swapping two object labels costs exactly those two classes.
    table, chair = (next(o for o in scene.objects if o.class_name == c) for c in ("table", "chair"))
    swapped = {**labels, table.id: "chair", chair.id: "table"}
    s = evaluate(gt, gt.xyz, gt.object_id, swapped, "conceptgraphs")
    assert {c.name: c.iou for c in s.classes if c.iou < 1} == {"chair": 0.0, "table": 0.0}
