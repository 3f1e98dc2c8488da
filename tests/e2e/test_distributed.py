"""The distributed mode as separate processes, the commands docker-compose.yml runs: query,
ingestion, selection and two encoder replicas behind one round-robin target, on real Redis."""

from __future__ import annotations

import re

import httpx
import pytest

from ovsg_client import OvsgClient
from tests.conftest import free_port
from tests.procs import ServiceProcess

from .scene_checks import build_archive, upload_and_check_colours

pytestmark = [pytest.mark.slow, pytest.mark.redis]


def _images_encoded(metrics_url: str) -> float:
    text = httpx.get(metrics_url, timeout=5).text
    total = 0.0
    for line in text.splitlines():
        m = re.match(r'^ovsg_encoder_encoded_total\{kind="image"\} ([0-9.e+]+)$', line)
        if m:
            total += float(m.group(1))
    return total


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    from tests.conftest import TEST_REDIS_URL

    tmp = tmp_path_factory.mktemp("distributed")
    enc_ports, enc_metrics = [free_port(), free_port()], [free_port(), free_port()]
    sel_port, http_port, grpc_port, ing_port = free_port(), free_port(), free_port(), free_port()
    env = {
        "OVSG_REDIS_URL": TEST_REDIS_URL,
        "OVSG_MODEL": "probe-color",
        "OVSG_DATA_DIR": str(tmp / "data"),
        "OVSG_ENCODER_ADDR": "ipv4:" + ",".join(f"127.0.0.1:{p}" for p in enc_ports),
        "OVSG_SELECTION_ADDR": f"127.0.0.1:{sel_port}",
    }
    procs: list[ServiceProcess] = []
    try:
        for i, (port, mport) in enumerate(zip(enc_ports, enc_metrics, strict=True)):
            p = ServiceProcess(
                f"encoder{i}", ["encoder", "--port", str(port), "--metrics-port", str(mport)], tmp, env
            )
            procs.append(p.start())
        for p, port in zip(procs, enc_ports, strict=True):
            p.wait_grpc(f"127.0.0.1:{port}")
        procs.append(ServiceProcess("selection", ["selection", "--port", str(sel_port)], tmp, env).start())
        procs[-1].wait_grpc(f"127.0.0.1:{sel_port}")
        procs.append(
            ServiceProcess("ingestion", ["ingestion", "--http-port", str(ing_port)], tmp, env).start()
        )
        procs[-1].wait_http(f"http://127.0.0.1:{ing_port}/healthz")
        procs.append(
            ServiceProcess(
                "query", ["query", "--port", str(http_port), "--grpc-port", str(grpc_port)], tmp, env
            ).start()
        )
        procs[-1].wait_http(f"http://127.0.0.1:{http_port}/readyz")
        yield {
            "client": OvsgClient(f"http://127.0.0.1:{http_port}"),
            "grpc": f"127.0.0.1:{grpc_port}",
            "encoder_metrics": [f"http://127.0.0.1:{m}/metrics" for m in enc_metrics],
            "procs": procs,
        }
    finally:
        for p in reversed(procs):
            p.stop()


def test_scene_through_all_services_with_two_encoder_replicas(cluster, tmp_path) -> None:
    before = [_images_encoded(u) for u in cluster["encoder_metrics"]]
    scene, archive = build_archive(tmp_path, "replica", "tar")
    scene_id = upload_and_check_colours(cluster["client"], scene, archive)
    after = [_images_encoded(u) for u in cluster["encoder_metrics"]]
    per_replica = [a - b for a, b in zip(after, before, strict=True)]
    # Round robin: both replicas did a real share of the crops.
    assert all(n > 0.2 * sum(per_replica) for n in per_replica), per_replica

    # gRPC Query.Search ranks exactly like REST.
    import grpc

    from ovsg.v1 import query_pb2, query_pb2_grpc

    with grpc.insecure_channel(cluster["grpc"]) as ch:
        reply = query_pb2_grpc.QueryStub(ch).Search(
            query_pb2.SearchRequest(scene_id=scene_id, text="blue", top_k=3), timeout=30
        )
    rest = cluster["client"].query(scene_id, "blue", top_k=3)["results"]
    assert [h.object_id for h in reply.results] == [r["id"] for r in rest]
    cluster["client"].delete_scene(scene_id)
