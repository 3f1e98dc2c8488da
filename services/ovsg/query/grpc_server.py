"""gRPC ``ovsg.v1.Query``: Search and SearchAll, the same rankings as REST POST
/v1/scenes/{id}/query and POST /v1/query, and Graph as REST GET /v1/scenes/{id}/graph.

The API key travels as ``x-api-key`` metadata: with keys set, a call without a right one is
refused (UNAUTHENTICATED, REST's 401 message) before its handler runs, and the key's tenant
scopes every answer as on REST."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import grpc

from ..common.auth import API_KEY_METADATA, KeyRing, metadata_value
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


def _graph_to_proto(scene_id: str, searcher: Searcher, caller: Caller) -> query_pb2.GraphReply:
    graph = load_graph(searcher.cache, scene_id, caller.tenant)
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
    def __init__(self, searcher: Searcher, keys: KeyRing):
        self.searcher = searcher
        self.keys = keys

    def _caller(self, context: grpc.ServicerContext) -> Caller:
        return Caller(self.keys.tenant(metadata_value(context.invocation_metadata(), API_KEY_METADATA)))

    @map_errors
    def Search(
        self, request: query_pb2.SearchRequest, context: grpc.ServicerContext
    ) -> query_pb2.SearchReply:
        with SEARCH_SECONDS.labels("grpc").time():
            text, top_k = check_text(request.text), check_top_k(request.top_k or DEFAULT_TOP_K)
            hits = self.searcher.search(request.scene_id, text, top_k, caller=self._caller(context))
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
            hits = self.searcher.search_scenes(
                text, top_k, caller=self._caller(context), scenes=scenes, min_score=min_score
            )
        return query_pb2.SearchReply(results=[_to_proto(hit) for hit in hits])

    @map_errors
    def Graph(self, request: query_pb2.GraphRequest, context: grpc.ServicerContext) -> query_pb2.GraphReply:
        return _graph_to_proto(request.scene_id, self.searcher, self._caller(context))


def binding(searcher: Searcher, keys: KeyRing) -> ServiceBinding:
    servicer = QueryServicer(searcher, keys)
    return ServiceBinding(query_pb2_grpc.add_QueryServicer_to_server, servicer, SERVICE_NAME)


def create_server(
    searcher: Searcher,
    address: str,
    options: ServerOptions | None = None,
    keys: KeyRing | None = None,
    also: Sequence[ServiceBinding] = (),
) -> GrpcServer:
    """The Query server (not started) on ``address``, with the services in ``also`` (Ingest);
    port 0 picks a free port. ``keys``: the API keys it accepts for every service it serves (None
    or empty: anyone, as the default tenant)."""
    keys = keys or KeyRing({})

    def check(metadata: Sequence[tuple[str, Any]]) -> None:
        keys.tenant(metadata_value(metadata, API_KEY_METADATA))

    auth = check if keys.enabled else None
    return build_server(address, [binding(searcher, keys), *also], "query", options=options, auth=auth)
