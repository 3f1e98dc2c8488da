"""GET /v1/scenes/{id}/events (Server-Sent Events) over a real HTTP server, raw and through
``OvsgClient.watch``. Each status change is made only after the previous one arrived, so the test
follows what the stream delivered, not the timing of the server's polling."""

from __future__ import annotations

import queue
import threading
import uuid

import httpx
import pytest

from ovsg.common.schemas import SceneRecord, SceneStatus, Stage
from ovsg_client import OvsgClient, OvsgClientError
from tests.integration import test_query_api as query_api
from tests.integration.test_query_api import Harness, assert_error

backend, encoder, serve, api = query_api.backend, query_api.encoder, query_api.serve, query_api.api


def new_scene(api: Harness) -> str:
    scene_id = uuid.uuid4().hex
    api.created.append(scene_id)
    api.store.put_scene(SceneRecord(id=scene_id, name="events"))
    return scene_id


def watch_in_background(api: Harness, scene_id: str, **kwargs) -> tuple[queue.Queue, threading.Thread]:
    received: queue.Queue = queue.Queue()

    def run() -> None:
        try:
            with OvsgClient(api.url) as client:
                for record in client.watch(scene_id, **kwargs):
                    received.put(record)
        except Exception as e:  # handed to the test
            received.put(e)
        received.put(None)  # the stream ended

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return received, thread


def test_watch_gets_every_change_and_ends_at_ready(api: Harness) -> None:
    scene_id = new_scene(api)
    received, thread = watch_in_background(api, scene_id)
    assert received.get(timeout=10)["status"] == "queued"  # the current record comes first
    for stage, progress in [(Stage.loading, 0.02), (Stage.mapping, 0.2), (Stage.encoding, 0.7)]:
        api.store.update_scene(scene_id, status=SceneStatus.running, stage=stage, progress=progress)
        record = received.get(timeout=10)
        assert (record["status"], record["stage"], record["progress"]) == ("running", stage.value, progress)
    api.store.update_scene(scene_id, status=SceneStatus.ready, stage=None, progress=1.0)
    assert received.get(timeout=10)["status"] == "ready"
    assert received.get(timeout=10) is None  # the stream closed after the final record
    thread.join(10)


def test_raw_stream_is_text_event_stream_and_ends_on_failure(api: Harness) -> None:
    scene_id = new_scene(api)
    api.store.update_scene(scene_id, status=SceneStatus.failed, error="no frames")
    with httpx.stream("GET", f"{api.url}/v1/scenes/{scene_id}/events", timeout=10) as response:
        assert response.status_code == 200
        assert response.headers["content-type"].startswith("text/event-stream")
        body = response.read().decode()
    assert body.startswith("event: scene\ndata: {") and body.endswith("\n\n")
    assert body.count("event: scene") == 1 and '"status":"failed"' in body and "no frames" in body


def test_deleted_scene_ends_the_stream_with_not_found(api: Harness) -> None:
    scene_id = new_scene(api)
    received, thread = watch_in_background(api, scene_id)
    assert received.get(timeout=10)["status"] == "queued"
    assert api.http.delete(f"/v1/scenes/{scene_id}").status_code == 204
    error = received.get(timeout=10)
    assert isinstance(error, OvsgClientError) and error.status == 404
    thread.join(10)


def test_unknown_scene_is_404_before_streaming(api: Harness) -> None:
    assert_error(api.http.get(f"/v1/scenes/{uuid.uuid4().hex}/events"), 404, "not_found")


def test_watch_times_out_on_a_scene_that_does_not_move(api: Harness) -> None:
    scene_id = new_scene(api)
    with OvsgClient(api.url) as client, pytest.raises(TimeoutError):
        for _ in client.watch(scene_id, timeout=0.5):
            pass


def test_events_need_the_api_key_when_keys_are_on(serve) -> None:
    api = serve(api_keys="k1")
    scene_id = uuid.uuid4().hex
    api.created.append(scene_id)
    api.store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.ready))
    assert_error(api.http.get(f"/v1/scenes/{scene_id}/events"), 401, "unauthorized")
    with OvsgClient(api.url, api_key="k1") as client:
        assert [r["status"] for r in client.watch(scene_id, timeout=10)] == ["ready"]
