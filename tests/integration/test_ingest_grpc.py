"""gRPC Ingest.StreamFrames on a real server: frames land in the scene's log in order, a bad frame
ends the call naming it (those before stay), finish ends the scene's stream."""

from __future__ import annotations

import grpc
import numpy as np
import pytest

from ovsg.common.auth import KeyRing
from ovsg.common.frames import LocalFrameLog
from ovsg.common.grpc_util import build_server
from ovsg.common.jobs import LocalJobQueue
from ovsg.common.keys import DEFAULT_TENANT
from ovsg.common.schemas import LiveCamera
from ovsg.common.store import LocalStore
from ovsg.query import ingest_grpc
from ovsg.query.live import LiveSceneRequest, create_live_scene
from ovsg.v1 import ingest_pb2, ingest_pb2_grpc
from tests.live_frames import png


@pytest.fixture
def ingest(tmp_path):
    store, frames = LocalStore(tmp_path / "store"), LocalFrameLog()
    server = build_server("127.0.0.1:0", [ingest_grpc.binding(store, frames, KeyRing({}))], "query")
    server.start()
    channel = grpc.insecure_channel(f"127.0.0.1:{server.port}")
    yield store, frames, ingest_pb2_grpc.IngestStub(channel)
    channel.close()
    server.stop()


def _message(scene_id: str, k: int, pose=None) -> ingest_pb2.LiveFrame:
    color = png(np.full((8, 16, 3), k, np.uint8))
    depth = png(np.full((8, 16), 1000 + k, np.uint16))
    return ingest_pb2.LiveFrame(
        scene_id=scene_id,
        color=color,
        depth=depth,
        world_T_camera=np.eye(4).reshape(16) if pose is None else pose,
        index=k,
    )


def test_stream_frames(ingest) -> None:
    store, frames, stub = ingest
    request = LiveSceneRequest(intrinsics=LiveCamera(w=16, h=8, fx=10, fy=10, cx=8, cy=4))
    scene_id = create_live_scene(store, LocalJobQueue(), frames, request, DEFAULT_TENANT).id

    summary = stub.StreamFrames(iter([_message(scene_id, k) for k in range(3)]))
    assert (summary.accepted, summary.frames_received, summary.finished) == (3, 3, False)

    bad = [_message(scene_id, 3), _message(scene_id, 4, pose=[1.0] * 16)]
    with pytest.raises(grpc.RpcError) as err:
        stub.StreamFrames(iter(bad))
    assert err.value.code() is grpc.StatusCode.INVALID_ARGUMENT
    assert "frame 1: world_T_camera" in err.value.details() and "1 frames of this call" in err.value.details()

    summary = stub.StreamFrames(
        iter([_message(scene_id, 5), ingest_pb2.LiveFrame(scene_id=scene_id, finish=True)])
    )
    assert (summary.accepted, summary.frames_received, summary.finished) == (1, 5, True)
    entries = frames.read(scene_id, None, count=10, block_ms=10)
    assert [e.frame.meta.index if e.frame else None for e in entries] == [0, 1, 2, 3, 5, None]

    with pytest.raises(grpc.RpcError) as err:  # no frame after finish
        stub.StreamFrames(iter([_message(scene_id, 6)]))
    assert err.value.code() is grpc.StatusCode.FAILED_PRECONDITION
    with pytest.raises(grpc.RpcError) as err:
        stub.StreamFrames(iter([_message("0123456789abcdef", 0)]))
    assert err.value.code() is grpc.StatusCode.NOT_FOUND
