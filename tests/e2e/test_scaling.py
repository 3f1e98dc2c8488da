"""Scaling while scenes run, with real processes on loopback addresses behind a real DNS name.

Encoders are found as ``dns://127.0.0.1:PORT/encoder.ovsg.test:P`` (gRPC's c-ares resolver asking
tests/dns.py), each replica bound to its own loopback address with the same port, as pods behind a
Kubernetes headless Service. Two ingestion workers share the job stream.

- Scale-out: an encoder added under the name while a scene is being encoded serves part of that
  scene (its own ``ovsg_encoder_encoded_total``), with no client restarted: servers close
  connections after ``grpc_max_connection_age_s`` and clients re-resolve.
- Scale-in: while the next scene is being encoded, one encoder leaves the name and gets SIGTERM,
  and so does the ingestion worker that holds the scene. Both exit 0; the worker hands its job
  back with the crop batches selection already holds, the other worker takes it at once (the
  reclaim timeout is an hour here, so nothing else could have), encodes only the rest, and the
  scene ends with the same objects, views and labels as the first one.
"""

from __future__ import annotations

import re
import signal
import time
from pathlib import Path

import httpx
import pytest
import redis

from ovsg.common import keys
from ovsg_client import OvsgClient
from tests.conftest import TEST_REDIS_URL, free_port
from tests.dns import LoopbackDns
from tests.procs import ServiceProcess

from .scene_checks import E2E_PARAMS, build_archive

pytestmark = [pytest.mark.slow, pytest.mark.redis]

# A real CLIP architecture keeps encoding busy long enough to change the replica set under it.
MODEL = "random:ViT-B-32"
# Every view (no budget): the scene must still be encoding when the new replica joins the name.
PARAMS = {**E2E_PARAMS, "max_views": None}
NAME = "encoder.ovsg.test"
ADDRESSES = ["127.0.0.2", "127.0.0.3"]


def encoded(metrics_url: str) -> float:
    # A long timeout: a replica busy with forward passes on a loaded box answers scrapes slowly.
    text = httpx.get(metrics_url, timeout=60).text
    m = re.search(r'^ovsg_encoder_encoded_total\{kind="image"\} ([0-9.e+]+)$', text, re.M)
    return float(m.group(1)) if m else 0.0


def wait_until_encoding(client: OvsgClient, scene_id: str, fraction: float = 0.6) -> None:
    """Until crops of the scene are flowing: the encoding stage spans 0.40-0.95 of the progress and
    its first 30% is view association, so 0.6 means selection already holds some views."""
    deadline = time.monotonic() + 600
    while True:
        rec = client.get_scene(scene_id)
        assert rec["status"] in ("queued", "running"), rec
        if rec["stage"] == "encoding" and rec["progress"] >= fraction:
            return
        assert time.monotonic() < deadline, rec
        time.sleep(0.05)


def owner_of(scene_id: str) -> str:
    """The consumer holding the scene's job (the stream's pending entries list)."""
    r = redis.Redis.from_url(TEST_REDIS_URL)
    try:
        for entry in r.xpending_range(keys.JOBS_STREAM, keys.JOBS_GROUP, "-", "+", 100):
            fields = r.xrange(keys.JOBS_STREAM, entry["message_id"], entry["message_id"])
            if fields and scene_id.encode() in fields[0][1][b"job"]:
                return entry["consumer"].decode()
    finally:
        r.close()
    raise AssertionError(f"no pending job for scene {scene_id}")


def objects(client: OvsgClient, scene_id: str) -> dict[int, tuple]:
    return {o["id"]: (o["n_views"], o["best_view"], o["label"]) for o in client.objects(scene_id)}


