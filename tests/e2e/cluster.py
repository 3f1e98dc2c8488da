"""The distributed mode as separate processes — the commands docker-compose.yml runs: encoder
replicas, selection, ingestion and query on real Redis."""

from __future__ import annotations

import re
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from ovsg_client import OvsgClient
from tests.conftest import TEST_REDIS_URL, free_port
from tests.procs import ServiceProcess

# As a deployment runs it: internal gRPC behind the service token, the public API behind a key.
INTERNAL_TOKEN = "e2e-internal-token"
API_KEY = "e2e-key"


@dataclass
class Cluster:
    client: OvsgClient
    grpc_address: str
    encoders: list[ServiceProcess]
    encoder_metrics: list[str]
    selection_address: str
    encoder_addresses: list[str]

    def images_encoded(self) -> list[float]:
        """Per replica: crops its model has encoded (the Prometheus counter)."""
        counts = []
        for url in self.encoder_metrics:
            text = httpx.get(url).text
            m = re.search(r'^ovsg_encoder_encoded_total\{kind="image"\} ([0-9.e+]+)$', text, re.M)
            counts.append(float(m.group(1)) if m else 0.0)
        return counts


def _encoder_args(port: int, metrics_port: int) -> list[str]:
    # As docker-compose.yml runs it: text embeddings shared through Redis (OVSG_REDIS_URL).
    return ["encoder", "--port", str(port), "--metrics-port", str(metrics_port), "--text-cache-shared"]


@contextmanager
def running_cluster(tmp: Path, model: str, n_encoders: int):
    enc_ports = [free_port() for _ in range(n_encoders)]
    enc_metrics = [free_port() for _ in range(n_encoders)]
    sel_port, http_port, grpc_port, ing_port = free_port(), free_port(), free_port(), free_port()
    env = {
        "OVSG_REDIS_URL": TEST_REDIS_URL,
        "OVSG_MODEL": model,
        "OVSG_DATA_DIR": str(tmp / "data"),
        "OVSG_ENCODER_ADDR": "ipv4:" + ",".join(f"127.0.0.1:{p}" for p in enc_ports),
        "OVSG_SELECTION_ADDR": f"127.0.0.1:{sel_port}",
        "OVSG_INTERNAL_TOKEN": INTERNAL_TOKEN,
        "OVSG_API_KEYS": f"e2e:{API_KEY}",
    }
    procs: list[ServiceProcess] = []
    try:
        encoders = [
            ServiceProcess(f"encoder{i}", _encoder_args(p, m), tmp, env).start()
            for i, (p, m) in enumerate(zip(enc_ports, enc_metrics, strict=True))
        ]
        procs.extend(encoders)
        for proc, port in zip(encoders, enc_ports, strict=True):
            proc.wait_grpc(f"127.0.0.1:{port}", timeout=180)
        procs.append(ServiceProcess("selection", ["selection", "--port", str(sel_port)], tmp, env).start())
        procs[-1].wait_grpc(f"127.0.0.1:{sel_port}")
        procs.append(
            ServiceProcess("ingestion", ["ingestion", "--health-port", str(ing_port)], tmp, env).start()
        )
        procs[-1].wait_http(f"http://127.0.0.1:{ing_port}/healthz")
        query_args = ["query", "--port", str(http_port), "--grpc-port", str(grpc_port)]
        procs.append(ServiceProcess("query", query_args, tmp, env).start())
        procs[-1].wait_http(f"http://127.0.0.1:{http_port}/readyz")
        yield Cluster(
            client=OvsgClient(f"http://127.0.0.1:{http_port}", api_key=API_KEY, timeout=120),
            grpc_address=f"127.0.0.1:{grpc_port}",
            encoders=encoders,
            encoder_metrics=[f"http://127.0.0.1:{m}/metrics" for m in enc_metrics],
            selection_address=f"127.0.0.1:{sel_port}",
            encoder_addresses=[f"127.0.0.1:{p}" for p in enc_ports],
        )
    finally:
        for p in reversed(procs):
            p.stop()
