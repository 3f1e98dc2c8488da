"""The distributed mode as separate processes — the commands docker-compose.yml runs: encoder
replicas, selection, ingestion and query on real Redis."""

from __future__ import annotations

import re
from contextlib import contextmanager
from dataclasses import dataclass, field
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
    selection_address: str  # the first replica
    encoder_addresses: list[str]
    env: dict[str, str]
    tmp: Path
    selections: list[ServiceProcess] = field(default_factory=list)
    selection_addresses: list[str] = field(default_factory=list)
    procs: list[ServiceProcess] = field(default_factory=list)  # stopped, last first, at the end

    def start_ingestion(self, consumer: str, wait: bool = True) -> ServiceProcess:
        """One more ingestion worker, named ``consumer`` in the job group (and its log file)."""
        port = free_port()
        args = ["ingestion", "--health-port", str(port), "--consumer", consumer]
        proc = ServiceProcess(consumer, args, self.tmp, self.env).start()
        self.procs.append(proc)
        if wait:
            proc.wait_http(f"http://127.0.0.1:{port}/healthz")
        return proc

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


def selection_process(tmp: Path, env: dict[str, str], index: int, port: int) -> ServiceProcess:
    """Selection replica ``index`` on ``port``, started and serving."""
    name = "selection" if index == 0 else f"selection{index}"
    proc = ServiceProcess(name, ["selection", "--port", str(port)], tmp, env).start()
    return proc.wait_grpc(f"127.0.0.1:{port}")


@contextmanager
def running_cluster(
    tmp: Path,
    model: str,
    n_encoders: int,
    redis_url: str = TEST_REDIS_URL,
    env_overrides: dict[str, str] | None = None,
    ingestion: bool = True,
    n_selection: int = 1,
):
    """encoders, selection replicas, one ingestion worker (unless ``ingestion`` is False: the test
    starts its own with Cluster.start_ingestion) and query."""
    enc_ports = [free_port() for _ in range(n_encoders)]
    enc_metrics = [free_port() for _ in range(n_encoders)]
    sel_ports = [free_port() for _ in range(n_selection)]
    http_port, grpc_port = free_port(), free_port()
    env = {
        "OVSG_REDIS_URL": redis_url,
        "OVSG_MODEL": model,
        "OVSG_DATA_DIR": str(tmp / "data"),
        "OVSG_ENCODER_ADDR": "ipv4:" + ",".join(f"127.0.0.1:{p}" for p in enc_ports),
        "OVSG_SELECTION_ADDR": "ipv4:" + ",".join(f"127.0.0.1:{p}" for p in sel_ports),
        "OVSG_INTERNAL_TOKEN": INTERNAL_TOKEN,
        "OVSG_API_KEYS": f"e2e:{API_KEY}",
        **(env_overrides or {}),
    }
    procs: list[ServiceProcess] = []
    cluster: Cluster | None = None
    try:
        encoders = [
            ServiceProcess(f"encoder{i}", _encoder_args(p, m), tmp, env).start()
            for i, (p, m) in enumerate(zip(enc_ports, enc_metrics, strict=True))
        ]
        procs.extend(encoders)
        for proc, port in zip(encoders, enc_ports, strict=True):
            proc.wait_grpc(f"127.0.0.1:{port}", timeout=180)
        selections = [selection_process(tmp, env, i, port) for i, port in enumerate(sel_ports)]
        procs.extend(selections)
        query_args = ["query", "--port", str(http_port), "--grpc-port", str(grpc_port)]
        procs.append(ServiceProcess("query", query_args, tmp, env).start())
        procs[-1].wait_http(f"http://127.0.0.1:{http_port}/readyz")
        cluster = Cluster(
            client=OvsgClient(f"http://127.0.0.1:{http_port}", api_key=API_KEY, timeout=120),
            grpc_address=f"127.0.0.1:{grpc_port}",
            encoders=encoders,
            encoder_metrics=[f"http://127.0.0.1:{m}/metrics" for m in enc_metrics],
            selection_address=f"127.0.0.1:{sel_ports[0]}",
            selections=selections,
            selection_addresses=[f"127.0.0.1:{p}" for p in sel_ports],
            encoder_addresses=[f"127.0.0.1:{p}" for p in enc_ports],
            env=env,
            tmp=tmp,
        )
        if ingestion:
            cluster.start_ingestion("ingestion")
        yield cluster
    finally:
        for p in reversed([*procs, *(cluster.procs if cluster else [])]):
            p.stop()
