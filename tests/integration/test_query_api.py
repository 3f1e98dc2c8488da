"""The query service over real HTTP and gRPC: uvicorn and grpc servers on free ports, the probe
encoder, and the same tests against LocalStore + LocalJobQueue and RedisStore + RedisJobQueue.

Ready scenes are written through the store by the test, the way selection writes them: object
features are probe embeddings of coloured crops, so the right answer to "red" is known.
"""

from __future__ import annotations

import argparse
import io
import socket
import tarfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
from fastapi import FastAPI
from PIL import Image
from prometheus_client import REGISTRY

from ovsg.cli import client as client_cli
from ovsg.common import artifacts, grpc_util, keys
from ovsg.common.interfaces import EncoderAPI
from ovsg.common.jobs import JobQueue, LocalJobQueue, RedisJobQueue
from ovsg.common.schemas import BestView, IngestJob, ObjectNode, SceneRecord, SceneStatus, Stage
from ovsg.common.settings import Settings
from ovsg.common.store import LocalStore, RedisStore, Store
from ovsg.encoder.service import EncoderService
from ovsg.query.app import create_app
from ovsg.query.grpc_server import create_server
from ovsg.v1 import query_pb2, query_pb2_grpc
from ovsg_client import OvsgClient, OvsgClientError
from tests.servers import http_server

# Object ids differ from their row numbers on purpose, so a row/id mix-up shows.
OBJECT_IDS = [3, 7, 11, 12, 20]
RED, GREEN, BLUE, YELLOW = (220, 20, 20), (20, 200, 20), (20, 20, 220), (230, 220, 20)


def colour_crops() -> np.ndarray:
    """Crops of objects 3 (red), 7 (green), 11 (blue), 12 (mostly yellow, some red); 20 has none."""
    crops = np.zeros((4, 64, 64, 3), dtype=np.uint8)
    crops[0], crops[1], crops[2] = RED, GREEN, BLUE
    crops[3, :40], crops[3, 40:] = YELLOW, RED
    return crops


