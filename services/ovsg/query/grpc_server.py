"""gRPC ``ovsg.v1.Query``: Search with the same ranking as REST POST /v1/scenes/{id}/query, and Graph
as REST GET /v1/scenes/{id}/graph."""

from __future__ import annotations

import grpc

from ..common.grpc_util import create_server as create_grpc_server
from ..common.grpc_util import map_errors
from ..v1 import query_pb2, query_pb2_grpc
from .graph import load_graph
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


def _graph_to_proto(scene_id: str, searcher: Searcher) -> query_pb2.GraphReply:
    graph = load_graph(searcher.cache, scene_id)
    nodes = [
        query_pb2.GraphNode(
            object_id=o.id,
            label=o.label,
            label_score=o.label_score,
            n_points=o.n_points,
            centroid=o.centroid,
            aabb_min=o.aabb_min,
            aabb_max=o.aabb_max,
        )
        for o in graph.nodes
    ]
    edges = [
        query_pb2.GraphEdge(source=e.source, target=e.target, relation=e.relation, distance=e.distance)
        for e in graph.edges.edges
    ]
    return query_pb2.GraphReply(nodes=nodes, edges=edges, up=graph.edges.up, up_source=graph.edges.up_source)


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

    @map_errors
    def Graph(self, request: query_pb2.GraphRequest, context: grpc.ServicerContext) -> query_pb2.GraphReply:
        return _graph_to_proto(request.scene_id, self.searcher)


def create_server(searcher: Searcher, address: str = "[::]:50053") -> tuple[grpc.Server, int]:
    """Build (not start) the server with the standard health check; port 0 picks a free port."""
    server, port, _health = create_grpc_server(
        address,
        lambda s: query_pb2_grpc.add_QueryServicer_to_server(QueryServicer(searcher), s),
        [SERVICE_NAME],
    )
    return server, port
