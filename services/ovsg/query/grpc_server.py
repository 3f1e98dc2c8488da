"""gRPC ``ovsg.v1.Query``: Search with the same ranking as REST POST /v1/scenes/{id}/query."""

from __future__ import annotations

import grpc

from ..common.grpc_util import create_server as create_grpc_server
from ..common.grpc_util import map_errors
from ..v1 import query_pb2, query_pb2_grpc
from .metrics import SEARCH_SECONDS
from .models import DEFAULT_TOP_K
from .search import Hit, Searcher

SERVICE_NAME = "ovsg.v1.Query"


def _to_proto(hit: Hit) -> query_pb2.SearchHit:
    obj = hit.object
    return query_pb2.SearchHit(
        object_id=obj.id,
        score=hit.score,
        label=obj.label,
        n_points=obj.n_points,
        centroid=obj.centroid,
        aabb_min=obj.aabb_min,
        aabb_max=obj.aabb_max,
    )


class QueryServicer(query_pb2_grpc.QueryServicer):
    def __init__(self, searcher: Searcher):
        self.searcher = searcher

    @map_errors
    def Search(
        self, request: query_pb2.SearchRequest, context: grpc.ServicerContext
    ) -> query_pb2.SearchReply:
        with SEARCH_SECONDS.labels("grpc").time():
            hits = self.searcher.search(request.scene_id, request.text, request.top_k or DEFAULT_TOP_K)
        return query_pb2.SearchReply(results=[_to_proto(hit) for hit in hits])


def create_server(searcher: Searcher, address: str = "[::]:50053") -> tuple[grpc.Server, int]:
    """Build (not start) the server with the standard health check; port 0 picks a free port."""
    server, port, _health = create_grpc_server(
        address,
        lambda s: query_pb2_grpc.add_QueryServicer_to_server(QueryServicer(searcher), s),
        [SERVICE_NAME],
    )
    return server, port
