"""The frame log of a live scene: frames in the order the query service accepted them, then an end
marker once finish was asked. Query replicas append, the one worker mapping the scene reads.

``RedisFrameLog`` (deployments) keeps one Redis stream per scene (``keys.live_frames``) and a hash
with the camera, the count of frames received and the finished flag (``keys.live_meta``). A frame is
*acknowledged* when ``append`` returns, i.e. when the POST answered 202 or the gRPC stream counted
it: it is then in Redis, where any worker that takes the scene over reads it again from the start
(worker death loses no acknowledged frame; a Redis loss does unless Redis persists, appendonly).
The log is deleted when the scene ends. ``LocalFrameLog`` is the same in memory for ``ovsg serve``.
"""

from __future__ import annotations

import abc
import json
import threading
from dataclasses import asdict, dataclass
from typing import Any

import redis

from . import keys
from .errors import Conflict, NotFound
from .schemas import LiveCamera


@dataclass(frozen=True)
class LiveSetup:
    camera: LiveCamera
    depth_scale: float  # depth PNG units per metre (1000: millimetres)

    def to_json(self) -> str:
        return json.dumps({"camera": self.camera.model_dump(), "depth_scale": self.depth_scale})

    @classmethod
    def from_json(cls, raw: str | bytes) -> LiveSetup:
        data = json.loads(raw)
        return cls(LiveCamera.model_validate(data["camera"]), float(data["depth_scale"]))


@dataclass(frozen=True)
class FrameMeta:
    pose: tuple[float, ...]  # 16 floats, row-major 4x4 world_T_camera
    timestamp: float | None = None  # the client's, informational
    index: int | None = None  # the client's frame number, informational
    received_at: float = 0.0  # time.time() when the query service accepted it (delay figures)


@dataclass(frozen=True)
class LiveFrame:
    color: bytes  # JPEG or PNG, camera.w x camera.h
    depth: bytes  # 16-bit PNG, depth_scale units per metre
    meta: FrameMeta


@dataclass(frozen=True)
class LogEntry:
    id: str  # position in the log, to read on after it
    frame: LiveFrame | None  # None: the end marker


def _meta_json(meta: FrameMeta) -> str:
    return json.dumps(asdict(meta))


def _meta_of(raw: str | bytes) -> FrameMeta:
    data = json.loads(raw)
    return FrameMeta(tuple(data["pose"]), data.get("timestamp"), data.get("index"), data["received_at"])


class FrameLog(abc.ABC):
    @abc.abstractmethod
    def create(self, scene_id: str, setup: LiveSetup) -> None: ...

    @abc.abstractmethod
    def setup(self, scene_id: str) -> LiveSetup | None:
        """The scene's camera; None when it has no log (not live, or ended)."""

    @abc.abstractmethod
    def append(self, scene_id: str, frames: list[LiveFrame]) -> int:
        """Add frames at the end, all or none; returns the frames received so far. NotFound without
        a log, Conflict once finish was asked."""

    @abc.abstractmethod
    def finish(self, scene_id: str) -> int:
        """Append the end marker (once; later calls change nothing); returns the frames received."""

    @abc.abstractmethod
    def read(self, scene_id: str, after: str | None, count: int, block_ms: int) -> list[LogEntry]:
        """Up to ``count`` entries after ``after`` (None: from the start), waiting up to ``block_ms``."""

    @abc.abstractmethod
    def received(self, scene_id: str) -> int: ...

    @abc.abstractmethod
    def delete(self, scene_id: str) -> None: ...

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


@dataclass
class _Local:
    setup: LiveSetup
    entries: list[LiveFrame | None]
    finished: bool = False


