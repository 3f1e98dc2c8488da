"""gRPC ``ovsg.v1.Query``: Search with the same ranking as REST POST /v1/scenes/{id}/query."""

from __future__ import annotations

import grpc

from ..common.grpc_util import GrpcServer, ServiceBinding, build_server, map_errors
from ..common.limits import DEFAULT_TOP_K, check_text, check_top_k
from ..v1 import query_pb2, query_pb2_grpc
from .metrics import SEARCH_SECONDS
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
            text, top_k = check_text(request.text), check_top_k(request.top_k or DEFAULT_TOP_K)
            hits = self.searcher.search(request.scene_id, text, top_k)
        return query_pb2.SearchReply(results=[_to_proto(hit) for hit in hits])


def binding(searcher: Searcher) -> ServiceBinding:
    return ServiceBinding(query_pb2_grpc.add_QueryServicer_to_server, QueryServicer(searcher), SERVICE_NAME)


def create_server(searcher: Searcher, address: str) -> GrpcServer:
    """The Query server (not started) on ``address``; port 0 picks a free port."""
    return build_server(address, [binding(searcher)], "query")
