"""gRPC ``ovsg.v1.Ingest``: StreamFrames, a live scene's frames at sensor rate over one call, with
the checks and log of REST POST /v1/scenes/{id}/frames (ovsg.query.live)."""

from __future__ import annotations

from collections.abc import Iterator

import grpc

from ..common import keys
from ..common.auth import API_KEY_METADATA, KeyRing, metadata_value
from ..common.errors import InvalidInput
from ..common.frames import FrameLog
from ..common.grpc_util import ServiceBinding, map_errors
from ..common.store import Store
from ..v1 import ingest_pb2, ingest_pb2_grpc
from .live import check_frame, live_setup
from .scope import Caller

SERVICE_NAME = "ovsg.v1.Ingest"


class IngestServicer(ingest_pb2_grpc.IngestServicer):
    def __init__(self, store: Store, frames: FrameLog, keys: KeyRing):
        self.store, self.frames, self.keys = store, frames, keys

    @map_errors
    def StreamFrames(
        self, request_iterator: Iterator[ingest_pb2.LiveFrame], context: grpc.ServicerContext
    ) -> ingest_pb2.StreamSummary:
        scene_id, accepted, received, finished = "", 0, 0, False
        setup = None
        for k, message in enumerate(request_iterator):
            if setup is None:
                scene_id = keys.check_scene_id(message.scene_id)
                key = metadata_value(context.invocation_metadata(), API_KEY_METADATA)
                setup = live_setup(self.store, self.frames, scene_id, Caller(self.keys.tenant(key)))
            elif message.scene_id not in ("", scene_id):
                raise InvalidInput(f"frame {k}: scene_id: one call streams one scene ({scene_id})")
            if message.finish:
                received, finished = self.frames.finish(scene_id), True
                break
            timestamp = message.timestamp if message.HasField("timestamp") else None
            index = message.index if message.HasField("index") else None
            try:
                frame = check_frame(
                    k, setup, message.color, message.depth, list(message.world_T_camera), timestamp, index
                )
            except InvalidInput as e:
                raise InvalidInput(
                    f"{e.message} ({accepted} frames of this call were accepted before it)"
                ) from e
            received = self.frames.append(scene_id, [frame])
            accepted += 1
        if setup is None:
            raise InvalidInput("the stream had no message")
        return ingest_pb2.StreamSummary(
            scene_id=scene_id, accepted=accepted, frames_received=received, finished=finished
        )


def binding(store: Store, frames: FrameLog, keys: KeyRing) -> ServiceBinding:
    """``keys``: those of the Query server it shares a port with (its tenant scopes the scene)."""
    return ServiceBinding(
        ingest_pb2_grpc.add_IngestServicer_to_server, IngestServicer(store, frames, keys), SERVICE_NAME
    )
