"""Fixtures shared by every test layer: real Redis, free ports, the shared data folder."""

from __future__ import annotations

import os
import random
import socket
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
REDKITCHEN = SHARED_DATA / "7scenes-redkitchen"
TEST_REDIS_URL = os.environ.get("OVSG_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


_rng = random.Random()


def free_port() -> int:
    """A port a child process can bind a moment later. Not from bind(0): that hands out ports of
    the ephemeral range, which outgoing connections (gRPC, Redis) also take as source ports and so
    steal before the child binds. Picked below that range and checked free on every interface."""
    low, _ = (int(v) for v in Path("/proc/sys/net/ipv4/ip_local_port_range").read_text().split())
    for _ in range(200):
        port = _rng.randrange(max(1024, low - 12000), low)
        with socket.socket() as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                continue
            return port
    raise RuntimeError("no free port found below the ephemeral range")


@pytest.fixture(scope="session", autouse=True)
def _fresh_test_redis_db() -> None:
    """Start every run on an empty test database: scenes, jobs and prompt lists an earlier run left
    there (another model's features, a killed test's jobs) must not change what this run sees. The
    database is the test one (OVSG_TEST_REDIS_URL, db 15 by default), never a service's."""
    import redis

    r = redis.Redis.from_url(TEST_REDIS_URL)
    try:
        r.flushdb()
    except redis.ConnectionError:  # unit tests run without Redis; `redis_url` reports it when needed
        pass
    finally:
        r.close()


@pytest.fixture
def redis_url() -> str:
    """The real Redis the suite runs against (db 15); skips nothing: a missing Redis is an error."""
    import redis

    r = redis.Redis.from_url(TEST_REDIS_URL)
    try:
        r.ping()
    except redis.ConnectionError as e:  # .ci/run starts one; locally: `make redis`
        pytest.fail(f"Redis not reachable at {TEST_REDIS_URL}: {e}. Start it with `make redis`.")
    finally:
        r.close()
    return TEST_REDIS_URL


@pytest.fixture
def scene_id() -> str:
    return uuid.uuid4().hex
