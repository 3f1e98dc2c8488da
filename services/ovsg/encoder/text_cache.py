"""Text embedding cache: an in-process LRU in front of an optional Redis hash shared by replicas.

Prompt lists and popular queries repeat, and a text forward pass costs as much as a crop's. Redis
is an optimisation only: if it is unreachable the cache logs once and carries on without it.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import numpy as np
import redis

from ..common import keys
from . import metrics

log = logging.getLogger(__name__)

REDIS_RETRY_S = 30.0


class TextEmbeddingCache:
    def __init__(self, model_name: str, dim: int, max_entries: int = 4096, redis_url: str | None = None):
        self._dim = dim
        self._max_entries = max_entries
        self._lru: OrderedDict[str, np.ndarray] = OrderedDict()
        self._lock = threading.Lock()
        self._redis_key = keys.text_embedding_cache(model_name)
        self._redis = redis.Redis.from_url(redis_url, socket_timeout=1.0) if redis_url else None
        self._redis_down_until = 0.0

    def get_many(self, texts: Iterable[str]) -> dict[str, np.ndarray]:
        found: dict[str, np.ndarray] = {}
        missing = []
        with self._lock:
            for text in texts:
                vector = self._lru.get(text)
                if vector is None:
                    missing.append(text)
                else:
                    self._lru.move_to_end(text)
                    found[text] = vector
        remote = self._redis_get(missing) if missing else {}
        self._remember(remote)
        found.update(remote)
        metrics.TEXT_CACHE.labels("hit").inc(len(found))
        metrics.TEXT_CACHE.labels("miss").inc(len(missing) - len(remote))
        return found

    def put_many(self, vectors: Mapping[str, np.ndarray]) -> None:
        self._remember(vectors)
        self._redis_call(
            lambda r: r.hset(self._redis_key, mapping={t: v.tobytes() for t, v in vectors.items()})
        )

    def close(self) -> None:
        if self._redis is not None:
            self._redis.close()

    def _remember(self, vectors: Mapping[str, np.ndarray]) -> None:
        with self._lock:
            for text, vector in vectors.items():
                self._lru[text] = vector
                self._lru.move_to_end(text)
            while len(self._lru) > self._max_entries:
                self._lru.popitem(last=False)

    def _redis_get(self, texts: list[str]) -> dict[str, np.ndarray]:
        values = self._redis_call(lambda r: r.hmget(self._redis_key, texts)) or []
        return {
            text: np.frombuffer(value, dtype=np.float32).copy()
            for text, value in zip(texts, values, strict=False)
            if value is not None and len(value) == self._dim * 4  # ignore entries of another shape
        }

    def _redis_call(self, call: Callable[[redis.Redis], Any]) -> Any:
        if self._redis is None or time.monotonic() < self._redis_down_until:
            return None
        try:
            return call(self._redis)
        except redis.RedisError as e:
            # Skip Redis for a while: a cache must not add a timeout to every request.
            log.warning(
                "text cache: Redis unavailable (%s); in-process cache only for %.0f s", e, REDIS_RETRY_S
            )
            self._redis_down_until = time.monotonic() + REDIS_RETRY_S
            return None
