"""The frame log of live scenes, in memory (ovsg serve) and on Redis: in order, all or nothing per
append, nothing after the end marker."""

from __future__ import annotations

import threading

import pytest

from ovsg.common.errors import Conflict, NotFound
from ovsg.common.frames import FrameLog, FrameMeta, LiveFrame, LiveSetup, LocalFrameLog, RedisFrameLog
from ovsg.common.schemas import LiveCamera

SETUP = LiveSetup(LiveCamera(w=16, h=8, fx=10, fy=10, cx=8, cy=4), 1000.0)


def _frame(i: int) -> LiveFrame:
    return LiveFrame(
        b"c%d" % i, b"d%d" % i, FrameMeta(tuple(float(i) for _ in range(16)), i / 10, i, 1.0 + i)
    )


@pytest.fixture(params=["local", pytest.param("redis", marks=pytest.mark.redis)])
def log(request, redis_url):
    frame_log: FrameLog = LocalFrameLog() if request.param == "local" else RedisFrameLog(redis_url)
    yield frame_log
    frame_log.close()


def test_frames_come_out_in_order_then_the_end(log, scene_id) -> None:
    with pytest.raises(NotFound):
        log.append(scene_id, [_frame(0)])
    log.create(scene_id, SETUP)
    assert log.setup(scene_id) == SETUP
    assert log.append(scene_id, [_frame(0), _frame(1)]) == 2
    assert log.append(scene_id, [_frame(2)]) == 3
    first = log.read(scene_id, None, count=2, block_ms=100)
    assert [e.frame for e in first] == [_frame(0), _frame(1)]
    assert log.finish(scene_id) == 3 and log.finish(scene_id) == 3  # once
    with pytest.raises(Conflict):
        log.append(scene_id, [_frame(3)])
    rest = log.read(scene_id, first[-1].id, count=10, block_ms=100)
    assert [e.frame for e in rest] == [_frame(2), None]
    assert log.read(scene_id, rest[-1].id, count=10, block_ms=50) == []
    assert log.received(scene_id) == 3
    log.delete(scene_id)
    assert log.setup(scene_id) is None


def test_a_reader_waits_for_the_next_frame(log, scene_id) -> None:
    log.create(scene_id, SETUP)
    got: list = []
    reader = threading.Thread(target=lambda: got.extend(log.read(scene_id, None, count=1, block_ms=10_000)))
    reader.start()
    log.append(scene_id, [_frame(5)])
    reader.join(10)
    assert [e.frame for e in got] == [_frame(5)]
    log.delete(scene_id)
