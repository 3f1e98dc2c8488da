"""Search across scenes (POST /v1/query, gRPC Query.SearchAll, OvsgClient.query_scenes, `ovsg ask
--all`) over real HTTP and gRPC servers, against LocalStore (as in `ovsg serve`) and Redis.

Scenes are written through the store as selection writes them (probe features of coloured crops,
tests/integration/test_query_api.py): "red" scores 1.0 for object 3 and ~0.6 for object 12.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

import grpc
import numpy as np
import pytest

from ovsg.cli import main as ovsg_main
from ovsg.common import artifacts
from ovsg.common.schemas import SceneStatus
from ovsg.query.grpc_server import create_server
from ovsg.v1 import query_pb2, query_pb2_grpc
from ovsg_client import OvsgClient
from tests.integration import test_query_api as query_api
from tests.integration.test_query_api import Harness, assert_error

# The query API harness over both backends (LocalStore as in `ovsg serve`, and Redis).
encoder, backend, serve, api = query_api.encoder, query_api.backend, query_api.serve, query_api.api


@contextmanager
def change_delivered(api: Harness) -> Iterator[None]:
    """The block writes the store; wait until its change feed has told the query app (at once for
    a LocalStore, through Redis pub/sub otherwise)."""
    feed = api.store.changes()
    before = feed.delivered
    yield
    deadline = time.monotonic() + 10
    while feed.delivered == before:
        assert time.monotonic() < deadline, "the change feed delivered nothing"
        time.sleep(0.005)


def ranked(results: list[dict]) -> list[tuple[str, int]]:
    return [(r["scene_id"], r["id"]) for r in results]


def query_all(api: Harness, **body) -> list[dict]:  # type: ignore[no-untyped-def]
    response = api.http.post("/v1/query", json={"text": "red", **body})
    assert response.status_code == 200, response.text
    return response.json()["results"]


def test_ranks_objects_across_the_listed_scenes(api: Harness) -> None:
    a, b = api.ready_scene(), api.ready_scene()
    results = query_all(api, top_k=4, scenes=[a, b])
    assert sorted(ranked(results)[:2]) == sorted([(a, 3), (b, 3)])  # the red objects, score 1
    assert sorted(ranked(results)[2:]) == sorted([(a, 12), (b, 12)])
    per_scene = {
        r["id"]: r for r in api.http.post(f"/v1/scenes/{a}/query", json={"text": "red"}).json()["results"]
    }
    for hit in results:  # the same cosine and the same object fields as a per-scene query
        assert hit == {**per_scene[hit["id"]], "scene_id": hit["scene_id"]}
    assert query_all(api, top_k=4, scenes=[a], filters={"min_score": 0.1}) == [
        {**per_scene[3], "scene_id": a},
        {**per_scene[12], "scene_id": a},
    ]
    # Without a list: every ready scene (others' scenes in a shared store may rank too).
    everything = ranked(query_all(api, top_k=1000))
    assert {(a, 3), (b, 3), (a, 12), (b, 12)} <= set(everything)


def test_bad_cross_scene_queries_name_the_problem(api: Harness) -> None:
    a = api.ready_scene()
    running = api.ready_scene(status=SceneStatus.running)
    for body, status, code, word in [
        ({"scenes": [running]}, 409, "conflict", "running"),
        ({"scenes": [a, "0" * 32]}, 404, "not_found", "0" * 32),
        ({"scenes": ["Bad Id"]}, 400, "invalid_input", "invalid scene id"),
        ({"scenes": []}, 400, "invalid_input", "scenes"),
        ({"filters": {"min_score": 2}}, 400, "invalid_input", "min_score"),
        ({"filters": {"label": "x"}}, 400, "invalid_input", "label"),
        ({"top_k": 0}, 400, "invalid_input", "top_k"),
        ({"tenant": "x"}, 400, "invalid_input", "tenant"),
    ]:
        response = api.http.post("/v1/query", json={"text": "red", **body})
        assert_error(response, status, code, word)


def test_deleted_and_rewritten_scenes_leave_the_index(api: Harness) -> None:
    a, b = api.ready_scene(), api.ready_scene()
    assert {s for s, _ in ranked(query_all(api, top_k=10, scenes=[a, b]))} == {a, b}
    index = api.app.state.query.searcher.index
    assert {a, b} <= set(index.current().versions())
    with change_delivered(api):
        assert api.http.delete(f"/v1/scenes/{a}").status_code == 204
    assert a not in index.current().versions()  # removed from the vector index
    assert a not in {s for s, _ in ranked(query_all(api, top_k=1000))}
    # Re-ingested: while it runs it is not searchable; once ready, its new features are.
    with change_delivered(api):
        api.store.update_scene(b, status=SceneStatus.running)
    assert b not in index.current().versions()
    blue_everywhere = np.tile(
        api.encoder.encode_images(np.full((1, 64, 64, 3), (20, 20, 220), np.uint8)), (5, 1)
    )
    api.store.put_artifacts(b, {artifacts.FEATURES: artifacts.encode_matrix(blue_everywhere)})
    with change_delivered(api):
        api.store.update_scene(b, status=SceneStatus.ready)
    results = query_all(api, top_k=5, scenes=[b])
    assert [r["score"] for r in results] == pytest.approx([0.0] * 5, abs=1e-6)  # nothing red any more
    blue = api.http.post("/v1/query", json={"text": "blue", "top_k": 1, "scenes": [b]}).json()["results"]
    assert blue[0]["score"] == pytest.approx(1.0)


def test_grpc_client_and_cli_rank_like_rest(api: Harness, capsys) -> None:
    a, b = api.ready_scene(), api.ready_scene()
    rest = query_all(api, top_k=3, scenes=[a, b])
    server = create_server(api.app.state.query.searcher, "127.0.0.1:0").start()
    try:
        with grpc.insecure_channel(f"127.0.0.1:{server.port}") as channel:
            stub = query_pb2_grpc.QueryStub(channel)
            reply = stub.SearchAll(
                query_pb2.SearchAllRequest(text="red", top_k=3, scene_ids=[a, b]), timeout=30
            )
            with pytest.raises(grpc.RpcError) as err:
                stub.SearchAll(query_pb2.SearchAllRequest(text="red", scene_ids=["0" * 32]), timeout=30)
            assert err.value.code() is grpc.StatusCode.NOT_FOUND
            weak = stub.SearchAll(
                query_pb2.SearchAllRequest(text="red", top_k=10, scene_ids=[a], min_score=0.1), timeout=30
            )
    finally:
        server.stop(grace_s=1)
    assert [(h.scene_id, h.object_id) for h in reply.results] == ranked(rest)
    assert [h.score for h in reply.results] == pytest.approx([r["score"] for r in rest])
    assert [h.object_id for h in weak.results] == [3, 12]

    with OvsgClient(api.url) as client:
        assert client.query_scenes("red", top_k=3, scenes=[a, b])["results"] == rest
        assert ranked(client.query_scenes("red", top_k=10, scenes=[a], min_score=0.1)["results"]) == [
            (a, 3),
            (a, 12),
        ]

    assert ovsg_main(["ask", "--all", "red", "--scene", a, "--top-k", "2", "--server", api.url]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["rank", "scene", "id", "label", "score", "n_points", "centroid"]
    assert lines[1].split()[:5] == ["1", a, "3", "red", "1.0000"] and len(lines) == 3
    assert ovsg_main(["ask", "red", "--server", api.url]) == 2  # a scene id, or --all


def test_a_scene_of_another_model_is_left_out_not_an_error(api: Harness) -> None:
    """A store that outlived a model change: scenes with features of another dimension are not
    searchable across scenes (and say so when asked for by id); the rest answer as before."""
    other = api.ready_scene()
    with change_delivered(api):  # the same scene, now with 512-d features (another model's)
        api.store.put_artifacts(other, {artifacts.FEATURES: artifacts.encode_matrix(np.ones((5, 512)))})
        api.store.update_scene(other)
    mine = api.ready_scene()
    assert {(mine, 3), (mine, 12)} <= set(ranked(query_all(api, top_k=1000)))
    assert other not in {scene for scene, _ in ranked(query_all(api, top_k=1000))}
    response = api.http.post("/v1/query", json={"text": "red", "scenes": [other]})
    assert_error(response, 409, "conflict", "another dimension")