def test_encoders_join_and_leave_and_a_worker_hands_its_scene_back(tmp_path: Path) -> None:
    r = redis.Redis.from_url(TEST_REDIS_URL)
    r.delete(keys.JOBS_STREAM)  # jobs an interrupted earlier run left would keep a worker busy
    r.close()
    _, archive = build_archive(tmp_path, "replica", "zip")
    port = free_port()  # free on every interface, so on both loopback addresses
    metrics = [free_port() for _ in ADDRESSES]
    sel_port, http_port, grpc_port = free_port(), free_port(), free_port()
    with LoopbackDns(NAME, ADDRESSES[:1], port=free_port()) as dns:
        env = {
            "OVSG_REDIS_URL": TEST_REDIS_URL,
            "OVSG_MODEL": MODEL,
            "OVSG_DATA_DIR": str(tmp_path / "data"),
            "OVSG_ENCODER_ADDR": dns.target(port),
            "OVSG_SELECTION_ADDR": f"127.0.0.1:{sel_port}",
            "OVSG_GRPC_MAX_CONNECTION_AGE_S": "2",
            "OVSG_JOB_RECLAIM_S": "3600",  # a scene that moves did not wait for a reclaim
            # A busy CI box encodes slowly: no request may time out and restart a scene here.
            "OVSG_GRPC_TIMEOUT_S": "600",
            "OVSG_ENCODE_IN_FLIGHT": "2",
            "GRPC_DNS_RESOLVER": "ares",
        }

        def encoder(i: int) -> ServiceProcess:
            args = ["encoder", "--host", ADDRESSES[i], "--port", str(port), "--metrics-port", str(metrics[i])]
            return ServiceProcess(f"encoder{i}", args, tmp_path, env).start()

        def worker(name: str) -> ServiceProcess:
            args = ["ingestion", "--consumer", name, "--health-port", str(free_port())]
            return ServiceProcess(name, args, tmp_path, env).start()

        procs: list[ServiceProcess] = []
        try:
            procs.append(encoder(0).wait_grpc(f"{ADDRESSES[0]}:{port}", timeout=180))
            procs.append(ServiceProcess("selection", ["selection", "--port", str(sel_port)], tmp_path, env))
            procs[-1].start().wait_grpc(f"127.0.0.1:{sel_port}")
            workers = {name: worker(name) for name in ("worker-a", "worker-b")}
            procs += workers.values()
            query = ["query", "--port", str(http_port), "--grpc-port", str(grpc_port)]
            procs.append(ServiceProcess("query", query, tmp_path, env).start())
            procs[-1].wait_http(f"http://127.0.0.1:{http_port}/readyz")
            client = OvsgClient(f"http://127.0.0.1:{http_port}", timeout=120)
            metric_urls = [f"http://127.0.0.1:{m}/metrics" for m in metrics]

            # Scale-out mid-scene.
            first = client.upload(archive, params=PARAMS)["id"]
            wait_until_encoding(client, first)
            procs.append(encoder(1).wait_grpc(f"{ADDRESSES[1]}:{port}", timeout=180))
            dns.set(ADDRESSES)
            added = time.monotonic()
            first_crop_after = None
            while (rec := client.get_scene(first))["status"] in ("queued", "running"):
                if first_crop_after is None and encoded(metric_urls[1]) > 0:
                    first_crop_after = time.monotonic() - added
                time.sleep(0.1)
            assert rec["status"] == "ready", rec
            served_by_new = encoded(metric_urls[1])
            assert served_by_new > 0, "the encoder added under the DNS name served none of the scene"
            print(f"scale-out: new replica's first crop {first_crop_after} s after it joined the name")

            # Scale-in mid-scene: an encoder leaves the name, the scene's worker stops.
            second = client.upload(archive, params=PARAMS)["id"]
            wait_until_encoding(client, second)
            holder = owner_of(second)
            dns.set(ADDRESSES[1:])
            leaving = procs[0]
            for proc in (leaving, workers[holder]):
                assert proc.proc is not None
                proc.proc.send_signal(signal.SIGTERM)
            stopped = time.monotonic()
            assert workers[holder].proc is not None and leaving.proc is not None
            assert workers[holder].proc.wait(60) == 0, workers[holder].log()
            assert leaving.proc.wait(60) == 0, leaving.log()
            assert f"scene {second} handed back" in workers[holder].log_path.read_text()
            done = client.wait(second, timeout=600)
            print(f"scale-in: scene ready {time.monotonic() - stopped:.1f} s after SIGTERM")
            assert done["status"] == "ready", done
            other = next(name for name in workers if name != holder)
            assert (
                f"scene {second} started by {other} (attempt 1, resuming at"
                in workers[other].log_path.read_text()
            )
            # The views encoded before the hand-back were kept, the rest encoded by the other worker.
            assert 0 < done["stats"]["n_views_resumed"] < done["stats"]["n_views"]
            print(
                f"scale-in: fault-free scene {rec['stats']['seconds_total']} s; handed-back scene "
                f"{done['stats']['seconds_total']} s on the second worker, "
                f"{done['stats']['n_views_resumed']} of {done['stats']['n_views']} views kept"
            )
            assert done["stats"]["n_views"] == rec["stats"]["n_views"]
            assert objects(client, second) == objects(client, first)
            # The store is the suite's shared test Redis: later tests rank every ready scene in it.
            for scene_id in (first, second):
                client.delete_scene(scene_id)
        finally:
            for proc in reversed(procs):
                proc.stop()
