"""Prometheus metrics of the query service, on the process's default registry (so ``ovsg serve``
shows every service's metrics at one /metrics)."""

from __future__ import annotations

import time
from typing import Any

from prometheus_client import CONTENT_TYPE_LATEST, REGISTRY, Counter, Histogram, generate_latest
from starlette.responses import Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

_LATENCY_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 10.0)

HTTP_REQUESTS = Counter(
    "ovsg_query_http_requests_total", "HTTP requests answered", ["method", "route", "status"]
)
HTTP_SECONDS = Histogram(
    "ovsg_query_http_request_seconds", "HTTP request latency", ["method", "route"], buckets=_LATENCY_BUCKETS
)
SEARCH_SECONDS = Histogram(
    "ovsg_query_search_seconds",
    "Text search latency: text embedding plus ranking",
    ["transport"],
    buckets=_LATENCY_BUCKETS,
)
UPLOAD_BYTES = Counter("ovsg_query_upload_bytes_total", "Bytes of accepted uploads")
SCENE_CACHE = Counter(
    "ovsg_query_scene_cache_total",
    "Scene lookups: hit (memory, no store read), checked (record read, entry still valid), loaded",
    ["result"],
)
SCENE_CHANGES = Counter(
    "ovsg_query_scene_changes_total", "Scene changes the store's change feed delivered to this process"
)


def metrics_response() -> Response:
    return Response(generate_latest(REGISTRY), media_type=CONTENT_TYPE_LATEST)


class MetricsMiddleware:
    """Counts and times every HTTP request, labelled by its route template (bounded cardinality)."""

    def __init__(self, app: ASGIApp):
        self.app = app
        # Labelled children by (method, route, status): looking them up in prometheus_client per
        # request cost as much as the query's ranking.
        self._children: dict[tuple[str, str, int], tuple[Any, Any]] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        started = time.perf_counter()

        async def send_and_record_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record_status)
        finally:
            route = getattr(scope.get("route"), "path", "unmatched")
            key = (scope["method"], route, status)
            children = self._children.get(key)
            if children is None:
                children = (
                    HTTP_REQUESTS.labels(key[0], route, str(status)),
                    HTTP_SECONDS.labels(key[0], route),
                )
                self._children[key] = children
            children[0].inc()
            children[1].observe(time.perf_counter() - started)
