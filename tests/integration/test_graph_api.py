"""GET /graph, gRPC Query.Graph, relational and image queries over real HTTP and gRPC servers.

The scene is the hand-made room of tests.synthetic.tabletop, written through the store the way
ingestion writes it: its points and segments as the PLY, the edges that ovsg.core.relations finds in
them as graph.json, and per object the probe embedding of a crop in the object's colour.
"""

from __future__ import annotations

import functools
import io
import uuid

import grpc
import numpy as np
import pytest
from PIL import Image

from ovsg.common import artifacts
from ovsg.common.schemas import GraphEdge, ObjectNode, SceneGraphEdges, SceneRecord, SceneStatus
from ovsg.core.relations import RelationParams, params_dict, scene_relations
from ovsg.query.grpc_server import create_server
from ovsg.v1 import query_pb2, query_pb2_grpc
from tests.integration import test_query_api as query_api
from tests.integration.test_query_api import Harness, assert_error
from tests.synthetic.tabletop import NAMES, cloud

# The query API harness of test_query_api: both backends, the probe encoder, real HTTP.
backend, encoder, serve, api = query_api.backend, query_api.encoder, query_api.serve, query_api.api

# Object ids are row + 100, so a row/id mix-up shows.
ID = {name: 100 + row for row, name in enumerate(NAMES)}
COLOUR = {
    "ball": (220, 20, 20),  # red
    "table": (20, 200, 20),  # green
    "box": (20, 20, 220),  # blue
    "chair": (230, 220, 20),  # yellow
    "cube": (200, 20, 200),  # magenta
    "bin": (20, 200, 200),  # cyan
}
GREY = (128, 128, 128)


