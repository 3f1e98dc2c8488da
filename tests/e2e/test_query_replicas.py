"""Two real `ovsg query` processes over one Redis: a delete or a re-ingest written through one (or
by any writer) is never answered from the other's memory, per scene and across scenes. And
`ovsg query --workers 2` runs two worker processes that each serve REST and gRPC."""

from __future__ import annotations

import re
import time
import uuid

import grpc
import httpx
import numpy as np
import pytest

from ovsg.common import artifacts
from ovsg.common.schemas import ObjectNode, SceneRecord, SceneStatus
from ovsg.common.store import RedisStore
from ovsg.encoder.probe import ProbeColorModel
from ovsg.v1 import query_pb2, query_pb2_grpc
from tests.conftest import TEST_REDIS_URL, free_port
from tests.procs import ServiceProcess

pytestmark = [pytest.mark.slow, pytest.mark.redis]

RED, BLUE = (220, 20, 20), (20, 20, 220)


def write_scene(store: RedisStore, scene_id: str, colour: tuple[int, int, int]) -> None:
    """One object of ``colour``, written as ingestion and selection write a scene."""
    crop = np.full((1, 64, 64, 3), colour, np.uint8)
    features = ProbeColorModel().encode_images(crop)
    node = ObjectNode(id=0, label="thing", label_score=1.0, n_points=10, centroid=[0, 0, 0],
                      aabb_min=[0, 0, 0], aabb_max=[1, 1, 1], best_view=None, entropy=None)  # fmt: skip
    if store.get_scene(scene_id) is None:
        store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    else:
        store.delete_artifacts(scene_id)
        store.update_scene(scene_id, status=SceneStatus.running)
    store.put_artifacts(
        scene_id,
        {
            artifacts.OBJECTS: artifacts.encode_objects([node]),
            artifacts.FEATURES: artifacts.encode_matrix(features),
        },
    )
    store.update_scene(scene_id, status=SceneStatus.ready, progress=1.0)


def changes_seen(url: str) -> float:
    text = httpx.get(f"{url}/metrics", timeout=10).text
    return float(re.search(r"^ovsg_query_scene_changes_total (\S+)$", text, re.M).group(1))  # type: ignore[union-attr]


def wait_for_changes(url: str, at_least: float) -> None:
    """Until the process's change feed has delivered ``at_least`` changes (its own counter)."""
    deadline = time.monotonic() + 30
    while changes_seen(url) < at_least:
        assert time.monotonic() < deadline, f"{url} never heard of the change"
        time.sleep(0.02)


REINGEST_WRITES = 4  # write_scene on an existing scene: delete artifacts, running, artifacts, ready


@pytest.fixture(scope="module")
def replicas(tmp_path_factory):
    """An encoder, replica A with two workers (REST and gRPC on each) and replica B with one."""
    tmp = tmp_path_factory.mktemp("replicas")
    enc_port = free_port()
    env = {
        "OVSG_REDIS_URL": TEST_REDIS_URL,
        "OVSG_ENCODER_ADDR": f"127.0.0.1:{enc_port}",
        "OVSG_DATA_DIR": str(tmp),
    }
    procs = [
        ServiceProcess("encoder", ["encoder", "--model", "probe-color", "--port", str(enc_port)], tmp, env)
    ]
    procs[0].start().wait_grpc(f"127.0.0.1:{enc_port}")
    replicas = []
    try:
        for name, workers in (("query-a", 2), ("query-b", 1)):
            port, grpc_port = free_port(), free_port()
            args = ["query", "--port", str(port), "--grpc-port", str(grpc_port), "--workers", str(workers)]
            procs.append(ServiceProcess(name, args, tmp, env).start())
            procs[-1].wait_http(f"http://127.0.0.1:{port}/readyz")
            replicas.append((f"http://127.0.0.1:{port}", f"127.0.0.1:{grpc_port}", procs[-1]))
        yield replicas
    finally:
        for proc in reversed(procs):
            proc.stop()


def test_delete_and_reingest_are_never_answered_from_another_replicas_memory(replicas) -> None:
    (a, _, _), (b, _, _) = replicas
    store = RedisStore(TEST_REDIS_URL)
    scene_id = uuid.uuid4().hex
    try:
        write_scene(store, scene_id, RED)
        red = {"text": "red", "top_k": 1}
        across = {**red, "scenes": [scene_id]}
        assert httpx.post(f"{b}/v1/scenes/{scene_id}/query", json=red).json()["results"][0]["score"] == 1.0
        assert httpx.post(f"{b}/v1/query", json=across).json()["results"][0]["scene_id"] == scene_id
        assert httpx.post(f"{b}/v1/scenes/{scene_id}/query", json=red).status_code == 200  # now from memory

        # Re-ingested by a writer outside both replicas: now blue.
        seen = changes_seen(b)
        write_scene(store, scene_id, BLUE)
        wait_for_changes(b, seen + REINGEST_WRITES)
        for path, body in ((f"/v1/scenes/{scene_id}/query", red), ("/v1/query", across)):
            assert httpx.post(f"{b}{path}", json=body).json()["results"][0]["score"] == pytest.approx(0.0)

        # Deleted through replica A: B answers 404, per scene and across scenes.
        seen = changes_seen(b)
        assert httpx.delete(f"{a}/v1/scenes/{scene_id}").status_code == 204
        wait_for_changes(b, seen + 1)
        assert httpx.post(f"{b}/v1/scenes/{scene_id}/query", json=red).status_code == 404
        assert httpx.post(f"{b}/v1/query", json=across).status_code == 404
        everything = httpx.post(f"{b}/v1/query", json={"text": "red", "top_k": 1000}).json()["results"]
        assert scene_id not in {hit["scene_id"] for hit in everything}
    finally:
        store.delete_scene(scene_id)
        store.close()


def test_two_workers_each_serve_rest_and_grpc(replicas) -> None:
    url, grpc_target, proc = replicas[0]
    deadline = time.monotonic() + 60
    while proc.log().count("Application startup complete") < 2:  # each worker built its own app
        assert time.monotonic() < deadline, proc.log()
        time.sleep(0.1)
    assert len(set(re.findall(r"Started server process \[(\d+)\]", proc.log()))) == 2
    store = RedisStore(TEST_REDIS_URL)
    scene_id = uuid.uuid4().hex
    try:
        write_scene(store, scene_id, RED)
        for _ in range(20):  # whichever worker answers, it has the scene
            response = httpx.post(f"{url}/v1/scenes/{scene_id}/query", json={"text": "red"})
            assert response.json()["results"][0]["score"] == 1.0
        with grpc.insecure_channel(grpc_target) as channel:
            reply = query_pb2_grpc.QueryStub(channel).SearchAll(
                query_pb2.SearchAllRequest(text="red", top_k=1, scene_ids=[scene_id]), timeout=30
            )
        assert (reply.results[0].scene_id, reply.results[0].score) == (scene_id, pytest.approx(1.0))
    finally:
        store.delete_scene(scene_id)
        store.close()
