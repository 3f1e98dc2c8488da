"""Text embedding cache: in-process LRU, the shared Redis hash (real Redis, db 15) and the service path."""

import os
import uuid

import numpy as np
import pytest
import redis
from prometheus_client import REGISTRY

from ovsg.common import keys
from ovsg.encoder.service import EncoderService
from ovsg.encoder.text_cache import TextEmbeddingCache

REDIS_URL = os.environ.get("OVSG_TEST_REDIS_URL", "redis://127.0.0.1:6379/15")


def vec(x: float) -> np.ndarray:
    return np.full(4, x, dtype=np.float32)


def encoded_texts() -> float:
    return REGISTRY.get_sample_value("ovsg_encoder_encoded_total", {"kind": "text"}) or 0.0


def test_lru_evicts_least_recently_used() -> None:
    cache = TextEmbeddingCache("m", dim=4, max_entries=2)
    cache.put_many({"a": vec(1), "b": vec(2)})
    assert set(cache.get_many(["a"])) == {"a"}  # touch a: b is now the oldest
    cache.put_many({"c": vec(3)})
    assert set(cache.get_many(["a", "b", "c"])) == {"a", "c"}


@pytest.mark.redis
def test_redis_hash_is_shared_between_replicas() -> None:
    model = f"test-{uuid.uuid4().hex}"
    client = redis.Redis.from_url(REDIS_URL)
    try:
        writer = TextEmbeddingCache(model, dim=4, redis_url=REDIS_URL)
        writer.put_many({"red chair": vec(0.5)})
        reader = TextEmbeddingCache(model, dim=4, redis_url=REDIS_URL)  # another replica: empty LRU
        np.testing.assert_array_equal(reader.get_many(["red chair", "other"])["red chair"], vec(0.5))
        client.hset(keys.text_embedding_cache(model), "bad", b"xx")  # wrong length: ignored
        assert reader.get_many(["bad"]) == {}
    finally:
        client.delete(keys.text_embedding_cache(model))


def test_unreachable_redis_falls_back_to_local_cache() -> None:
    cache = TextEmbeddingCache("m", dim=4, redis_url="redis://127.0.0.1:1/0")  # nothing listens on port 1
    cache.put_many({"a": vec(1)})
    assert set(cache.get_many(["a", "b"])) == {"a"}


def test_service_encodes_each_distinct_text_once() -> None:
    with EncoderService("probe-color") as service:
        before = encoded_texts()
        first = service.encode_texts(["red", "blue", "red", "nothing"])
        assert encoded_texts() - before == 3  # duplicates in one call are encoded once
        second = service.encode_texts(["nothing", "blue", "red"])
        assert encoded_texts() - before == 3  # all cached now
        np.testing.assert_array_equal(second, first[[3, 1, 0]])
        np.testing.assert_array_equal(first[3], np.zeros(8))  # a zero row stays zero through the cache
