"""A DNS server on 127.0.0.1 for tests (dnslib): one name answered with a list of IPv4 addresses the
test changes while clients run, as Docker's DNS or a Kubernetes headless Service do when replicas
come and go. gRPC clients reach it with a ``dns://127.0.0.1:PORT/NAME:PORT`` target (c-ares)."""

from __future__ import annotations

import threading

from dnslib import QTYPE, RR, A
from dnslib.server import BaseResolver, DNSLogger, DNSServer


class _Resolver(BaseResolver):
    def __init__(self, name: str, addresses: list[str]):
        self.name = name.rstrip(".")
        self._addresses = list(addresses)
        self._lock = threading.Lock()
        self.queries = 0

    def set(self, addresses: list[str]) -> None:
        with self._lock:
            self._addresses = list(addresses)

    def resolve(self, request, handler):  # type: ignore[no-untyped-def]
        reply = request.reply()
        question = request.q
        if str(question.qname).rstrip(".") == self.name and question.qtype in (QTYPE.A, QTYPE.ANY):
            with self._lock:
                self.queries += 1
                for address in self._addresses:
                    reply.add_answer(RR(question.qname, QTYPE.A, rdata=A(address), ttl=1))
        return reply


class LoopbackDns:
    """``with LoopbackDns("encoder.ovsg.test", ["127.0.0.2"]) as dns: ... dns.set([...])``."""

    def __init__(self, name: str, addresses: list[str], port: int):
        self.resolver = _Resolver(name, addresses)
        self.port = port
        self._server = DNSServer(
            self.resolver, port=port, address="127.0.0.1", logger=DNSLogger(log="-request,-reply,-truncated")
        )

    def target(self, service_port: int) -> str:
        return f"dns://127.0.0.1:{self.port}/{self.resolver.name}:{service_port}"

    def set(self, addresses: list[str]) -> None:
        self.resolver.set(addresses)

    def __enter__(self) -> LoopbackDns:
        self._server.start_thread()
        return self

    def __exit__(self, *exc: object) -> None:
        self._server.stop()
