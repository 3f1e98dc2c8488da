"""`ovsg eval` against the real REST API (uvicorn on a free port) serving a scene that the real
selection service labelled from probe-encoded crops, scored against a Replica habitat folder."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from plyfile import PlyData, PlyElement

from ovsg.common import artifacts
from ovsg.common.interfaces import ObjectGeometry, ViewRef
from ovsg.common.jobs import LocalJobQueue
from ovsg.common.schemas import SceneRecord, SceneStatus
from ovsg.common.settings import Settings
from ovsg.common.store import LocalStore
from ovsg.encoder.service import EncoderService
from ovsg.evaluation import cli as evaluation_cli
from ovsg.query.app import create_app
from ovsg.selection.service import SelectionService
from tests.servers import http_server

CLUSTERS = {1: ("red", 0.0), 2: ("blue", 5.0), 3: ("green", 10.0)}  # object id: GT class, x of its points


def cluster_points() -> tuple[np.ndarray, np.ndarray]:
    """Four points per object, 10 cm apart along x."""
    xyz, ids = [], []
    for oid, (_, x0) in CLUSTERS.items():
        for i in range(4):
            xyz.append([x0 + 0.1 * i, 0.0, 0.0])
            ids.append(oid)
    return np.array(xyz, np.float32), np.array(ids, np.int32)


def write_habitat(folder) -> None:
    xyz, ids = cluster_points()
    vertex = np.zeros(len(xyz), [("x", "f4"), ("y", "f4"), ("z", "f4")])
    vertex["x"], vertex["y"], vertex["z"] = xyz.T
    face = np.empty(len(CLUSTERS), [("vertex_indices", "i4", (4,)), ("object_id", "i4")])
    for row, oid in enumerate(CLUSTERS):
        face[row] = (np.flatnonzero(ids == oid), oid)
    faces = PlyElement.describe(face, "face", len_types={"vertex_indices": "u1"})
    folder.mkdir()
    PlyData([PlyElement.describe(vertex, "vertex"), faces]).write(str(folder / "mesh_semantic.ply"))
    info = {
        "classes": [{"id": 10 + oid, "name": name} for oid, (name, _) in CLUSTERS.items()],
        "objects": [{"id": oid, "class_id": 10 + oid} for oid in CLUSTERS],
    }
    (folder / "info_semantic.json").write_text(json.dumps(info))


@pytest.fixture
def ready_scene(tmp_path):
    """Objects 1 (red crop), 2 (blue), 3 (blue: mislabelled), 4 (no view, no GT points)."""
    store = LocalStore(tmp_path / "store")
    with EncoderService("probe-color") as probe:
        selection = SelectionService(store, probe)
        store.put_scene(SceneRecord(id="evalscene", status=SceneStatus.running))
        selection.begin_scene("evalscene", [], [])
        crops = np.zeros((3, 64, 64, 3), np.uint8)
        crops[0], crops[1], crops[2] = (230, 20, 20), (20, 20, 230), (20, 20, 230)
        views = [ViewRef(oid, 0, (0.0, 0.0, 10.0, 10.0)) for oid in (1, 2, 3)]
        selection.add_views("evalscene", views, probe.encode_images(crops))
        geometry = [ObjectGeometry(oid, 4, (0, 0, 0), (0, 0, 0), (1, 1, 1)) for oid in (1, 2, 3, 4)]
        selection.finalize_scene("evalscene", geometry)
        xyz, ids = cluster_points()
        xyz, ids = np.vstack([xyz, [[20.0, 0, 0]]]).astype(np.float32), np.append(ids, 4)
        cloud = artifacts.encode_ply(xyz, np.zeros((len(xyz), 3), np.uint8), ids)
        store.put_artifacts("evalscene", {artifacts.POINTCLOUD: cloud})
        store.put_scene(SceneRecord(id="evalscene", status=SceneStatus.ready))
        app = create_app(store, LocalJobQueue(), probe, Settings(data_dir=tmp_path / "data", api_keys=""))
        with http_server(app) as url:
            yield url
    store.close()


def run_eval(argv: list[str]) -> int:
    parser = argparse.ArgumentParser()
    evaluation_cli.register(parser.add_subparsers())
    args = parser.parse_args(argv)
    return args.func(args)


def test_eval_scores_the_served_scene(ready_scene, tmp_path, capsys):
    write_habitat(tmp_path / "habitat")
    out = tmp_path / "scores.json"
    argv = ["eval", "evalscene", "--server", ready_scene, "--gt", str(tmp_path / "habitat")]
    assert (
        run_eval([*argv, "--protocol", "conceptgraphs", "--labels", "red,green,blue", "--json", str(out)])
        == 0
    )
    scores = json.loads(out.read_text())
    # red right; blue TP 4 + FP 4 (object 3); green never predicted. Object 4 has no view: not a
    # prediction, and it has no ground-truth points anyway.
    assert scores["miou"] == pytest.approx((1 + 0.5 + 0) / 3)
    assert scores["macc"] == pytest.approx((1 + 0.5 + 0) / 3)
    assert scores["fmiou"] == pytest.approx((4 * 1 + 4 * 0.5 + 4 * 0) / 12)
    assert {c["name"]: c["fp"] for c in scores["classes"]} == {"blue": 4, "green": 0, "red": 0}
    assert "mIOU 0.5000" in capsys.readouterr().out

    labels_file = tmp_path / "labels.txt"
    labels_file.write_text("# probe colours\nred\nyellow\n")
    assert run_eval([*argv, "--labels", str(labels_file), "--json", str(out)]) == 0
    scores = json.loads(out.read_text())
    # Objects 2 and 3 now score 0 with both labels and take the first: red everywhere.
    assert scores["n_labels"] == 2 and scores["protocol"] == "paper"
    counts = {c["name"]: (c["tp"], c["fp"]) for c in scores["classes"]}
    assert counts == {"red": (4, 8), "blue": (0, 0), "green": (0, 0)}


def test_eval_reports_http_errors(ready_scene, tmp_path, capsys):
    write_habitat(tmp_path / "habitat")
    rc = run_eval(["eval", "nosuchscene", "--server", ready_scene, "--gt", str(tmp_path / "habitat")])
    assert rc == 1 and "404" in capsys.readouterr().err
