"""Live scenes in `ovsg serve` (the embedded system, in-process, behind a real HTTP server): frames
streamed, the map queried while it grows, bad frames refused, the idle timeout, and the finished
scene equal to the upload of the same frames."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from ovsg.common import artifacts
from ovsg.common.settings import Settings
from ovsg.wiring import build_embedded
from ovsg_client import LiveFrame, OvsgClient, OvsgClientError
from tests.e2e.scene_checks import E2E_PARAMS, majority_instance
from tests.live_frames import assert_same_scene, intrinsics, png, synthetic_frames, write_replica_folder
from tests.servers import http_server
from tests.synthetic.scene import make_room_scene

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def room():
    scene = make_room_scene(n_frames=24, width=160, height=120, seed=0)
    return scene, synthetic_frames(scene)


@pytest.fixture(scope="module")
def serve(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    settings = Settings(data_dir=tmp / "data", model="probe-color", live_update_s=0.2, live_idle_s=60)
    system = build_embedded(settings)
    try:
        with http_server(system.app) as url, OvsgClient(url, timeout=120) as client:
            yield client
    finally:
        system.close()


def wait_for(client: OvsgClient, scene_id: str, condition, timeout: float = 120.0) -> dict:
    """The record once ``condition(record)`` holds (polled: the map is built in the background)."""
    deadline = time.monotonic() + timeout
    while True:
        record = client.get_scene(scene_id)
        if condition(record):
            return record
        assert record["status"] in ("live", "running"), record
        assert time.monotonic() < deadline, f"timed out waiting; last record {record}"
        time.sleep(0.1)


def test_live_scene_answers_while_it_grows_and_ends_as_its_upload(serve, room, tmp_path) -> None:
    client, (scene, frames) = serve, room
    camera = intrinsics(scene)
    live = client.live_scene(camera, depth_scale=1000.0, name="robot", params=E2E_PARAMS)
    assert client.get_scene(live.id)["status"] == "live"

    for start in range(0, 12, 4):
        answer = live.send_frames(frames[start : start + 4])
        assert answer["accepted"] == 4 and answer["frames_received"] == start + 4, answer
    record = wait_for(client, live.id, lambda r: r["stats"].get("frames_mapped") == 12)
    assert record["status"] == "live" and record["stats"]["frames_received"] == 12, record

    # While live: objects, text query, labels, point cloud and thumbnails over the map so far.
    first = {o["id"]: o for o in client.objects(live.id)}
    assert len(first) >= 7, first
    xyz, _, segment = artifacts.decode_ply(client.pointcloud(live.id))
    assert set(np.unique(segment[segment >= 0])) == set(first), "the cloud's ids are the objects'"
    top = client.query(live.id, "the red object", top_k=1)["results"][0]
    assert majority_instance(scene, xyz, segment, top["id"]) == scene.object_by_color("red").id, top
    labels = client.label(live.id, ["red", "blue"])
    assert set(labels) == {str(i) for i in first} or set(labels) == set(first), labels
    with pytest.raises(OvsgClientError) as err:
        client.graph(live.id)
    assert err.value.status == 409 and "is live" in err.value.message, err.value
    with_view = next(o for o in first.values() if o["best_view"] is not None)
    assert client.thumbnail(live.id, with_view["id"])[:2] == b"\xff\xd8"

    live.send_frames(frames[12:])
    wait_for(client, live.id, lambda r: r["stats"].get("frames_mapped") == 24)
    later = {o["id"]: o for o in client.objects(live.id)}
    # Stable ids: an object of the first map that is still there (its centroid within 5 cm) keeps
    # its id, for most of the big ones (region growing may re-split a few).
    big = [o for o in first.values() if o["n_points"] >= 200]
    kept = [
        o
        for o in big
        if o["id"] in later and np.allclose(o["centroid"], later[o["id"]]["centroid"], atol=0.05)
    ]
    assert len(kept) >= 0.6 * len(big), (len(kept), len(big))

    final = live.finish(wait=True, timeout=300)
    assert final["status"] == "ready", final
    stats = final["stats"]
    assert stats["format"] == "live" and stats["frames_received"] == 24 and stats["n_frames"] == 24, stats

    upload = client.upload(write_replica_folder(frames, camera, tmp_path / "same-frames"), params=E2E_PARAMS)
    assert client.wait(upload["id"], timeout=300)["status"] == "ready"
    assert_same_scene(client, live.id, upload["id"])
    # The same artifacts as an upload: graph, thumbnails, point cloud.
    assert client.graph(live.id)["edges"] == client.graph(upload["id"])["edges"]


def test_only_keyframes_are_decoded_and_a_broken_one_is_skipped(serve, room, tmp_path) -> None:
    """A repeated frame (the camera did not move: no keyframe) goes to the folder undecoded, so
    even a broken body of one is kept, as an upload keeps it; a keyframe whose body is broken (its
    headers pass the query service's checks) is skipped and the choice is made again for the
    frames read with it; the scene ends as the upload of the rest."""
    client, (scene, frames) = serve, room
    camera = intrinsics(scene)
    broken = replace(frames[3], depth=frames[3].depth[: len(frames[3].depth) // 2])
    broken_repeat = replace(broken)  # the same bytes, after frames[3]: not a keyframe
    sent = [frames[0], frames[0], frames[1], frames[2], broken, frames[3], broken_repeat, *frames[4:10]]
    live = client.live_scene(camera, params=E2E_PARAMS)
    assert live.send_frames(sent)["accepted"] == len(sent)  # one request: read together
    record = wait_for(client, live.id, lambda r: r["stats"].get("frames_integrated") == len(sent) - 1)
    stats = record["stats"]
    assert stats["frames_rejected"] == 1 and stats["frames_fused"] == 10, stats
    assert "frame 4 of the stream" in record["error"], record
    final = live.finish(wait=True, timeout=300)
    assert final["status"] == "ready" and final["stats"]["frames_integrated"] == len(sent) - 1, final
    assert final["stats"]["n_frames"] == 10, final  # the keyframes, as the upload's
    kept = [f for f in sent if f is not broken]
    upload = client.upload(write_replica_folder(kept, camera, tmp_path / "kept"), params=E2E_PARAMS)
    assert client.wait(upload["id"], timeout=300)["status"] == "ready"
    assert_same_scene(client, live.id, upload["id"])


def test_bad_frames_are_refused_by_name_and_the_scene_goes_on(serve, room) -> None:
    client, (scene, frames) = serve, room
    live = client.live_scene(intrinsics(scene), params=E2E_PARAMS)
    good = frames[0]
    small = replace(good, color=png(np.zeros((60, 80, 3), np.uint8)))
    eight_bit = replace(good, depth=png(np.zeros((120, 160), np.uint8)))
    sheared = replace(good, world_T_camera=np.diag([1.0, 2.0, 1.0, 1.0]))
    cases = [
        ([good, small], "frame 1: color: 80x60, the camera is 160x120"),
        ([eight_bit], "frame 0: depth: a 16-bit single-channel PNG expected"),
        ([sheared], "frame 0: world_T_camera: pose is not a rigid transform"),
        ([LiveFrame(b"not an image", good.depth, good.world_T_camera)], "frame 0: color: not an image"),
        ([good, LiveFrame(good.color, good.depth, good.world_T_camera)], "frame 1: timestamp: missing"),
    ]
    for batch, message in cases:
        with pytest.raises(OvsgClientError) as err:
            live.send_frames(batch)
        assert err.value.status == 400 and message in err.value.message, err.value
    with pytest.raises(OvsgClientError) as err:
        client._json("POST", f"/v1/scenes/{live.id}/frames", files=[("color", ("c", good.color))])
    assert err.value.status == 400 and "depth" in err.value.message, err.value

    # Nothing of the refused requests was taken; the scene still takes frames.
    assert live.send_frames(frames[:2]) == {"id": live.id, "accepted": 2, "frames_received": 2}
    live.finish()
    with pytest.raises(OvsgClientError) as err:
        live.send_frames(frames[2:3])
    assert err.value.status == 409, err.value
    assert client.wait(live.id, timeout=300)["stats"]["frames_integrated"] == 2
    with pytest.raises(OvsgClientError) as err:  # a ready scene takes no frames
        live.send_frames(frames[2:3])
    assert err.value.status == 409 and "not live" in err.value.message, err.value
    with pytest.raises(OvsgClientError) as err:
        client._json("POST", "/v1/scenes/0123456789abcdef/frames", files=[("color", ("c", good.color))])
    assert err.value.status == 404


@pytest.mark.parametrize("action", ["finish", "fail"])
def test_idle_timeout(tmp_path, room, action) -> None:
    scene, frames = room
    settings = Settings(
        data_dir=tmp_path / "data",
        model="probe-color",
        live_idle_s=1.0,
        live_idle_action=action,
        live_update_s=0.2,
    )
    system = build_embedded(settings)
    try:
        with http_server(system.app) as url, OvsgClient(url) as client:
            empty = client.live_scene(intrinsics(scene), params=E2E_PARAMS)
            fed = client.live_scene(intrinsics(scene), params=E2E_PARAMS)
            fed.send_frames(frames[:6])
            record = client.wait(empty.id, timeout=120)
            assert record["status"] == "failed" and "idle timeout" in record["error"], record
            record = client.wait(fed.id, timeout=300)
            if action == "finish":
                assert record["status"] == "ready" and record["stats"]["frames_integrated"] == 6, record
            else:
                assert record["status"] == "failed" and "no frame for 1 s" in record["error"], record
                assert client._json("GET", f"/v1/scenes/{fed.id}")["status"] == "failed"
                with pytest.raises(OvsgClientError) as err:
                    client.objects(fed.id)
                assert err.value.status == 409  # nothing half-written is served
    finally:
        system.close()


def test_a_stopping_worker_hands_the_live_scene_over(tmp_path, room) -> None:
    """SIGTERM's path: the worker stops mid-stream, its job goes back at once, another worker maps
    the scene again from the log; the finished scene is still the upload of every frame."""
    from ovsg.ingestion.live import LiveWorker

    scene, frames = room
    settings = Settings(data_dir=tmp_path / "data", model="probe-color", live_update_s=0.2, live_idle_s=60)
    system = build_embedded(settings)
    try:
        with http_server(system.app) as url, OvsgClient(url, timeout=120) as client:
            camera = intrinsics(scene)
            live = client.live_scene(camera, params=E2E_PARAMS)
            live.send_frames(frames[:10])
            first = system.live_workers[0]
            wait_for(client, live.id, lambda r: r["stats"].get("frames_mapped") == 10)
            first.stop()
            assert not first._thread.is_alive()
            live.send_frames(frames[10:])  # taken while no worker holds the scene
            second = LiveWorker(
                first.store, first.jobs, first.frames, first.encoder, first.pipeline, first.config,
                first.scratch.root, consumer="second",
            )  # fmt: skip
            second.start()
            try:
                record = wait_for(client, live.id, lambda r: r["stats"].get("live_worker") == "second")
                assert record["status"] == "live", record
                final = live.finish(wait=True, timeout=300)
            finally:
                second.stop()
            assert final["status"] == "ready" and final["stats"]["frames_integrated"] == 24, final
            upload = client.upload(write_replica_folder(frames, camera, tmp_path / "same"), params=E2E_PARAMS)
            assert client.wait(upload["id"], timeout=300)["status"] == "ready"
            assert_same_scene(client, live.id, upload["id"])
    finally:
        system.close()
