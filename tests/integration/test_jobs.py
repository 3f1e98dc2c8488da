"""The job bus on real Redis: consumer group delivery, ack, reclaim of a dead worker's job."""

from __future__ import annotations

import time
import uuid

import redis

from ovsg.common import keys
from ovsg.common.jobs import LocalJobQueue, RedisJobQueue
from ovsg.common.schemas import IngestJob, ResumePoint


def _isolated_stream(monkeypatch) -> str:
    name = f"ovsg:test-jobs:{uuid.uuid4().hex}"
    monkeypatch.setattr(keys, "JOBS_STREAM", name)
    return name


def test_redis_queue_delivers_once_and_acks(redis_url: str, monkeypatch) -> None:
    stream = _isolated_stream(monkeypatch)
    q = RedisJobQueue(redis_url)
    job = IngestJob(scene_id="s1", upload_path="/tmp/x")
    q.submit(job)
    d = q.claim("w1", block_ms=100)
    assert d is not None and d.job == job
    assert q.claim("w2", block_ms=100) is None  # not delivered twice while pending
    q.ack(d.id)
    r = redis.Redis.from_url(redis_url)
    assert r.xlen(stream) == 0
    assert r.xpending(stream, keys.JOBS_GROUP)["pending"] == 0
    r.delete(stream)


def test_redis_queue_reclaims_a_dead_workers_job(redis_url: str, monkeypatch) -> None:
    stream = _isolated_stream(monkeypatch)
    q = RedisJobQueue(redis_url, reclaim_idle_ms=200)
    q.submit(IngestJob(scene_id="s2", upload_path="/tmp/y"))
    first = q.claim("dead-worker", block_ms=100)
    assert first is not None
    time.sleep(0.3)
    q.touch(first.id, "dead-worker")  # a live worker's heartbeat keeps it...
    assert q.claim("other", block_ms=50) is None
    time.sleep(0.3)  # ...a dead one's job goes to the next worker
    again = q.claim("other", block_ms=100)
    assert again is not None and again.id == first.id and again.job.scene_id == "s2"
    q.ack(again.id)
    redis.Redis.from_url(redis_url).delete(stream)


def test_local_queue_fifo() -> None:
    q = LocalJobQueue()
    for i in range(3):
        q.submit(IngestJob(scene_id=f"s{i}", upload_path="p"))
    assert [q.claim("w").job.scene_id for _ in range(3)] == ["s0", "s1", "s2"]
    assert q.claim("w", block_ms=10) is None


def test_release_hands_a_job_to_the_next_worker_at_once(redis_url: str, monkeypatch) -> None:
    stream = _isolated_stream(monkeypatch)
    q = RedisJobQueue(redis_url, reclaim_idle_ms=3_600_000)
    q.submit(IngestJob(scene_id="s3", upload_path="/tmp/z"))
    first = q.claim("stopping-worker", block_ms=100)
    assert first is not None
    resume = ResumePoint(n_views=10, n_batches=2, batches_done=[0], views_done=8)
    q.release(first, first.job.model_copy(update={"resume": resume}))
    again = q.claim("other", block_ms=100)  # no reclaim timeout: a new delivery
    assert again is not None and again.id != first.id and again.job.resume == resume
    r = redis.Redis.from_url(redis_url)
    assert r.xpending(stream, keys.JOBS_GROUP)["pending"] == 1  # only the new delivery
    q.ack(again.id)
    r.delete(stream)


def test_each_reclaim_counts_as_an_attempt(redis_url: str, monkeypatch) -> None:
    """reclaim_idle_ms=0: every pending entry counts as its worker's death, with no waiting."""
    stream = _isolated_stream(monkeypatch)
    q = RedisJobQueue(redis_url, reclaim_idle_ms=0)
    q.submit(IngestJob(scene_id="s4", upload_path="/tmp/w", attempt=1))  # one transient retry already
    first = q.claim("w1", block_ms=100)
    assert first is not None and first.reclaimed_from is None and first.job.attempt == 1
    second = q.claim("w2", block_ms=100)  # w1 "died": its job is taken over
    assert second is not None and second.id == first.id
    assert (second.reclaimed_from, second.job.attempt) == ("w1", 2)
    q.touch(second.id, "w2")  # a heartbeat is not a delivery
    third = q.claim("w3", block_ms=100)
    assert third is not None and (third.reclaimed_from, third.job.attempt) == ("w2", 3)
    q.ack(third.id)
    assert q.claim("w4", block_ms=50) is None
    redis.Redis.from_url(redis_url).delete(stream)


def test_a_lost_consumer_group_is_created_again(redis_url: str, monkeypatch) -> None:
    """Issue 10: Redis restarted without its data, the worker looped on NOGROUP for good."""
    stream = _isolated_stream(monkeypatch)
    producer, worker = RedisJobQueue(redis_url), RedisJobQueue(redis_url)
    producer.submit(IngestJob(scene_id="before", upload_path="/tmp/a"))
    assert worker.claim("w", block_ms=100) is not None  # both now believe the group exists
    r = redis.Redis.from_url(redis_url)
    r.delete(stream)  # what a restart without persistence leaves: no stream, no group
    assert worker.claim("w", block_ms=50) is None  # no NOGROUP: the group is made again
    producer.submit(IngestJob(scene_id="after", upload_path="/tmp/b"))
    again = worker.claim("w", block_ms=100)
    assert again is not None and again.job.scene_id == "after"
    r.delete(stream)
    producer.submit(IngestJob(scene_id="third", upload_path="/tmp/c"))  # submit re-creates it too
    r.delete(stream)
    worker.ack(again.id)  # an ack into a lost group is no error either
    r.delete(stream)
