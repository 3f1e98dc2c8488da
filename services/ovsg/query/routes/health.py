"""Liveness, readiness and Prometheus metrics (outside /v1: never behind the API key; /metrics can
be closed with ``public_metrics``)."""

from __future__ import annotations

from fastapi import APIRouter, Response

from ...common.errors import Unavailable
from ..deps import Context
from ..metrics import metrics_response

router = APIRouter(tags=["health"])
metrics_router = APIRouter(tags=["health"])  # only with public_metrics


@router.get("/healthz")
def healthz() -> dict[str, str]:
    """The process answers."""
    return {"status": "ok"}


@router.get("/readyz")
def readyz(ctx: Context) -> dict[str, object]:
    """The store answers a ping and the encoder its model info; 503 naming what failed otherwise."""
    problems = []
    try:
        if not ctx.store.ping():
            problems.append("store: ping failed")
    except Exception as e:  # any failure means not ready; the message says which
        problems.append(f"store: {type(e).__name__}: {e}")
    try:
        info = ctx.encoder.info()
    except Exception as e:
        problems.append(f"encoder: {type(e).__name__}: {e}")
    if problems:
        raise Unavailable("not ready: " + "; ".join(problems))
    return {"status": "ready", "encoder": {"model": info.name, "dim": info.dim}}


@metrics_router.get("/metrics", response_class=Response)
def metrics() -> Response:
    return metrics_response()
