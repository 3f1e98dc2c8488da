"""Selection restarts and replicas with real processes: two selection replicas serve one cluster
(each scene on the replica it hashes to); the replica holding a scene is killed mid-encoding and
started again at once, or stopped and started seconds later, and the scene still ends ready with
the right objects: the pipeline sends its views again (record stats: selection_restarts)."""

from __future__ import annotations

import time

import pytest

from ovsg.common.selection_client import pick_replica

from .cluster import running_cluster, selection_process
from .scene_checks import E2E_PARAMS, build_archive, check_colours

pytestmark = [pytest.mark.slow, pytest.mark.redis]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    # One crop per encoder call, one call at a time: encoding lasts long enough to restart in.
    slow = {"OVSG_ENCODE_BATCH": "1", "OVSG_ENCODE_IN_FLIGHT": "1"}
    tmp = tmp_path_factory.mktemp("selection")
    with running_cluster(tmp, "probe-color", 1, env_overrides=slow, n_selection=2) as c:
        yield c


def wait_until_held(client, holder, scene_id: str, timeout: float = 120.0) -> None:
    """Until the replica has begun the scene and views are arriving (encoding progress moved)."""
    deadline = time.monotonic() + timeout
    while not (
        f"scene {scene_id} begun" in holder.log() and client.get_scene(scene_id).get("progress", 0) > 0.6
    ):
        assert time.monotonic() < deadline, "the scene never reached its replica"
        time.sleep(0.05)


@pytest.mark.parametrize("pause_s", [0.0, 3.0], ids=["kill-and-start-at-once", "stopped-for-3s"])
def test_the_replica_holding_a_scene_restarts_mid_encoding(cluster, tmp_path, pause_s: float) -> None:
    scene, archive = build_archive(tmp_path, "replica", "zip")
    scene_id = cluster.client.upload(archive, name="restarted", params=E2E_PARAMS)["id"]
    index = cluster.selection_addresses.index(pick_replica(scene_id, cluster.selection_addresses))
    holder = cluster.selections[index]
    wait_until_held(cluster.client, holder, scene_id)
    if pause_s:
        holder.stop()  # SIGTERM: drains, then exits
        time.sleep(pause_s)  # the worker's calls wait for the replica meanwhile
    else:
        holder.kill()
    port = int(cluster.selection_addresses[index].rsplit(":", 1)[1])
    cluster.selections[index] = selection_process(cluster.tmp, cluster.env, index, port)
    record = check_colours(cluster.client, scene, scene_id)
    assert record["stats"]["selection_restarts"] == 1, record["stats"]
    # The other replica never saw the scene: its calls all went to the one it hashes to.
    other = cluster.selections[1 - index]
    assert f"scene {scene_id} begun" not in other.log()
    cluster.client.delete_scene(scene_id)


def test_two_replicas_serve_scenes_side_by_side(cluster, tmp_path) -> None:
    scene, archive = build_archive(tmp_path, "replica", "zip")
    ids = [cluster.client.upload(archive, name=f"room{i}", params=E2E_PARAMS)["id"] for i in range(2)]
    for scene_id in ids:
        record = check_colours(cluster.client, scene, scene_id)
        assert "selection_restarts" not in record["stats"]
        index = cluster.selection_addresses.index(pick_replica(scene_id, cluster.selection_addresses))
        assert f"scene {scene_id} begun" in cluster.selections[index].log()
        assert f"scene {scene_id} begun" not in cluster.selections[1 - index].log()
        cluster.client.delete_scene(scene_id)
