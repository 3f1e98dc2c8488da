"""gRPC front of the selection service (``ovsg.v1.Selection``) with the standard health check."""

from __future__ import annotations

import logging

import grpc

from ..common.grpc_util import (
    GrpcServer,
    ServerOptions,
    ServiceBinding,
    build_server,
    from_matrix,
    map_errors,
    token_check,
)
from ..common.selection_client import (
    SERVICE_NAME,
    geometry_from_proto,
    selected_to_proto,
    view_from_proto,
)
from ..v1 import selection_pb2, selection_pb2_grpc
from .service import SelectionService

log = logging.getLogger(__name__)


class SelectionServicer(selection_pb2_grpc.SelectionServicer):
    def __init__(self, service: SelectionService) -> None:
        self.service = service

    @map_errors
    def BeginScene(self, request: selection_pb2.BeginSceneRequest, context: grpc.ServicerContext):
        views = self.service.begin_scene(
            request.scene_id,
            list(request.entropy_prompts),
            list(request.label_prompts),
            request.strategy,
            resume=request.resume,
        )
        return selection_pb2.BeginSceneReply(views=views)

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


def binding(service: SelectionService) -> ServiceBinding:
    return ServiceBinding(
        selection_pb2_grpc.add_SelectionServicer_to_server, SelectionServicer(service), SERVICE_NAME
    )


def create_server(
    service: SelectionService, address: str, options: ServerOptions | None = None, token: str | None = None
) -> GrpcServer:
    """The selection server (not started) on ``address``; port 0 picks a free port. With ``token``
    every call but the health check must carry it (OVSG_INTERNAL_TOKEN)."""
    auth = token_check(token) if token else None
    return build_server(address, [binding(service)], "selection", options=options, auth=auth)
