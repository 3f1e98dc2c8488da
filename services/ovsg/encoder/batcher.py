"""Dynamic batching across concurrent callers: a queue of futures drained by one worker thread.

A batch fires when it holds ``max_batch`` rows or when its oldest request has waited ``max_wait_ms``.
Every request gets exactly one result or one error. If a batch fails, its requests are retried one
by one so that a bad request fails only itself. The queue is bounded (in rows): a full queue answers
Overloaded at once, so callers back off instead of piling up. Written by hand rather than taken
from Ray Serve / Triton because those bring a whole serving runtime for this one loop.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Generic, TypeVar

from ..common.errors import Overloaded, Unavailable
from . import metrics

log = logging.getLogger(__name__)

T = TypeVar("T")
R = TypeVar("R")


@dataclass
class _Request(Generic[T, R]):
    payload: T
    rows: int
    future: Future[R] = field(default_factory=Future)
    enqueued_at: float = field(default_factory=time.monotonic)


class Batcher(Generic[T, R]):
    """``run_batch(payloads) -> results`` (same length, same order) applied to batches of requests.

    ``rows_of(payload)`` is the payload's size in rows (crops, texts); ``max_batch`` and ``max_queue``
    count rows. A request larger than ``max_batch`` runs as a batch of its own.
    """

    def __init__(
        self,
        run_batch: Callable[[Sequence[T]], Sequence[R]],
        rows_of: Callable[[T], int],
        max_batch: int = 64,
        max_wait_ms: float = 5.0,
        max_queue: int = 4096,
        kind: str = "image",
    ):
        if max_batch < 1 or max_queue < 1 or max_wait_ms < 0:
            raise ValueError("max_batch and max_queue must be >= 1 and max_wait_ms >= 0")
        self._run_batch = run_batch
        self._rows_of = rows_of
        self.max_batch = max_batch
        self.max_wait_s = max_wait_ms / 1000.0
        self.max_queue = max_queue
        self._kind = kind
        self._pending: deque[_Request[T, R]] = deque()
        self._pending_rows = 0
        self._closed = False
        self._cond = threading.Condition()
        self._worker = threading.Thread(target=self._loop, name=f"batcher-{kind}", daemon=True)
        self._worker.start()

    def submit(self, payload: T) -> Future[R]:
        return self.submit_many([payload])[0]

    def submit_many(self, payloads: Sequence[T]) -> list[Future[R]]:
        """Queue the payloads of one call together: all of them, or none (Overloaded)."""
        requests: list[_Request[T, R]] = [_Request(p, self._rows_of(p)) for p in payloads]
        rows = sum(r.rows for r in requests)
        with self._cond:
            if self._closed:
                raise Unavailable("encoder is shutting down")
            # An empty queue always admits, so a call larger than max_queue can still run alone.
            if self._pending and self._pending_rows + rows > self.max_queue:
                metrics.REJECTED.labels(self._kind).inc()
                raise Overloaded(
                    f"encoder queue full ({self._pending_rows} {self._kind} rows waiting, limit "
                    f"{self.max_queue}); back off and retry"
                )
            self._pending.extend(requests)
            self._pending_rows += rows
            metrics.QUEUE_DEPTH.labels(self._kind).set(self._pending_rows)
            self._cond.notify()
        return [r.future for r in requests]

    def __call__(self, payload: T) -> R:
        """Submit and wait for the result."""
        return self.submit(payload).result()

    def close(self) -> None:
        """Finish what is queued, then stop the worker; later submits raise Unavailable."""
        with self._cond:
            self._closed = True
            self._cond.notify()
        self._worker.join()

    def _next_batch(self) -> list[_Request[T, R]]:
        """Block until a batch is due; [] once closed and drained."""
        with self._cond:
            while not self._pending and not self._closed:
                self._cond.wait()
            if not self._pending:
                return []
            deadline = self._pending[0].enqueued_at + self.max_wait_s
            while self._pending_rows < self.max_batch and not self._closed:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            batch = [self._pending.popleft()]
            rows = batch[0].rows
            while self._pending and rows + self._pending[0].rows <= self.max_batch:
                request = self._pending.popleft()
                batch.append(request)
                rows += request.rows
            self._pending_rows -= rows
            metrics.QUEUE_DEPTH.labels(self._kind).set(self._pending_rows)
            return batch

    def _loop(self) -> None:
        while batch := self._next_batch():
            self._run(batch)

    def _run(self, batch: list[_Request[T, R]]) -> None:
        live = [r for r in batch if r.future.set_running_or_notify_cancel()]
        if not live:
            return
        try:
            results = self._run_batch([r.payload for r in live])
            if len(results) != len(live):
                raise RuntimeError(f"run_batch returned {len(results)} results for {len(live)} requests")
        except Exception as e:
            if len(live) == 1:
                self._finish(live[0], error=e)
            else:
                log.warning(
                    "batch of %d %s requests failed (%s); retrying one by one", len(live), self._kind, e
                )
                for request in live:
                    self._run_single(request)
            return
        metrics.BATCH_SIZE.labels(self._kind).observe(sum(r.rows for r in live))
        for request, result in zip(live, results, strict=True):
            self._finish(request, result=result)

    def _run_single(self, request: _Request[T, R]) -> None:
        try:
            (result,) = self._run_batch([request.payload])
        except Exception as e:
            self._finish(request, error=e)
            return
        metrics.BATCH_SIZE.labels(self._kind).observe(request.rows)
        self._finish(request, result=result)

    def _finish(
        self, request: _Request[T, R], result: R | None = None, error: BaseException | None = None
    ) -> None:
        metrics.LATENCY.labels(self._kind).observe(time.monotonic() - request.enqueued_at)
        if error is not None:
            request.future.set_exception(error)
        else:
            request.future.set_result(result)  # type: ignore[arg-type]
