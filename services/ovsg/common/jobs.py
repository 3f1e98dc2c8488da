"""The job bus: a Redis Stream with a consumer group in deployments, a thread-safe queue in
``ovsg serve``. A job is acknowledged only when its scene is ``ready`` or ``failed``; jobs a dead
worker left pending are reclaimed by the next worker after ``reclaim_idle_ms``."""

from __future__ import annotations

import abc
import itertools
import queue
from dataclasses import dataclass
from typing import Any

import redis

from . import keys
from .schemas import IngestJob


@dataclass
class Delivery:
    id: str
    job: IngestJob


class JobQueue(abc.ABC):
    @abc.abstractmethod
    def submit(self, job: IngestJob) -> str: ...

    @abc.abstractmethod
    def claim(self, consumer: str, block_ms: int = 1000) -> Delivery | None: ...

    @abc.abstractmethod
    def ack(self, delivery_id: str) -> None: ...

    def touch(self, delivery_id: str, consumer: str) -> None:  # noqa: B027 - optional hook
        """Tell the bus the job is still being worked on (keeps it from being reclaimed)."""

    def release(self, delivery: Delivery, job: IngestJob | None = None) -> str:
        """Hand a claimed job back unfinished (its worker is shutting down), as ``job`` if given
        (e.g. with a resume point): any worker can take it at once, with the same attempt count.
        Returns the new delivery id."""
        new_id = self.submit(job or delivery.job)
        self.ack(delivery.id)
        return new_id

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


class LocalJobQueue(JobQueue):
    def __init__(self) -> None:
        self._q: queue.Queue[Delivery] = queue.Queue()
        self._ids = itertools.count(1)

    def submit(self, job: IngestJob) -> str:
        d = Delivery(str(next(self._ids)), job)
        self._q.put(d)
        return d.id

    def claim(self, consumer: str, block_ms: int = 1000) -> Delivery | None:
        try:
            return self._q.get(timeout=block_ms / 1000)
        except queue.Empty:
            return None

    def ack(self, delivery_id: str) -> None:
        pass


class RedisJobQueue(JobQueue):
    def __init__(
        self,
        url: str,
        reclaim_idle_ms: int = 15 * 60 * 1000,
        stream: str | None = None,
        group: str | None = None,
    ):
        """``stream`` and ``group``: the upload jobs by default; live scenes have a bus of their own
        (``keys.LIVE_JOBS_STREAM``) so that a long live scene never holds an upload up."""
        # Any: redis-py types every reply as bytes | str | Awaitable; this client returns bytes.
        self.r: Any = redis.Redis.from_url(url)
        self.stream, self.group = stream or keys.JOBS_STREAM, group or keys.JOBS_GROUP
        self.reclaim_idle_ms = reclaim_idle_ms
        self._group_ready = False

    def _ensure_group(self) -> None:
        if self._group_ready:
            return
        try:
            self.r.xgroup_create(self.stream, self.group, id="0", mkstream=True)
        except redis.ResponseError as e:
            if "BUSYGROUP" not in str(e):
                raise
        self._group_ready = True

    def submit(self, job: IngestJob) -> str:
        self._ensure_group()
        return self.r.xadd(self.stream, {"job": job.model_dump_json()}).decode()

    def claim(self, consumer: str, block_ms: int = 1000) -> Delivery | None:
        self._ensure_group()
        # First take over jobs that another worker claimed and never acknowledged (it died).
        _, stale, _ = self.r.xautoclaim(
            self.stream, self.group, consumer, min_idle_time=self.reclaim_idle_ms, count=1
        )
        entries = stale
        if not entries:
            resp = self.r.xreadgroup(self.group, consumer, {self.stream: ">"}, count=1, block=block_ms)
            entries = resp[0][1] if resp else []
        if not entries:
            return None
        msg_id, fields = entries[0]
        job = IngestJob.model_validate_json(fields[b"job"])
        return Delivery(msg_id.decode(), job)

    def touch(self, delivery_id: str, consumer: str) -> None:
        # XCLAIM by the owner with min idle 0 resets the entry's idle time.
        self.r.xclaim(
            self.stream,
            self.group,
            consumer,
            min_idle_time=0,
            message_ids=[delivery_id],
            justid=True,
        )

    def ack(self, delivery_id: str) -> None:
        pipe = self.r.pipeline(transaction=True)
        pipe.xack(self.stream, self.group, delivery_id)
        pipe.xdel(self.stream, delivery_id)
        pipe.execute()

    def release(self, delivery: Delivery, job: IngestJob | None = None) -> str:
        # One transaction: the job is never both pending and queued, nor lost in between.
        self._ensure_group()
        pipe = self.r.pipeline(transaction=True)
        pipe.xadd(self.stream, {"job": (job or delivery.job).model_dump_json()})
        pipe.xack(self.stream, self.group, delivery.id)
        pipe.xdel(self.stream, delivery.id)
        new_id, _, _ = pipe.execute()
        return new_id.decode()

    def close(self) -> None:
        self.r.close()
