"""The shared end-to-end scenario: upload the synthetic room, wait for ready, ask for each colour
with probe-color and check the top object against the ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ovsg.common import artifacts
from ovsg_client import OvsgClient
from tests.synthetic.scene import PROBE_COLORS, SyntheticScene, make_room_scene
from tests.synthetic.writers import make_archive, write_7scenes, write_replica

# The paper's segmentation (k=100 neighbours); a 2 cm voxel keeps every object face above
# min_segment_points. The evaluation tests compare the service with `ovsg study`, which runs "paper".
E2E_PARAMS = {"voxel_size": 0.02, "min_segment_points": 20, "segmenter": "paper"}


def build_archive(tmp_path: Path, layout: str = "replica", kind: str = "zip") -> tuple[SyntheticScene, Path]:
    scene = make_room_scene(n_frames=24, width=160, height=120, seed=0)
    root = tmp_path / f"room-{layout}"
    (write_replica if layout == "replica" else write_7scenes)(scene, root)
    suffix = {"zip": ".zip", "tar": ".tar", "tar.gz": ".tar.gz"}[kind]
    return scene, make_archive(root, tmp_path / f"room-{layout}{suffix}", kind)  # type: ignore[arg-type]


def majority_instance(scene: SyntheticScene, xyz: np.ndarray, segment: np.ndarray, object_id: int) -> int:
    ids = scene.instance_at(xyz[segment == object_id])
    ids = ids[ids > 0]
    return int(np.bincount(ids).argmax()) if len(ids) else 0


def upload_and_check_colours(
    client: OvsgClient, scene: SyntheticScene, archive: Path, params: dict | None = None
) -> str:
    """Runs the scenario and returns the scene id; every assertion names what went wrong."""
    created = client.upload(archive, name="synthetic-room", params=E2E_PARAMS if params is None else params)
    check_colours(client, scene, created["id"])
    return created["id"]


def check_colours(client: OvsgClient, scene: SyntheticScene, scene_id: str) -> dict:
    """Wait for the scene, check each colour's top object; returns the record."""
    record = client.wait(scene_id, timeout=300)
    assert record["status"] == "ready", f"scene did not become ready: {record}"
    stats = record["stats"]
    assert stats["n_segments"] >= 7 and stats["n_views"] > 0, stats
    # The rooms' cameras are tens of cm apart: every frame is a keyframe; the budget trims a few views.
    assert stats["n_frames_kept"] == stats["n_frames_total"] > 0, stats
    assert 0 < stats["n_views_encoded"] == stats["n_views"] < stats["n_views_considered"], stats
    assert all(
        stats[f"seconds_{stage}"] >= 0 for stage in ("loading", "mapping", "segmenting", "encoding")
    ), stats

    xyz, _, segment = artifacts.decode_ply(client.pointcloud(scene_id))
    for colour in PROBE_COLORS:
        results = client.query(scene_id, f"the {colour} object", top_k=3)["results"]
        assert results, f"no results for {colour}"
        top = results[0]
        truth = scene.object_by_color(colour).id
        got = majority_instance(scene, xyz, segment, top["id"])
        assert got == truth, f"'{colour}': top object {top} is instance {got}, expected {truth}"
        assert top["score"] > 0.5, f"'{colour}': weak top score {top['score']}"
    return record
