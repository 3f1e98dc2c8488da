"""Fixtures shared by every test layer: real Redis, free ports, the shared data folder."""

from __future__ import annotations

import os
import socket
import uuid
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = REPO.parent / "shared" / "data"
REDKITCHEN = SHARED_DATA / "7scenes-redkitchen"
TEST_REDIS_URL = os.environ.get("OVSG_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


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