def png(colour: tuple[int, int, int], size: tuple[int, int] = (90, 60)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", size, colour).save(buf, format="PNG")
    return buf.getvalue()


@functools.cache
def room() -> tuple[np.ndarray, np.ndarray, np.ndarray, SceneGraphEdges]:
    """(points, rows, segment ids, graph), computed once for the module."""
    points, rows = cloud()
    segment = (rows + 100).astype(np.int32)
    edges = scene_relations(points, segment, np.array([0.0, 0.0, 1.0]))
    graph = SceneGraphEdges(
        up=[0.0, 0.0, 1.0],
        up_source="planes",
        params=params_dict(RelationParams()),
        edges=[GraphEdge(**e.__dict__) for e in edges],
    )
    return points, rows, segment, graph


def room_scene(api: Harness, with_graph: bool = True) -> str:
    scene_id = uuid.uuid4().hex
    api.created.append(scene_id)
    api.store.put_scene(SceneRecord(id=scene_id, name="tabletop", status=SceneStatus.running))
    points, rows, segment, graph = room()
    crops = np.stack([np.full((64, 64, 3), COLOUR.get(name, GREY), np.uint8) for name in NAMES])
    objects = []
    for row, name in enumerate(NAMES):
        pts = points[rows == row]
        objects.append(
            ObjectNode(
                id=ID[name],
                label=name,
                label_score=0.5,
                n_points=len(pts),
                centroid=pts.mean(0).tolist(),
                aabb_min=pts.min(0).tolist(),
                aabb_max=pts.max(0).tolist(),
                best_view=None,
                entropy=None,
            )
        )
    blobs = {
        artifacts.OBJECTS: artifacts.encode_objects(objects),
        artifacts.FEATURES: artifacts.encode_matrix(api.encoder.encode_images(crops)),
        artifacts.POINTCLOUD: artifacts.encode_ply(points, np.full((len(points), 3), 128, np.uint8), segment),
    }
    if with_graph:
        blobs[artifacts.GRAPH] = artifacts.encode_graph(graph)
    api.store.put_artifacts(scene_id, blobs)
    api.store.update_scene(scene_id, status=SceneStatus.ready, progress=1.0)
    return scene_id


def edge_set(edges: list[dict]) -> set[tuple[int, str, int]]:
    return {(e["source"], e["relation"], e["target"]) for e in edges}


def test_graph_has_the_objects_as_nodes_and_the_known_relations(api: Harness) -> None:
    scene_id = room_scene(api)
    response = api.http.get(f"/v1/scenes/{scene_id}/graph")
    assert response.status_code == 200, response.text
    graph = response.json()
    assert [n["id"] for n in graph["nodes"]] == [ID[name] for name in NAMES]
    assert graph["nodes"] == api.http.get(f"/v1/scenes/{scene_id}/objects").json()
    got = edge_set(graph["edges"])
    assert (ID["ball"], "on", ID["table"]) in got
    assert (ID["table"], "under", ID["ball"]) in got
    assert (ID["cube"], "inside", ID["bin"]) in got
    assert (ID["wall"], "next_to", ID["box"]) in got  # symmetric: source < target
    assert all(set(e) == {"source", "target", "relation", "distance"} for e in graph["edges"])
    assert graph["up"] == [0.0, 0.0, 1.0] and graph["up_source"] == "planes"


def test_graph_errors(api: Harness) -> None:
    assert_error(api.http.get(f"/v1/scenes/{uuid.uuid4().hex}/graph"), 404, "not_found")
    queued = uuid.uuid4().hex
    api.created.append(queued)
    api.store.put_scene(SceneRecord(id=queued))
    assert_error(api.http.get(f"/v1/scenes/{queued}/graph"), 409, "conflict", "queued")
    old = room_scene(api, with_graph=False)
    assert_error(api.http.get(f"/v1/scenes/{old}/graph"), 409, "conflict", "without a graph")


def test_grpc_graph_matches_rest(api: Harness) -> None:
    scene_id = room_scene(api)
    rest = api.http.get(f"/v1/scenes/{scene_id}/graph").json()
    server = create_server(api.app.state.query.searcher, "127.0.0.1:0").start()
    port = server.port
    try:
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub = query_pb2_grpc.QueryStub(channel)
            reply = stub.Graph(query_pb2.GraphRequest(scene_id=scene_id), timeout=10)
            with pytest.raises(grpc.RpcError) as err:
                stub.Graph(query_pb2.GraphRequest(scene_id=uuid.uuid4().hex), timeout=10)
            assert err.value.code() is grpc.StatusCode.NOT_FOUND
    finally:
        server.stop(0)
    assert [n.object_id for n in reply.nodes] == [n["id"] for n in rest["nodes"]]
    assert [n.label for n in reply.nodes] == [n["label"] for n in rest["nodes"]]
    assert [(e.source, e.relation, e.target) for e in reply.edges] == [
        (e["source"], e["relation"], e["target"]) for e in rest["edges"]
    ]
    assert [e.distance for e in reply.edges] == pytest.approx(
        [e["distance"] for e in rest["edges"]], abs=1e-6
    )
    assert list(reply.up) == rest["up"] and reply.up_source == "planes"


def ask(api: Harness, scene_id: str, body: dict) -> list[dict]:
    response = api.http.post(f"/v1/scenes/{scene_id}/query", json=body)
    assert response.status_code == 200, response.text
    return response.json()["results"]


def test_relational_query_returns_objects_in_the_relation_with_their_anchor(api: Harness) -> None:
    scene_id = room_scene(api)
    red_on_green = ask(api, scene_id, {"text": "red", "relation": {"type": "on", "text": "green"}})
    assert [r["id"] for r in red_on_green] == [ID["ball"]]
    hit = red_on_green[0]
    assert hit["relation"] == "on" and hit["score"] == pytest.approx(1.0, abs=1e-5)
    assert hit["anchor"]["id"] == ID["table"] and hit["anchor"]["score"] == pytest.approx(1.0, abs=1e-5)
    # The plain query ranks the ball first too, but without an anchor.
    assert "anchor" not in ask(api, scene_id, {"text": "red"})[0]

    assert ask(api, scene_id, {"text": "red", "relation": {"type": "on", "text": "blue"}}) == []
    inside = ask(api, scene_id, {"text": "magenta", "relation": {"type": "inside", "text": "cyan"}})
    assert [r["id"] for r in inside] == [ID["cube"]] and inside[0]["anchor"]["id"] == ID["bin"]
    # Symmetric relations are found from either end.
    near = ask(api, scene_id, {"text": "green", "relation": {"type": "near", "text": "yellow"}, "top_k": 1})
    assert [r["id"] for r in near] == [ID["table"]] and near[0]["anchor"]["id"] == ID["chair"]
    near = ask(api, scene_id, {"text": "yellow", "relation": {"type": "near", "text": "green"}, "top_k": 1})
    assert [r["id"] for r in near] == [ID["chair"]]


BAD_RELATIONAL = [
    ({"text": "red", "relation": {"type": "beside", "text": "green"}}, ["body.relation.type"]),
    ({"text": "red", "relation": {"type": "on", "text": " "}}, ["body.relation.text", "empty"]),
    ({"text": "red", "relation": {"type": "on"}}, ["body.relation.text"]),
    ({"text": ""}, ["body.text"]),
]


def test_bad_relational_queries_are_refused(api: Harness) -> None:
    scene_id = room_scene(api)
    for body, words in BAD_RELATIONAL:
        assert_error(api.http.post(f"/v1/scenes/{scene_id}/query", json=body), 400, "invalid_input", *words)


def test_image_query_ranks_the_object_of_that_colour_first(api: Harness) -> None:
    scene_id = room_scene(api)
    for name in ("box", "ball", "cube"):
        files = {"image": ("query.png", png(COLOUR[name]), "image/png")}
        response = api.http.post(f"/v1/scenes/{scene_id}/query", files=files, data={"top_k": "3"})
        assert response.status_code == 200, response.text
        results = response.json()["results"]
        assert len(results) == 3 and results[0]["id"] == ID[name]
        assert results[0]["score"] == pytest.approx(1.0, abs=1e-5)


BAD_IMAGE_QUERIES = [
    ({"image": ("notes.png", b"not a picture", "image/png")}, {}, ["not a readable picture"]),
    ({"image": ("empty.png", b"", "image/png")}, {}, ["empty"]),
    ({"picture": ("q.png", png(GREY), "image/png")}, {}, ["'image'"]),
    ({"image": ("q.png", png(GREY), "image/png")}, {"top_k": "many"}, ["top_k"]),
    ({"image": ("q.png", png(GREY), "image/png")}, {"top_k": "0"}, ["top_k"]),
    ({"image": ("q.png", png(GREY), "image/png")}, {"colour": "red"}, ["unknown form fields", "colour"]),
]


def test_bad_image_queries_are_refused(api: Harness) -> None:
    scene_id = room_scene(api)
    for files, data, words in BAD_IMAGE_QUERIES:
        response = api.http.post(f"/v1/scenes/{scene_id}/query", files=files, data=data)
        assert_error(response, 400, "invalid_input", *words)
    assert api.http.get("/healthz").status_code == 200


def test_point_cloud_decimated_for_display(api: Harness) -> None:
    scene_id = room_scene(api)
    full = artifacts.decode_ply(api.http.get(f"/v1/scenes/{scene_id}/pointcloud.ply").content)
    response = api.http.get(f"/v1/scenes/{scene_id}/pointcloud.ply?max_points=50000")
    assert response.status_code == 200
    xyz, _, segment = artifacts.decode_ply(response.content)
    step = -(-len(full[0]) // 50000)
    assert len(xyz) <= 50000 and np.array_equal(xyz, full[0][::step])
    assert np.array_equal(segment, full[2][::step])
    assert_error(api.http.get(f"/v1/scenes/{scene_id}/pointcloud.ply?max_points=10"), 400, "invalid_input")
