"""The job bus: a Redis Stream with a consumer group in deployments, a thread-safe queue in
``ovsg serve``. A job is acknowledged only when its scene is ``ready`` or ``failed``; jobs a dead
worker left pending are reclaimed by the next worker after ``reclaim_idle_ms``, and each reclaim
counts as an attempt (the stream's delivery counter). The consumer group is created again
whenever it is gone (a Redis that restarted without its data), so workers never loop on NOGROUP."""

from __future__ import annotations

import abc
import itertools
import logging
import queue
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import redis

from . import keys
from .schemas import IngestJob

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass
class Delivery:
    id: str
    job: IngestJob  # attempt: the job's own count plus the reclaims of this delivery
    # The consumer that held the job before it was reclaimed (it died or hung); None: a new delivery.
    reclaimed_from: str | None = None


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
        reclaim_idle_ms: int = 60 * 1000,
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

    def _grouped(self, call: Callable[[], T]) -> T:
        """``call`` with the consumer group in place; once more after re-creating it if Redis says
        it is gone (NOGROUP: the stream was lost, e.g. a restart without persistence)."""
        self._ensure_group()
        try:
            return call()
        except redis.ResponseError as e:
            if "NOGROUP" not in str(e):
                raise
            log.warning("job stream %s lost its consumer group; creating it again", self.stream)
            self._group_ready = False
            self._ensure_group()
            return call()

    def submit(self, job: IngestJob) -> str:
        return self._grouped(lambda: self.r.xadd(self.stream, {"job": job.model_dump_json()})).decode()

    def claim(self, consumer: str, block_ms: int = 1000) -> Delivery | None:
        return self._grouped(lambda: self._claim(consumer, block_ms))

    def _claim(self, consumer: str, block_ms: int) -> Delivery | None:
        # First take over jobs that another worker claimed and never acknowledged (it died).
        stale = self.r.xpending_range(
            self.stream, self.group, min="-", max="+", count=1, idle=self.reclaim_idle_ms
        )
        if stale:
            # XCLAIM (not JUSTID) moves it to us and counts the delivery; the count says how many
            # workers got this entry, so a job that kills every worker it reaches runs out of attempts.
            entry = stale[0]
            claimed = self.r.xclaim(
                self.stream,
                self.group,
                consumer,
                min_idle_time=self.reclaim_idle_ms,
                message_ids=[entry["message_id"]],
            )
            if claimed and claimed[0][1]:  # another worker may have been faster; a deleted entry is empty
                msg_id, fields = claimed[0]
                job = IngestJob.model_validate_json(fields[b"job"])
                reclaims = int(entry["times_delivered"])  # deliveries before this one
                job = job.model_copy(update={"attempt": job.attempt + reclaims})
                return Delivery(msg_id.decode(), job, reclaimed_from=entry["consumer"].decode())
        resp = self.r.xreadgroup(self.group, consumer, {self.stream: ">"}, count=1, block=block_ms)
        entries = resp[0][1] if resp else []
        if not entries:
            return None
        msg_id, fields = entries[0]
        return Delivery(msg_id.decode(), IngestJob.model_validate_json(fields[b"job"]))

    def touch(self, delivery_id: str, consumer: str) -> None:
        # XCLAIM by the owner with min idle 0 resets the entry's idle time (JUSTID: without
        # counting a delivery).
        self._grouped(
            lambda: self.r.xclaim(
                self.stream,
                self.group,
                consumer,
                min_idle_time=0,
                message_ids=[delivery_id],
                justid=True,
            )
        )

    def ack(self, delivery_id: str) -> None:
        def done() -> None:
            pipe = self.r.pipeline(transaction=True)
            pipe.xack(self.stream, self.group, delivery_id)
            pipe.xdel(self.stream, delivery_id)
            pipe.execute()

        self._grouped(done)

    def release(self, delivery: Delivery, job: IngestJob | None = None) -> str:
        # One transaction: the job is never both pending and queued, nor lost in between.
        def hand_back() -> str:
            pipe = self.r.pipeline(transaction=True)
            pipe.xadd(self.stream, {"job": (job or delivery.job).model_dump_json()})
            pipe.xack(self.stream, self.group, delivery.id)
            pipe.xdel(self.stream, delivery.id)
            new_id, _, _ = pipe.execute()
            return new_id.decode()

        return self._grouped(hand_back)

    def close(self) -> None:
        self.r.close()
