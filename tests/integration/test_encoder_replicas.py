"""Three encoder replicas as real processes behind one ``ipv4:`` target: load spreads over all of
them, and losing one mid-way loses no request."""

import os
import signal
import subprocess
import sys
import threading
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from ovsg.common.encoder_client import EncoderClient
from ovsg.encoder.probe import ProbeColorModel

S = 64


@dataclass
class Replica:
    process: subprocess.Popen
    port: int
    metrics_port: int

    def encoded_crops(self) -> float:
        with urllib.request.urlopen(f"http://127.0.0.1:{self.metrics_port}/metrics", timeout=5) as resp:
            text = resp.read().decode()
        for family in text_string_to_metric_families(text):
            for sample in family.samples:
                if sample.name == "ovsg_encoder_encoded_total" and sample.labels == {"kind": "image"}:
                    return sample.value
        return 0.0


def start_replica(log_path: Path) -> Replica:
    command = [
        sys.executable,
        "-m",
        "ovsg.encoder",
        "--model",
        "probe-color",
        "--host",
        "127.0.0.1",
        "--port",
        "0",
        "--metrics-port",
        "0",
        "--max-wait-ms",
        "2",
    ]
    with open(log_path, "w") as log:
        process = subprocess.Popen(
            command, stdout=subprocess.PIPE, stderr=log, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}
        )
    line = process.stdout.readline()  # "ovsg-encoder listening port=P metrics_port=M"; "" if it died
    assert line.startswith("ovsg-encoder listening"), f"replica failed to start, see {log_path}"
    fields = dict(part.split("=") for part in line.split()[2:])
    return Replica(process, int(fields["port"]), int(fields["metrics_port"]))


@pytest.fixture()
def replicas(tmp_path: Path) -> Iterator[list[Replica]]:
    started = [start_replica(tmp_path / f"replica{i}.log") for i in range(3)]
    yield started
    for replica in started:
        if replica.process.poll() is None:
            replica.process.send_signal(signal.SIGTERM)  # graceful stop must end the process cleanly
            assert replica.process.wait(timeout=30) == 0


def target(replicas: list[Replica]) -> str:
    return "ipv4:" + ",".join(f"127.0.0.1:{r.port}" for r in replicas)


def random_crops(seed: int, n: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n, S, S, 3), dtype=np.uint8)


def test_load_spreads_over_every_replica(replicas: list[Replica]) -> None:
    probe = ProbeColorModel()
    with EncoderClient(target(replicas), timeout_s=30) as client:
        for call in range(20):
            crops = random_crops(call, 96)  # 3 requests of 32 crops per call
            np.testing.assert_array_equal(client.encode_images(crops), probe.encode_images(crops))
    counts = [r.encoded_crops() for r in replicas]
    assert all(c > 0 for c in counts), counts
    assert sum(counts) == 20 * 96  # every crop encoded exactly once


def test_killing_a_replica_mid_way_loses_no_request(replicas: list[Replica]) -> None:
    probe = ProbeColorModel()
    done = threading.Semaphore(0)
    failures: list[BaseException] = []

    def caller(worker: int, client: EncoderClient) -> None:
        for call in range(15):
            crops = random_crops(1000 * worker + call, 64)
            try:
                np.testing.assert_array_equal(client.encode_images(crops), probe.encode_images(crops))
            except BaseException as e:  # collected and re-raised by the test thread
                failures.append(e)
            done.release()

    with EncoderClient(target(replicas), timeout_s=30) as client:
        threads = [threading.Thread(target=caller, args=(w, client)) for w in range(4)]
        for thread in threads:
            thread.start()
        for _ in range(10):  # let some calls finish, then kill one replica while the rest run
            done.acquire()
        replicas[0].process.kill()
        for thread in threads:
            thread.join(timeout=120)
    assert not failures, failures[:3]
    assert replicas[0].process.wait(timeout=10) == -signal.SIGKILL
    assert all(r.encoded_crops() > 0 for r in replicas[1:])
