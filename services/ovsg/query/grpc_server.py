"""gRPC ``ovsg.v1.Query``: Search and SearchAll, the same rankings as REST POST
/v1/scenes/{id}/query and POST /v1/query, and Graph as REST GET /v1/scenes/{id}/graph."""

from __future__ import annotations

from collections.abc import Sequence

import grpc

from ..common.errors import InvalidInput
from ..common.grpc_util import GrpcServer, ServerOptions, ServiceBinding, build_server, map_errors
from ..common.limits import DEFAULT_TOP_K, check_scene_ids, check_text, check_top_k
from ..v1 import query_pb2, query_pb2_grpc
from .graph import load_graph
from .metrics import SEARCH_SECONDS
from .scope import Caller
from .search import Hit, Searcher

SERVICE_NAME = "ovsg.v1.Query"


def _to_proto(hit: Hit) -> query_pb2.SearchHit:
    obj = hit.object
    return query_pb2.SearchHit(
        scene_id=hit.scene_id,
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
            text, top_k = check_text(request.text), check_top_k(request.top_k or DEFAULT_TOP_K)
            hits = self.searcher.search(request.scene_id, text, top_k)
        return query_pb2.SearchReply(results=[_to_proto(hit) for hit in hits])

    @map_errors
    def SearchAll(
        self, request: query_pb2.SearchAllRequest, context: grpc.ServicerContext
    ) -> query_pb2.SearchReply:
        with SEARCH_SECONDS.labels("grpc").time():
            text, top_k = check_text(request.text), check_top_k(request.top_k or DEFAULT_TOP_K)
            scenes = check_scene_ids(request.scene_ids) or None
            min_score = request.min_score if request.HasField("min_score") else None
            if min_score is not None and not -1.0 <= min_score <= 1.0:
                raise InvalidInput(f"min_score must be between -1 and 1, got {min_score}")
            # Calls come from inside the deployment (no API key): the scope of an anonymous caller.
            hits = self.searcher.search_scenes(
                text, top_k, caller=Caller(), scenes=scenes, min_score=min_score
            )
        return query_pb2.SearchReply(results=[_to_proto(hit) for hit in hits])

    @map_errors
    def Graph(self, request: query_pb2.GraphRequest, context: grpc.ServicerContext) -> query_pb2.GraphReply:
        return _graph_to_proto(request.scene_id, self.searcher)


def binding(searcher: Searcher) -> ServiceBinding:
    return ServiceBinding(query_pb2_grpc.add_QueryServicer_to_server, QueryServicer(searcher), SERVICE_NAME)


def create_server(
    searcher: Searcher,
    address: str,
    options: ServerOptions | None = None,
    also: Sequence[ServiceBinding] = (),
) -> GrpcServer:
    """The Query server (not started) on ``address``, with the services in ``also`` (Ingest);
    port 0 picks a free port."""
    return build_server(address, [binding(searcher), *also], "query", options=options)
