"""A Redis of a test's own (a free port, a temporary folder), run with the persistence the deploy
files ship (AOF, fsync every second), that the test can stop and start again under running
services."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import redis

from tests.conftest import free_port

# What docker-compose.yml and deploy/k8s/ovsg.yaml run (tests/unit/test_deploy_files.py checks it).
PERSISTENCE_ARGS = ["--appendonly", "yes", "--appendfsync", "everysec"]


class RedisServer:
    def __init__(self, folder: Path):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.url = f"redis://127.0.0.1:{self.port}/0"
        self.proc: subprocess.Popen | None = None

    def start(self) -> RedisServer:
        args = ["redis-server", "--port", str(self.port), "--bind", "127.0.0.1", "--dir", str(self.folder)]
        log = open(self.folder / "redis.log", "ab")  # noqa: SIM115 - lives as long as the server
        self.proc = subprocess.Popen([*args, "--save", "", *PERSISTENCE_ARGS], stdout=log, stderr=log)
        client = redis.Redis.from_url(self.url)
        deadline = time.monotonic() + 30
        while True:
            try:
                if client.ping() and client.info("persistence")["loading"] == 0:
                    break
            except redis.ConnectionError:
                pass
            assert self.proc.poll() is None, (self.folder / "redis.log").read_text()
            assert time.monotonic() < deadline, "redis-server did not come up"
            time.sleep(0.05)
        client.close()
        return self

    def stop(self, kill: bool = False) -> None:
        """SIGTERM (Redis flushes its AOF and exits) or, with ``kill``, SIGKILL (what survives is
        what fsync wrote: everysec loses at most the last second)."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL if kill else signal.SIGTERM)
            self.proc.wait(30)
        self.proc = None

    def dbsize(self) -> int:
        with redis.Redis.from_url(self.url) as client:
            return int(client.dbsize())
