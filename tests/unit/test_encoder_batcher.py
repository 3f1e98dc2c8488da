"""Dynamic batcher: real threads, a real worker; run_batch is a small pure function."""

import threading
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import pytest

from ovsg.common.errors import Overloaded, Unavailable
from ovsg.encoder.batcher import Batcher


class Recorder:
    """run_batch that doubles every number, remembers batch sizes and refuses negative numbers."""

    def __init__(self) -> None:
        self.batches: list[list[list[int]]] = []
        self.started = threading.Event()  # a batch reached run_batch
        self.release = threading.Event()  # cleared: run_batch blocks until set
        self.release.set()

    def __call__(self, payloads: Sequence[list[int]]) -> list[list[int]]:
        self.started.set()
        self.release.wait()
        self.batches.append(list(payloads))
        if any(x < 0 for p in payloads for x in p):
            raise ValueError("negative input")
        return [[2 * x for x in p] for p in payloads]


def test_concurrent_callers_share_batches_and_each_gets_its_own_result() -> None:
    run = Recorder()
    batcher = Batcher(run, len, max_batch=16, max_wait_ms=50, max_queue=1000)
    with ThreadPoolExecutor(32) as pool:
        results = list(pool.map(lambda i: batcher([i, i + 1000]), range(200)))
    batcher.close()
    assert results == [[2 * i, 2 * (i + 1000)] for i in range(200)]
    assert len(run.batches) < 200  # callers were batched together
    assert all(sum(len(p) for p in batch) <= 16 for batch in run.batches)
    assert sorted(x for batch in run.batches for p in batch for x in p) == sorted(
        [*range(200), *range(1000, 1200)]
    )  # every request ran exactly once


def test_bad_request_fails_only_itself() -> None:
    run = Recorder()
    run.release.clear()  # hold the worker so that all requests land in one batch
    batcher = Batcher(run, len, max_batch=64, max_wait_ms=1000, max_queue=1000)
    blocker = batcher.submit([0])
    futures = [batcher.submit([i]) for i in (1, -2, 3)]
    run.release.set()
    assert blocker.result() == [0]
    assert futures[0].result() == [2]
    with pytest.raises(ValueError, match="negative"):
        futures[1].result()
    assert futures[2].result() == [6]
    batcher.close()


def test_request_larger_than_max_batch_runs_alone() -> None:
    run = Recorder()
    batcher = Batcher(run, len, max_batch=4, max_wait_ms=1, max_queue=100)
    assert batcher(list(range(10))) == [2 * x for x in range(10)]
    assert run.batches == [[list(range(10))]]
    batcher.close()


def test_lone_request_fires_after_max_wait() -> None:
    batcher = Batcher(Recorder(), len, max_batch=1000, max_wait_ms=5, max_queue=10_000)
    assert batcher.submit([7]).result(timeout=10) == [14]  # did not wait for 1000 rows
    batcher.close()


def test_full_queue_answers_overloaded_and_admitted_requests_still_finish() -> None:
    run = Recorder()
    run.release.clear()
    batcher = Batcher(run, len, max_batch=2, max_wait_ms=0, max_queue=4)
    running = batcher.submit([1, 1])
    assert run.started.wait(10)  # the worker holds the first request
    queued = [batcher.submit([2, 2]), batcher.submit([3, 3])]  # 4 rows waiting = max_queue
    with pytest.raises(Overloaded, match="queue full"):
        batcher.submit([4])
    run.release.set()
    assert running.result() == [2, 2]
    assert [f.result() for f in queued] == [[4, 4], [6, 6]]
    assert batcher([5]) == [10]  # room again
    batcher.close()
    with pytest.raises(Unavailable):
        batcher.submit([6])


def test_close_finishes_what_is_queued() -> None:
    run = Recorder()
    run.release.clear()
    batcher = Batcher(run, len, max_batch=1, max_wait_ms=0, max_queue=100)
    futures = [batcher.submit([i]) for i in range(5)]
    closer = threading.Thread(target=batcher.close)
    closer.start()
    run.release.set()
    closer.join(timeout=10)
    assert [f.result(timeout=0) for f in futures] == [[2 * i] for i in range(5)]


def test_a_call_is_queued_whole_or_not_at_all() -> None:
    run = Recorder()
    run.release.clear()
    batcher = Batcher(run, len, max_batch=2, max_wait_ms=0, max_queue=4)
    big = batcher.submit_many([[1, 1], [2, 2], [3, 3]])  # 6 rows > max_queue, but the queue is empty
    with pytest.raises(Overloaded):
        batcher.submit_many([[9]])  # the queue is busy: refused
    run.release.set()
    assert [f.result() for f in big] == [[2, 2], [4, 4], [6, 6]]
    assert [payload for batch in run.batches for payload in batch] == [[1, 1], [2, 2], [3, 3]]  # no [9]
    batcher.close()
