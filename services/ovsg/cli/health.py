"""``ovsg health``: probe a service the way compose and Kubernetes do (exit 0 when healthy)."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "health",
        help="check a service: gRPC health (host:port) or HTTP /healthz (http://...); exit 0 if healthy",
    )
    p.add_argument("target", help="host:port of a gRPC service, or an http(s):// URL")
    p.add_argument("--service", default="", help="gRPC service name to check (default: the server)")
    p.add_argument("--timeout", type=float, default=3.0)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.target.startswith(("http://", "https://")):
        import httpx

        try:
            ok = httpx.get(args.target, timeout=args.timeout).status_code == 200
        except httpx.HTTPError:
            ok = False
    else:
        from .common.grpc_util import check_health

        ok = check_health(args.target, args.service, timeout=args.timeout)
    print("healthy" if ok else "unhealthy")
    return 0 if ok else 1