def tar_gz(files: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


SMALL_ARCHIVE = tar_gz({"scene/camera-intrinsics.txt": b"525 0 320\n0 525 240\n0 0 1\n"})


@dataclass
class Harness:
    """One running query API over one backend, and what a test needs to look behind it."""

    url: str
    app: FastAPI
    store: Store
    jobs: JobQueue
    settings: Settings
    encoder: EncoderAPI
    http: httpx.Client
    created: list[str] = field(default_factory=list)

    @property
    def uploads(self) -> list[str]:
        return sorted(p.name for p in (self.settings.data_dir / "uploads").iterdir())

    def upload(self, content: bytes = SMALL_ARCHIVE, filename: str = "kitchen.tar.gz", **fields: str):
        response = self.http.post("/v1/scenes", files={"file": (filename, content)}, data=fields)
        if response.status_code == 202:
            self.created.append(response.json()["id"])
        return response

    def queued_jobs(self) -> list[IngestJob]:
        jobs = []
        while (delivery := self.jobs.claim("test", block_ms=50)) is not None:
            jobs.append(delivery.job)
            self.jobs.ack(delivery.id)
        return jobs

    def ready_scene(self, scene_id: str | None = None, status: SceneStatus = SceneStatus.ready) -> str:
        """Five objects written as selection writes them (the last one never seen: a zero row), for
        ``scene_id`` or a new scene."""
        if scene_id is None:
            scene_id = uuid.uuid4().hex
            self.created.append(scene_id)
            self.store.put_scene(SceneRecord(id=scene_id, name="colours", status=SceneStatus.running))
        crops = colour_crops()
        features = np.vstack([self.encoder.encode_images(crops), np.zeros((1, 8), np.float32)])
        objects = [
            ObjectNode(
                id=oid,
                label=["red", "green", "blue", "yellow", ""][row],
                label_score=0.9 if row < 4 else 0.0,
                n_points=100 * (row + 1),
                centroid=[float(row), 0.5, 1.0],
                aabb_min=[row - 0.1, 0.4, 0.9],
                aabb_max=[row + 0.1, 0.6, 1.1],
                best_view=BestView(frame=row, bbox=[1.0, 2.0, 60.0, 61.0]) if row < 4 else None,
                entropy=0.1 * row if row < 4 else None,
                n_views=3 if row < 4 else 0,
            )
            for row, oid in enumerate(OBJECT_IDS)
        ]
        thumbnails = {artifacts.thumbnail(oid): jpeg(crops[row]) for row, oid in enumerate(OBJECT_IDS[:4])}
        xyz = np.random.default_rng(0).normal(size=(50, 3)).astype(np.float32)
        rgb = np.full((50, 3), 128, np.uint8)
        segment = np.array([OBJECT_IDS[i % 5] for i in range(49)] + [-1], dtype=np.int32)
        self.store.put_artifacts(
            scene_id,
            {
                artifacts.OBJECTS: artifacts.encode_objects(objects),
                artifacts.FEATURES: artifacts.encode_matrix(features),
                artifacts.POINTCLOUD: artifacts.encode_ply(xyz, rgb, segment),
                **thumbnails,
            },
        )
        self.store.update_scene(scene_id, status=status, progress=1.0, stats={"n_objects": len(objects)})
        return scene_id


def jpeg(crop: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(crop).save(buf, format="JPEG", quality=90)
    return buf.getvalue()


@pytest.fixture(scope="module")
def encoder() -> Iterator[EncoderService]:
    service = EncoderService("probe-color")
    yield service
    service.close()


@pytest.fixture(params=["local", "redis"])
def backend(request, tmp_path, monkeypatch) -> Iterator[tuple[Store, JobQueue]]:
    if request.param == "local":
        yield LocalStore(tmp_path / "store"), LocalJobQueue()
        return
    url = request.getfixturevalue("redis_url")
    stream = f"ovsg:test-query-jobs:{uuid.uuid4().hex}"  # this test's own job stream
    monkeypatch.setattr(keys, "JOBS_STREAM", stream)
    store, jobs = RedisStore(url), RedisJobQueue(url)
    yield store, jobs
    jobs.r.delete(stream)
    jobs.close()
    store.close()


@pytest.fixture
def serve(backend, encoder, tmp_path) -> Iterator[Callable[..., Harness]]:
    """serve(**settings) starts the API with those settings; scenes a test made are removed after."""
    store, jobs = backend
    stack: list[tuple[Harness, object]] = []

    def start(**overrides: Any) -> Harness:
        settings = Settings(data_dir=tmp_path / f"data{len(stack)}", **overrides)
        app = create_app(store, jobs, encoder, settings)
        server = http_server(app)
        url = server.__enter__()
        harness = Harness(url, app, store, jobs, settings, encoder, httpx.Client(base_url=url, timeout=30))
        stack.append((harness, server))
        return harness

    yield start
    for harness, server in stack:
        harness.http.close()
        for scene_id in harness.created:
            store.delete_scene(scene_id)
        server.__exit__(None, None, None)  # type: ignore[attr-defined]


@pytest.fixture
def api(serve) -> Harness:
    return serve()


def assert_error(response: httpx.Response, status: int, code: str, *words: str) -> None:
    assert response.status_code == status, response.text
    error = response.json()["error"]
    assert error["code"] == code
    for word in words:
        assert word in error["message"], error["message"]


# --- upload intake ---------------------------------------------------------------------------------
def test_upload_queues_the_scene_and_keeps_the_file(api: Harness) -> None:
    response = api.upload(name="kitchen", format="7scenes", params='{"stride": 5, "voxel_size": 0.05}')
    assert response.status_code == 202, response.text
    body = response.json()
    scene_id = body["id"]
    assert body == {"id": scene_id, "status": "queued"}
    assert len(scene_id) == 32 and scene_id == uuid.UUID(scene_id).hex
    assert response.headers["location"] == f"/v1/scenes/{scene_id}"

    record = api.store.get_scene(scene_id)
    assert record.status is SceneStatus.queued and record.name == "kitchen" and record.format == "7scenes"
    assert (record.params.stride, record.params.voxel_size) == (5, 0.05)
    path = api.settings.data_dir / "uploads" / f"{scene_id}.upload"
    assert path.read_bytes() == SMALL_ARCHIVE
    assert api.queued_jobs() == [IngestJob(scene_id=scene_id, upload_path=str(path))]

    scene = api.http.get(f"/v1/scenes/{scene_id}").json()
    assert (scene["id"], scene["name"], scene["status"], scene["stage"], scene["progress"]) == (
        scene_id, "kitchen", "queued", None, 0.0,
    )  # fmt: skip


def test_upload_name_defaults_to_the_archive_name(api: Harness) -> None:
    scene_id = api.upload(filename="redkitchen.tar.gz").json()["id"]
    assert api.store.get_scene(scene_id).name == "redkitchen"


@pytest.mark.parametrize("size_mb", [1.5, 3.0])  # streamed past the limit / refused by Content-Length
def test_oversized_upload_is_refused_and_leaves_nothing(serve, size_mb: float) -> None:
    api = serve(max_upload_mb=1)
    big = b"PK\x03\x04" + bytes(int(size_mb * 2**20))
    before = {r.id for r in api.store.list_scenes()}
    assert_error(api.upload(big, filename="big.zip"), 413, "too_large", "1 MiB")
    assert api.uploads == []
    assert {r.id for r in api.store.list_scenes()} == before
    assert api.queued_jobs() == []
    assert api.upload().status_code == 202  # the server is fine afterwards


@pytest.mark.parametrize(
    ("params", "words"),
    [
        ('{"stride": 0}', ["params.stride", "greater than or equal to 1"]),
        ('{"voxel_size": "big"}', ["params.voxel_size"]),
        ('{"strid": 2}', ["params.strid", "Extra inputs"]),
        ('{"segmenter": "lccp"}', ["params.segmenter", "'paper' or 'convex'"]),
        ('{"stride": ', ["not valid JSON"]),
        ("[1, 2]", ["JSON object"]),
    ],
)
def test_bad_params_are_a_400_naming_the_field(api: Harness, params: str, words: list[str]) -> None:
    assert_error(api.upload(params=params), 400, "invalid_input", *words)
    assert api.uploads == [] and api.queued_jobs() == []


@pytest.mark.parametrize(
    ("content", "fields", "words"),
    [
        (b"just some text, not an archive" * 20, {}, ["not a .zip, .tar or .tar.gz"]),
        (b"", {}, ["empty"]),
        (SMALL_ARCHIVE, {"colour": "red"}, ["unknown form field 'colour'"]),
        (SMALL_ARCHIVE, {"format": "Bad Format!"}, ["invalid format"]),
    ],
)
def test_bad_uploads_are_a_400(api: Harness, content: bytes, fields: dict, words: list[str]) -> None:
    assert_error(api.upload(content, **fields), 400, "invalid_input", *words)
    assert api.uploads == [] and api.queued_jobs() == []


def test_upload_needs_a_multipart_file(api: Harness) -> None:
    assert_error(api.http.post("/v1/scenes", json={"file": "x"}), 400, "invalid_input", "multipart/form-data")
    assert_error(api.http.post("/v1/scenes", files={"name": (None, "x")}), 400, "invalid_input", "'file'")
    assert api.uploads == []


def test_plain_tar_and_zip_are_accepted(api: Harness) -> None:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        info = tarfile.TarInfo("a.txt")
        info.size = 1
        tar.addfile(info, io.BytesIO(b"x"))
    assert api.upload(buf.getvalue(), filename="s.tar").status_code == 202
    assert api.upload(b"PK\x05\x06" + bytes(18), filename="empty.zip").status_code == 202
    assert len(api.uploads) == 2


# --- scenes -----------------------------------------------------------------------------------------
def test_listing_shows_every_scene_oldest_first(api: Harness) -> None:
    first = api.upload(name="one").json()["id"]
    second = api.upload(name="two").json()["id"]
    listed = [s for s in api.http.get("/v1/scenes").json() if s["id"] in (first, second)]
    assert [(s["id"], s["name"], s["status"]) for s in listed] == [
        (first, "one", "queued"),
        (second, "two", "queued"),
    ]


def test_errors_are_json_with_a_code(api: Harness) -> None:
    missing = uuid.uuid4().hex
    assert_error(api.http.get(f"/v1/scenes/{missing}"), 404, "not_found", missing)
    assert_error(api.http.delete(f"/v1/scenes/{missing}"), 404, "not_found")
    assert_error(api.http.get("/v1/nothing-here"), 404, "not_found")
    assert_error(api.http.put("/v1/scenes"), 405, "method_not_allowed")
    assert_error(api.http.get("/v1/scenes/NOT..valid"), 400, "invalid_input", "invalid scene id")
    scene_id = api.ready_scene()
    query = f"/v1/scenes/{scene_id}/query"
    assert_error(api.http.post(query, json={"text": "red", "top_k": 0}), 400, "invalid_input", "top_k")
    assert_error(api.http.post(query, json={"text": "red", "top_k": 1001}), 400, "invalid_input", "top_k")
    assert_error(api.http.post(query, json={"text": "  "}), 400, "invalid_input", "text")
    assert_error(api.http.post(query, content=b"{not json"), 400, "invalid_input")
    assert_error(
        api.http.get(f"/v1/scenes/{scene_id}/objects/x/thumbnail.jpg"), 400, "invalid_input", "object_id"
    )


def test_not_ready_scene_answers_409_naming_its_status(api: Harness) -> None:
    scene_id = api.upload().json()["id"]
    base = f"/v1/scenes/{scene_id}"
    for response in (
        api.http.post(f"{base}/query", json={"text": "red"}),
        api.http.get(f"{base}/objects"),
        api.http.post(f"{base}/label", json={"labels": ["red"]}),
        api.http.get(f"{base}/pointcloud.ply"),
        api.http.get(f"{base}/objects/3/thumbnail.jpg"),
    ):
        assert_error(response, 409, "conflict", "queued")
    failed = api.ready_scene(status=SceneStatus.failed)
    assert_error(api.http.post(f"/v1/scenes/{failed}/query", json={"text": "red"}), 409, "conflict", "failed")


def test_objects_of_a_ready_scene(api: Harness) -> None:
    scene_id = api.ready_scene()
    objects = api.http.get(f"/v1/scenes/{scene_id}/objects").json()
    assert [o["id"] for o in objects] == OBJECT_IDS
    red = objects[0]
    fields = {
        "id",
        "label",
        "label_score",
        "n_points",
        "centroid",
        "aabb_min",
        "aabb_max",
        "best_view",
        "entropy",
    }
    assert set(red) >= fields
    assert red["best_view"] == {"frame": 0, "bbox": [1.0, 2.0, 60.0, 61.0]}
    assert objects[-1]["best_view"] is None and objects[-1]["entropy"] is None


def test_query_ranks_the_right_object_first(api: Harness) -> None:
    scene_id = api.ready_scene()

    def ask(text: str, top_k: int = 5) -> list[dict]:
        response = api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": text, "top_k": top_k})
        assert response.status_code == 200, response.text
        return response.json()["results"]

    red = ask("the red one")
    assert [r["id"] for r in red[:2]] == [3, 12]  # pure red, then the partly red object
    assert red[0]["score"] == pytest.approx(1.0, abs=1e-5) and 0.1 < red[1]["score"] < 0.9
    assert [r["score"] for r in red] == sorted((r["score"] for r in red), reverse=True)
    assert red[0]["n_points"] == 100 and red[0]["centroid"] == [0.0, 0.5, 1.0] and red[0]["label"] == "red"
    assert ask("yellow")[0]["id"] == 12
    assert [r["id"] for r in ask("something blue", top_k=1)] == [11]
    assert len(ask("green", top_k=1000)) == 5
    assert all(r["score"] == 0 for r in ask("a place to sit"))  # no colour word: the zero embedding


def test_label_assigns_each_object_its_best_label(api: Harness) -> None:
    scene_id = api.ready_scene()
    response = api.http.post(
        f"/v1/scenes/{scene_id}/label", json={"labels": ["blue", "green", "red", "yellow"]}
    )
    assert response.status_code == 200, response.text
    labels = response.json()
    assert {oid: v["label"] for oid, v in labels.items() if oid != "20"} == {
        "3": "red", "7": "green", "11": "blue", "12": "yellow",
    }  # fmt: skip
    assert labels["3"]["score"] == pytest.approx(1.0, abs=1e-5)
    assert labels["20"]["score"] == 0.0  # the object without a view has a zero feature
    named = api.http.post(f"/v1/scenes/{scene_id}/label", json={"labels": ["@probe"]}).json()
    assert named["7"]["label"] == "green"
    assert_error(api.http.post(f"/v1/scenes/{scene_id}/label", json={"labels": []}), 400, "invalid_input")
    assert_error(
        api.http.post(f"/v1/scenes/{scene_id}/label", json={"labels": ["@nope"]}), 400, "invalid_input"
    )


def test_thumbnail_and_pointcloud_downloads(api: Harness) -> None:
    scene_id = api.ready_scene()
    thumb = api.http.get(f"/v1/scenes/{scene_id}/objects/11/thumbnail.jpg")
    assert thumb.status_code == 200 and thumb.headers["content-type"] == "image/jpeg"
    assert thumb.content == api.store.get_artifact(scene_id, artifacts.thumbnail(11))
    pixel = np.asarray(Image.open(io.BytesIO(thumb.content)))[32, 32]
    assert pixel[2] > 150 and pixel[0] < 80  # the blue crop
    assert_error(api.http.get(f"/v1/scenes/{scene_id}/objects/20/thumbnail.jpg"), 404, "not_found", "20")

    ply = api.http.get(f"/v1/scenes/{scene_id}/pointcloud.ply")
    assert ply.status_code == 200 and ply.headers["content-type"] == "application/x-ply"
    assert ply.content.startswith(b"ply\nformat binary_little_endian 1.0\n")
    xyz, rgb, segment = artifacts.decode_ply(ply.content)
    assert xyz.shape == (50, 3) and set(segment.tolist()) == {*OBJECT_IDS, -1}


def test_delete_removes_everything_of_the_scene(api: Harness) -> None:
    queued = api.upload().json()["id"]
    ready = api.ready_scene()
    assert api.http.post(f"/v1/scenes/{ready}/query", json={"text": "red"}).status_code == 200  # now cached
    for scene_id in (queued, ready):
        response = api.http.delete(f"/v1/scenes/{scene_id}")
        assert response.status_code == 204 and response.content == b""
        assert api.store.get_scene(scene_id) is None and api.store.list_artifacts(scene_id) == []
        assert_error(api.http.get(f"/v1/scenes/{scene_id}"), 404, "not_found")
        assert_error(api.http.delete(f"/v1/scenes/{scene_id}"), 404, "not_found")
    assert api.uploads == []
    assert_error(api.http.post(f"/v1/scenes/{ready}/query", json={"text": "red"}), 404, "not_found")
    assert scene_id not in [s["id"] for s in api.http.get("/v1/scenes").json()]


def test_query_sees_a_rewritten_scene(api: Harness) -> None:
    scene_id = api.ready_scene()
    assert api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": "red"}).json()["results"][0]["id"] == 3
    swapped = api.encoder.encode_images(colour_crops()[[2, 1, 0, 3]])  # red and blue features swap
    api.store.put_artifacts(scene_id, {artifacts.FEATURES: artifacts.encode_matrix(
        np.vstack([swapped, np.zeros((1, 8), np.float32)]))})  # fmt: skip
    api.store.update_scene(scene_id, stats={"rewritten": 1})  # a new updated_at: the cache reloads
    assert (
        api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": "red"}).json()["results"][0]["id"] == 11
    )


# --- access and operations ---------------------------------------------------------------------------
def test_api_keys_guard_v1_only(serve) -> None:
    api = serve(api_keys="key-one, key-two")
    assert_error(api.http.get("/v1/scenes"), 401, "unauthorized", "X-API-Key")
    assert_error(api.http.get("/v1/scenes", headers={"X-API-Key": "wrong"}), 401, "unauthorized")
    assert_error(api.upload(), 401, "unauthorized")
    assert api.uploads == []
    assert api.http.get("/v1/scenes", headers={"X-API-Key": "key-two"}).status_code == 200
    assert (
        api.http.get("/v1/scenes", headers={"X-API-Key": "kéy".encode("latin-1")}).status_code == 401
    )  # not ASCII: no crash
    assert api.http.get("/healthz").status_code == 200 and api.http.get("/readyz").status_code == 200


def test_health_readiness_metrics_and_docs(api: Harness) -> None:
    assert api.http.get("/healthz").json() == {"status": "ok"}
    assert api.http.get("/readyz").json() == {
        "status": "ready",
        "encoder": {"model": "probe-color", "dim": 8},
    }
    scene_id = api.ready_scene()
    searches = REGISTRY.get_sample_value("ovsg_query_search_seconds_count", {"transport": "rest"}) or 0
    api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": "red"})
    metrics = api.http.get("/metrics")
    assert metrics.status_code == 200 and metrics.headers["content-type"].startswith("text/plain")
    assert (
        'ovsg_query_http_requests_total{method="POST",route="/v1/scenes/{scene_id}/query",status="200"}'
        in (metrics.text)
    )
    assert REGISTRY.get_sample_value("ovsg_query_search_seconds_count", {"transport": "rest"}) == searches + 1
    docs = api.http.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    spec = api.http.get("/openapi.json").json()
    assert "multipart/form-data" in spec["paths"]["/v1/scenes"]["post"]["requestBody"]["content"]
    assert {"/v1/scenes/{scene_id}/query", "/v1/scenes/{scene_id}/label", "/readyz"} <= set(spec["paths"])


def test_readiness_fails_when_the_store_is_down(encoder, tmp_path) -> None:
    with socket.socket() as s:  # a port with nothing behind it
        s.bind(("127.0.0.1", 0))
        dead = f"redis://127.0.0.1:{s.getsockname()[1]}/0"
    store = RedisStore(dead)
    app = create_app(store, LocalJobQueue(), encoder, Settings(data_dir=tmp_path))
    with http_server(app) as url:
        assert httpx.get(f"{url}/healthz").status_code == 200
        assert_error(httpx.get(f"{url}/readyz"), 503, "unavailable", "store")
        assert_error(httpx.get(f"{url}/v1/scenes"), 500, "internal")  # a server fault is not a 4xx
    store.close()


# --- gRPC ----------------------------------------------------------------------------------------------
def test_grpc_search_ranks_like_rest(api: Harness) -> None:
    scene_id = api.ready_scene()
    server = create_server(api.app.state.query.searcher, "127.0.0.1:0").start()
    port = server.port
    try:
        assert grpc_util.check_health(f"127.0.0.1:{port}", "ovsg.v1.Query")
        with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
            stub = query_pb2_grpc.QueryStub(channel)
            reply = stub.Search(query_pb2.SearchRequest(scene_id=scene_id, text="red", top_k=3), timeout=10)
            rest = api.http.post(f"/v1/scenes/{scene_id}/query", json={"text": "red", "top_k": 3}).json()
            assert [h.object_id for h in reply.results] == [r["id"] for r in rest["results"]]
            assert [h.score for h in reply.results] == pytest.approx([r["score"] for r in rest["results"]])
            first = reply.results[0]
            assert (first.object_id, first.label, first.n_points) == (3, "red", 100)
            assert list(first.centroid) == [0.0, 0.5, 1.0]
            default_k = stub.Search(query_pb2.SearchRequest(scene_id=scene_id, text="blue"), timeout=10)
            assert len(default_k.results) == 5 and default_k.results[0].object_id == 11

            queued = api.upload().json()["id"]
            for request, status in [
                (query_pb2.SearchRequest(scene_id=uuid.uuid4().hex, text="red"), grpc.StatusCode.NOT_FOUND),
                (query_pb2.SearchRequest(scene_id=queued, text="red"), grpc.StatusCode.FAILED_PRECONDITION),
                (query_pb2.SearchRequest(scene_id=scene_id, text=""), grpc.StatusCode.INVALID_ARGUMENT),
                (
                    query_pb2.SearchRequest(scene_id=scene_id, text="red", top_k=5000),
                    grpc.StatusCode.INVALID_ARGUMENT,
                ),
            ]:
                with pytest.raises(grpc.RpcError) as err:
                    stub.Search(request, timeout=10)
                assert err.value.code() == status
    finally:
        server.stop(0)


# --- the Python client and the CLI -----------------------------------------------------------------
def dataset_folder(root: Path) -> Path:
    folder = root / "redkitchen"
    folder.mkdir()
    (folder / "camera-intrinsics.txt").write_text("525 0 320\n0 525 240\n0 0 1\n")
    (folder / "frame-000000.pose.txt").write_text("1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    return folder


def ingest_in_background(api: Harness) -> threading.Thread:
    """Acts as the ingestion worker: takes the next job, reports stages, writes the objects."""

    def work() -> None:
        delivery = None
        while delivery is None:
            delivery = api.jobs.claim("test-worker", block_ms=100)
        scene_id = delivery.job.scene_id
        for stage, progress in [(Stage.loading, 0.1), (Stage.mapping, 0.4), (Stage.encoding, 0.8)]:
            time.sleep(0.1)
            api.store.update_scene(scene_id, status=SceneStatus.running, stage=stage, progress=progress)
        time.sleep(0.1)
        api.ready_scene(scene_id)
        api.jobs.ack(delivery.id)

    thread = threading.Thread(target=work, daemon=True)
    thread.start()
    return thread


def test_python_client_against_the_server(api: Harness, tmp_path) -> None:
    with OvsgClient(api.url) as client:
        assert client.health() == {"status": "ok"} and client.ready()["status"] == "ready"
        accepted = client.upload(dataset_folder(tmp_path), name="kitchen", params={"stride": 2})
        api.created.append(accepted["id"])
        assert accepted["status"] == "queued"
        with tarfile.open(api.settings.data_dir / "uploads" / f"{accepted['id']}.upload") as tar:
            assert sorted(tar.getnames()) == [
                "redkitchen", "redkitchen/camera-intrinsics.txt", "redkitchen/frame-000000.pose.txt",
            ]  # fmt: skip
        scene = client.get_scene(accepted["id"])
        assert (scene["name"], scene["params"]["stride"]) == ("kitchen", 2)
        assert accepted["id"] in [s["id"] for s in client.list_scenes()]
        with pytest.raises(OvsgClientError) as err:
            client.query(accepted["id"], "red")
        assert (err.value.status, err.value.code) == (409, "conflict") and "queued" in err.value.message

        scene_id = api.ready_scene()
        assert [o["id"] for o in client.objects(scene_id)] == OBJECT_IDS
        hits = client.query(scene_id, "blue", top_k=2)["results"]
        assert len(hits) == 2 and hits[0]["id"] == 11 and hits[0]["score"] == pytest.approx(1.0, abs=1e-5)
        assert client.label(scene_id, ["red", "green"])["7"]["label"] == "green"
        assert client.thumbnail(scene_id, 3) == api.store.get_artifact(scene_id, artifacts.thumbnail(3))
        assert client.pointcloud(scene_id) == api.store.get_artifact(scene_id, artifacts.POINTCLOUD)
        client.delete_scene(scene_id)
        with pytest.raises(OvsgClientError) as err:
            client.get_scene(scene_id)
        assert (err.value.status, err.value.code) == (404, "not_found")
        archive = tmp_path / "scene.tar.gz"
        archive.write_bytes(SMALL_ARCHIVE)
        api.created.append(client.upload(archive)["id"])
        assert api.store.get_scene(api.created[-1]).name == "scene"


def test_python_client_errors_keep_the_server_code(serve, tmp_path) -> None:
    api = serve(api_keys="secret")
    with OvsgClient(api.url) as anonymous, pytest.raises(OvsgClientError) as err:
        anonymous.list_scenes()
    assert (err.value.status, err.value.code) == (401, "unauthorized")
    with OvsgClient(api.url, api_key="secret") as client:
        assert isinstance(client.list_scenes(), list)
        with pytest.raises(FileNotFoundError):  # a local problem, found before any request
            client.upload(tmp_path / "missing")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"http://127.0.0.1:{s.getsockname()[1]}"
    with OvsgClient(dead, timeout=2) as client, pytest.raises(OvsgClientError) as err:
        client.health()
    assert (err.value.status, err.value.code) == (0, "connection_error")


def test_python_client_waits_with_progress(api: Harness) -> None:
    with OvsgClient(api.url) as client:
        scene_id = client.upload(io_archive(api))["id"]
        api.created.append(scene_id)
        with pytest.raises(TimeoutError):
            client.wait(scene_id, timeout=0.2, poll=0.05)
        worker = ingest_in_background(api)
        seen: list[tuple] = []
        final = client.wait(scene_id, on_progress=lambda s: seen.append((s["status"], s["stage"])), poll=0.02)
        worker.join(5)
    assert final["status"] == "ready" and final["progress"] == 1.0
    assert seen[0] == ("queued", None) and seen[-1][0] == "ready"
    assert [stage for status, stage in seen if status == "running"] == ["loading", "mapping", "encoding"]


def io_archive(api: Harness) -> Path:
    path = api.settings.data_dir / "archive.tar.gz"
    path.write_bytes(SMALL_ARCHIVE)
    return path


def cli(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="ovsg")
    client_cli.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(argv)


def test_cli_upload_wait_and_ask(api: Harness, tmp_path, capsys) -> None:
    worker = ingest_in_background(api)
    args = cli(
        "upload",
        str(dataset_folder(tmp_path)),
        "--server",
        api.url,
        "--params",
        '{"stride": 3}',
        "--wait",
    )
    assert args.func(args) == 0
    worker.join(5)
    out, err = capsys.readouterr()
    scene_id = out.strip()
    api.created.append(scene_id)
    assert api.store.get_scene(scene_id).params.stride == 3
    # --wait follows the scene's event stream: its current record first, the final one last
    # (tests/integration/test_scene_events.py checks that every change arrives).
    lines = err.splitlines()
    assert len(lines) >= 2 and "100.0% ready" in lines[-1]

    args = cli("ask", scene_id, "red", "--top-k", "2", "--server", api.url)
    assert args.func(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["rank", "id", "label", "score", "n_points", "centroid"]
    assert lines[1].split() == ["1", "3", "red", "1.0000", "100", "(0.00,", "0.50,", "1.00)"]
    assert lines[2].split()[:3] == ["2", "12", "yellow"] and len(lines) == 3


def test_cli_reports_errors(api: Harness, tmp_path, capsys) -> None:
    args = cli("ask", uuid.uuid4().hex, "red", "--server", api.url)
    assert args.func(args) == 1
    assert "404 not_found" in capsys.readouterr().err
    args = cli("upload", str(tmp_path), "--server", api.url, "--params", "{oops")
    assert args.func(args) == 2
    assert "--params is not valid JSON" in capsys.readouterr().err
    args = cli("upload", str(io_archive(api)), "--server", api.url, "--params", '{"stride": -1}')
    assert args.func(args) == 1
    assert "params.stride" in capsys.readouterr().err
