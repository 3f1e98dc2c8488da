"""gRPC front of the selection service (``ovsg.v1.Selection``) with the standard health check."""

from __future__ import annotations

import logging

import grpc
from grpc_health.v1.health import HealthServicer

from ..common.grpc_util import create_server as create_grpc_server
from ..common.grpc_util import from_matrix, map_errors, serve_until_signal
from ..common.interfaces import EncoderAPI
from ..common.prompts import DEFAULT_TEMPLATE
from ..common.selection_client import (
    SERVICE_NAME,
    geometry_from_proto,
    selected_to_proto,
    view_from_proto,
)
from ..common.store import Store
from ..v1 import selection_pb2, selection_pb2_grpc
from .service import SelectionService

log = logging.getLogger(__name__)


class SelectionServicer(selection_pb2_grpc.SelectionServicer):
    def __init__(self, service: SelectionService) -> None:
        self.service = service

    @map_errors
    def BeginScene(self, request: selection_pb2.BeginSceneRequest, context: grpc.ServicerContext):
        self.service.begin_scene(
            request.scene_id, list(request.entropy_prompts), list(request.label_prompts), request.strategy
        )
        return selection_pb2.BeginSceneReply()

    @map_errors
    def AddViews(self, request: selection_pb2.AddViewsRequest, context: grpc.ServicerContext):
        views = [view_from_proto(v) for v in request.views]
        accepted = self.service.add_views(request.scene_id, views, from_matrix(request.features))
        return selection_pb2.AddViewsReply(accepted=accepted)

    @map_errors
    def FinalizeScene(self, request: selection_pb2.FinalizeSceneRequest, context: grpc.ServicerContext):
        objects = [geometry_from_proto(o) for o in request.objects]
        selected = self.service.finalize_scene(request.scene_id, objects)
        return selection_pb2.FinalizeSceneReply(selected=[selected_to_proto(s) for s in selected])

    @map_errors
    def DropScene(self, request: selection_pb2.DropSceneRequest, context: grpc.ServicerContext):
        return selection_pb2.DropSceneReply(existed=self.service.drop_scene(request.scene_id))


def _build(service: SelectionService, address: str) -> tuple[grpc.Server, int, HealthServicer]:
    servicer = SelectionServicer(service)
    return create_grpc_server(
        address, lambda s: selection_pb2_grpc.add_SelectionServicer_to_server(servicer, s), [SERVICE_NAME]
    )


def create_server(service: SelectionService, address: str) -> tuple[grpc.Server, int]:
    """A server (not started) bound to ``address``; port 0 picks a free port, returned."""
    server, port, _health = _build(service, address)
    return server, port


def serve(
    store: Store,
    encoder: EncoderAPI,
    address: str,
    prompt_template: str = DEFAULT_TEMPLATE,
    grace_s: float = 10.0,
) -> None:
    """Serve until SIGTERM/SIGINT, then stop taking calls and let running ones finish (``grace_s``)."""
    service = SelectionService(store, encoder, prompt_template=prompt_template)
    server, port, health_servicer = _build(service, address)
    serve_until_signal(server, health_servicer, "selection", port, grace_s)