class LocalFrameLog(FrameLog):
    def __init__(self) -> None:
        self._logs: dict[str, _Local] = {}
        self._cond = threading.Condition()

    def create(self, scene_id: str, setup: LiveSetup) -> None:
        with self._cond:
            self._logs[scene_id] = _Local(setup, [])

    def setup(self, scene_id: str) -> LiveSetup | None:
        with self._cond:
            log = self._logs.get(scene_id)
            return None if log is None else log.setup

    def _log(self, scene_id: str) -> _Local:
        log = self._logs.get(scene_id)
        if log is None:
            raise NotFound(f"scene {scene_id!r} is not live")
        return log

    def append(self, scene_id: str, frames: list[LiveFrame]) -> int:
        with self._cond:
            log = self._log(scene_id)
            if log.finished:
                raise Conflict(f"scene {scene_id!r} is finishing: it takes no more frames")
            log.entries.extend(frames)
            self._cond.notify_all()
            return sum(1 for e in log.entries if e is not None)

    def finish(self, scene_id: str) -> int:
        with self._cond:
            log = self._log(scene_id)
            if not log.finished:
                log.finished = True
                log.entries.append(None)
                self._cond.notify_all()
            return sum(1 for e in log.entries if e is not None)

    def read(self, scene_id: str, after: str | None, count: int, block_ms: int) -> list[LogEntry]:
        start = 0 if after is None else int(after) + 1
        with self._cond:
            self._cond.wait_for(
                lambda: scene_id not in self._logs or len(self._logs[scene_id].entries) > start,
                timeout=block_ms / 1000,
            )
            log = self._logs.get(scene_id)
            if log is None:
                return []
            chunk = log.entries[start : start + count]
        return [LogEntry(str(start + i), frame) for i, frame in enumerate(chunk)]

    def received(self, scene_id: str) -> int:
        with self._cond:
            log = self._logs.get(scene_id)
            return 0 if log is None else sum(1 for e in log.entries if e is not None)

    def delete(self, scene_id: str) -> None:
        with self._cond:
            self._logs.pop(scene_id, None)
            self._cond.notify_all()


# Check and add in one step, so no frame lands after the end marker (KEYS: meta, stream; ARGV: the
# number of frames, then colour, depth and meta JSON of each).
_APPEND = """
if redis.call('HEXISTS', KEYS[1], 'setup') == 0 then return -1 end
if redis.call('HGET', KEYS[1], 'finished') == '1' then return -2 end
local n = tonumber(ARGV[1])
for i = 0, n - 1 do
  local at = 2 + 3 * i
  redis.call('XADD', KEYS[2], '*', 'color', ARGV[at], 'depth', ARGV[at + 1], 'meta', ARGV[at + 2])
end
return redis.call('HINCRBY', KEYS[1], 'received', n)
"""
_FINISH = """
if redis.call('HEXISTS', KEYS[1], 'setup') == 0 then return -1 end
if redis.call('HGET', KEYS[1], 'finished') ~= '1' then
  redis.call('XADD', KEYS[2], '*', 'end', '1')
  redis.call('HSET', KEYS[1], 'finished', '1')
end
return tonumber(redis.call('HGET', KEYS[1], 'received') or '0')
"""


class RedisFrameLog(FrameLog):
    def __init__(self, url: str):
        # Any: redis-py types every reply as bytes | str | Awaitable; this client returns bytes.
        self.r: Any = redis.Redis.from_url(url)
        self._append = self.r.register_script(_APPEND)
        self._finish = self.r.register_script(_FINISH)

    def create(self, scene_id: str, setup: LiveSetup) -> None:
        pipe = self.r.pipeline(transaction=True)
        pipe.delete(keys.live_frames(scene_id))
        pipe.hset(keys.live_meta(scene_id), mapping={"setup": setup.to_json(), "received": 0, "finished": 0})
        pipe.execute()

    def setup(self, scene_id: str) -> LiveSetup | None:
        raw = self.r.hget(keys.live_meta(scene_id), "setup")
        return None if raw is None else LiveSetup.from_json(raw)

    def _checked(self, scene_id: str, result: int) -> int:
        if result == -1:
            raise NotFound(f"scene {scene_id!r} is not live")
        if result == -2:
            raise Conflict(f"scene {scene_id!r} is finishing: it takes no more frames")
        return int(result)

    def append(self, scene_id: str, frames: list[LiveFrame]) -> int:
        args: list[Any] = [len(frames)]
        for f in frames:
            args += [f.color, f.depth, _meta_json(f.meta)]
        result = self._append(keys=[keys.live_meta(scene_id), keys.live_frames(scene_id)], args=args)
        return self._checked(scene_id, result)

    def finish(self, scene_id: str) -> int:
        result = self._finish(keys=[keys.live_meta(scene_id), keys.live_frames(scene_id)])
        return self._checked(scene_id, result)

    def read(self, scene_id: str, after: str | None, count: int, block_ms: int) -> list[LogEntry]:
        stream = keys.live_frames(scene_id)
        resp = self.r.xread({stream: after or "0-0"}, count=count, block=block_ms)
        out = []
        for _, entries in resp or []:
            for entry_id, fields in entries:
                frame = None
                if b"end" not in fields:
                    frame = LiveFrame(fields[b"color"], fields[b"depth"], _meta_of(fields[b"meta"]))
                out.append(LogEntry(entry_id.decode(), frame))
        return out

    def received(self, scene_id: str) -> int:
        return int(self.r.hget(keys.live_meta(scene_id), "received") or 0)

    def delete(self, scene_id: str) -> None:
        self.r.delete(keys.live_meta(scene_id), keys.live_frames(scene_id))

    def close(self) -> None:
        self.r.close()
