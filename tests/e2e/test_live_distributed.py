"""Live scenes in the distributed mode, as separate processes on real Redis: two query replicas
(frames to either, over REST and gRPC), two ingestion workers, an encoder and selection.

- `ovsg stream` into one replica: the scene answers while it streams and ends equal to its upload.
- A worker killed (SIGKILL) mid-stream: every frame acknowledged before, during and after the kill
  is in the finished scene; the other worker reclaims the live job after job_reclaim_s and maps
  the scene again from its frame log.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pytest

from ovsg.v1 import ingest_pb2, ingest_pb2_grpc
from ovsg_client import OvsgClient
from tests.conftest import TEST_REDIS_URL, free_port
from tests.live_frames import assert_same_scene, intrinsics, synthetic_frames, write_replica_folder
from tests.procs import ServiceProcess
from tests.synthetic.scene import make_room_scene

from .live_checks import stream_and_check
from .scene_checks import E2E_PARAMS

pytestmark = [pytest.mark.slow, pytest.mark.redis]

RECLAIM_S = 4.0


@dataclass
class LiveCluster:
    replicas: list[OvsgClient]
    urls: list[str]
    grpc_addresses: list[str]
    workers: dict[str, ServiceProcess]  # consumer name -> process


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live-distributed")
    enc, sel = free_port(), free_port()
    env = {
        "OVSG_REDIS_URL": TEST_REDIS_URL,
        "OVSG_MODEL": "probe-color",
        "OVSG_DATA_DIR": str(tmp / "data"),
        "OVSG_ENCODER_ADDR": f"127.0.0.1:{enc}",
        "OVSG_SELECTION_ADDR": f"127.0.0.1:{sel}",
        "OVSG_JOB_RECLAIM_S": str(RECLAIM_S),
        "OVSG_JOB_HEARTBEAT_S": "0.5",
        "OVSG_LIVE_UPDATE_S": "0.3",
    }
    procs: list[ServiceProcess] = []
    try:
        procs.append(ServiceProcess("encoder", ["encoder", "--port", str(enc)], tmp, env).start())
        procs[-1].wait_grpc(f"127.0.0.1:{enc}", timeout=180)
        procs.append(ServiceProcess("selection", ["selection", "--port", str(sel)], tmp, env).start())
        procs[-1].wait_grpc(f"127.0.0.1:{sel}")
        workers = {}
        for name in ("ing-a", "ing-b"):
            health = free_port()
            args = ["ingestion", "--health-port", str(health), "--consumer", name]
            workers[f"{name}-live0"] = proc = ServiceProcess(name, args, tmp, env).start()
            procs.append(proc)
            proc.wait_http(f"http://127.0.0.1:{health}/healthz")
        urls, grpcs = [], []
        for i in range(2):
            http, grpc_port = free_port(), free_port()
            args = ["query", "--port", str(http), "--grpc-port", str(grpc_port), "--workers", "1"]
            procs.append(ServiceProcess(f"query{i}", args, tmp, env).start())
            procs[-1].wait_http(f"http://127.0.0.1:{http}/readyz")
            urls.append(f"http://127.0.0.1:{http}")
            grpcs.append(f"127.0.0.1:{grpc_port}")
        yield LiveCluster([OvsgClient(u, timeout=120) for u in urls], urls, grpcs, workers)
    finally:
        for p in reversed(procs):
            p.stop()


def test_stream_into_one_replica_query_the_other(cluster, tmp_path) -> None:
    scene_id = stream_and_check(cluster.replicas[0], cluster.urls[0], tmp_path)
    assert cluster.replicas[1].get_scene(scene_id)["status"] == "ready"
    cluster.replicas[0].delete_scene(scene_id)


def _grpc_frames(address: str, scene_id: str, frames) -> ingest_pb2.StreamSummary:
    import grpc

    messages = [
        ingest_pb2.LiveFrame(
            scene_id=scene_id,
            color=f.color,
            depth=f.depth,
            world_T_camera=np.asarray(f.world_T_camera).reshape(16),
            index=f.index,
            timestamp=f.timestamp,
        )
        for f in frames
    ]
    with grpc.insecure_channel(address) as channel:
        return ingest_pb2_grpc.IngestStub(channel).StreamFrames(iter(messages), timeout=60)


def _wait(client: OvsgClient, scene_id: str, condition, timeout: float = 120.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        record = client.get_scene(scene_id)
        if condition(record):
            return record
        assert record["status"] == "live" and time.monotonic() < deadline, record
        time.sleep(0.1)


def test_a_worker_killed_mid_stream_loses_no_acknowledged_frame(cluster, tmp_path) -> None:
    scene = make_room_scene(n_frames=24, width=160, height=120, seed=0)
    frames, camera = synthetic_frames(scene), intrinsics(scene)
    a, b = cluster.replicas
    live = a.live_scene(camera, params=E2E_PARAMS)
    # Any replica takes frames, in order: REST to one, gRPC to the other.
    assert live.send_frames(frames[:4])["frames_received"] == 4
    assert b._json("POST", f"/v1/scenes/{live.id}/frames", files=_files(frames[4:8]))["frames_received"] == 8
    assert _grpc_frames(cluster.grpc_addresses[1], live.id, frames[8:12]).frames_received == 12
    record = _wait(a, live.id, lambda r: r["stats"].get("frames_mapped") == 12)
    owner = record["stats"]["live_worker"]
    assert owner in cluster.workers, record

    cluster.workers[owner].kill()  # no hand-back: the job stays pending until reclaimed
    killed_at = time.monotonic()
    assert live.send_frames(frames[12:18])["frames_received"] == 18  # acknowledged with no worker
    record = _wait(b, live.id, lambda r: r["stats"].get("live_worker") not in (None, owner), timeout=60)
    assert time.monotonic() - killed_at >= RECLAIM_S - 0.5, "taken over before the job went idle"
    assert _grpc_frames(cluster.grpc_addresses[0], live.id, frames[18:]).frames_received == 24
    _wait(a, live.id, lambda r: r["stats"].get("frames_mapped") == 24)
    assert a.query(live.id, "the red object", top_k=1)["results"]

    final = live.finish(wait=True, timeout=300)
    assert final["status"] == "ready" and final["stats"]["frames_integrated"] == 24, final
    upload = b.upload(write_replica_folder(frames, camera, tmp_path / "same"), params=E2E_PARAMS)
    assert b.wait(upload["id"], timeout=300)["status"] == "ready"
    assert_same_scene(a, live.id, upload["id"])


def _files(frames) -> list:
    files: list = []
    for k, f in enumerate(frames):
        pose = " ".join(repr(float(v)) for v in np.asarray(f.world_T_camera).reshape(16))
        files += [
            ("color", (f"c{k}", f.color)),
            ("depth", (f"d{k}", f.depth)),
            ("world_T_camera", (None, pose)),
        ]
        files += [("timestamp", (None, repr(f.timestamp))), ("index", (None, str(f.index)))]
    return files
