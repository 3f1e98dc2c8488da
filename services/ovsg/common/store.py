"""Scene store: status records and per-scene artifacts (bytes), behind one interface.

``RedisStore`` is used in deployments, ``LocalStore`` (a directory) by ``ovsg serve``. Both are
exercised by the same tests. Artifacts are opaque bytes; their names and encodings live in
``ovsg.common.artifacts`` so that writers and readers agree. With a ``blob_dir`` (the data volume,
``wiring.redis_store``), RedisStore keeps the bulky artifacts (``artifacts.is_bulky``: point cloud,
features, thumbnails) as files there and only records, object rows, graphs and the job bus in Redis.
"""

from __future__ import annotations

import abc
import json
import logging
import os
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import redis

from . import keys
from .artifacts import is_bulky
from .errors import Conflict, NotFound
from .keys import DEFAULT_TENANT
from .schemas import SceneRecord, SceneStatus

log = logging.getLogger(__name__)

# Called with the id of a scene whose record or artifacts changed, or None: "any scene may have
# changed" (the feed was interrupted and has just resumed).
ChangeListener = Callable[[str | None], None]


class ChangeFeed:
    """The store's scene changes as they happen, for caches of derived state (query processes).

    ``live`` is True while every later change is sure to reach the listeners; while it is False a
    cache must check the store itself. Listeners run on the feed's thread (Redis) or the writer's
    (directory store) and must be quick.
    """

    def __init__(self) -> None:
        self._listeners: list[ChangeListener] = []
        self.live = False
        self.delivered = 0  # changes every listener has seen

    def add_listener(self, listener: ChangeListener) -> None:
        self._listeners.append(listener)

    def notify(self, scene_id: str | None) -> None:
        for listener in list(self._listeners):
            listener(scene_id)
        self.delivered += 1

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


class Store(abc.ABC):
    # --- scene records -----------------------------------------------------------------------
    @abc.abstractmethod
    def put_scene(self, record: SceneRecord) -> None: ...

    @abc.abstractmethod
    def get_scene(self, scene_id: str) -> SceneRecord | None: ...

    @abc.abstractmethod
    def list_scenes(self) -> list[SceneRecord]: ...

    def require_scene(self, scene_id: str) -> SceneRecord:
        rec = self.get_scene(scene_id)
        if rec is None:
            raise NotFound(f"scene {scene_id!r} does not exist")
        return rec

    def update_scene(self, scene_id: str, **fields: Any) -> SceneRecord:
        """Read-modify-write of a record; one writer per scene (its ingestion job) at a time."""
        rec = self.require_scene(scene_id)
        data = rec.model_dump()
        data.update(fields)
        data["updated_at"] = next_version(rec.updated_at)
        new = SceneRecord.model_validate(data)
        self.put_scene(new)
        return new

    # --- artifacts -----------------------------------------------------------------------------
    @abc.abstractmethod
    def put_artifacts(
        self, scene_id: str, artifacts: dict[str, bytes], *, expect: SceneStatus | None = None
    ) -> None:
        """Write several artifacts at once (atomically in Redis) and move the record's
        ``updated_at`` on, which is what every cache of the scene keys on (query replicas that
        missed the change feed see the new version). With ``expect``, the write is refused unless
        the record exists and has that status (checked atomically with the write): a finalize for
        a ready or unknown scene must not replace its objects."""

    @abc.abstractmethod
    def get_artifact(self, scene_id: str, name: str) -> bytes | None: ...

    @abc.abstractmethod
    def list_artifacts(self, scene_id: str) -> list[str]: ...

    @abc.abstractmethod
    def delete_artifacts(self, scene_id: str) -> None:
        """Remove everything of a scene except its status record."""

    @abc.abstractmethod
    def delete_scene(self, scene_id: str) -> bool:
        """Remove everything of a scene; False when it did not exist."""

    # --- registered prompt lists (per tenant, not per scene) -----------------------------------
    @abc.abstractmethod
    def create_prompt_list(self, name: str, labels: list[str], tenant: str = DEFAULT_TENANT) -> bool:
        """Store a new list of ``tenant``; False (and nothing written) when ``name`` is taken."""

    @abc.abstractmethod
    def get_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> list[str] | None: ...

    @abc.abstractmethod
    def list_prompt_lists(self, tenant: str = DEFAULT_TENANT) -> list[str]:
        """Names of the tenant's registered lists, sorted."""

    @abc.abstractmethod
    def delete_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> bool:
        """False when the tenant had no such list."""

    def prompt_lookup(self, tenant: str) -> Callable[[str], list[str] | None]:
        """``get_prompt_list`` of one tenant (what '@name' in a scene's params resolves against)."""
        return lambda name: self.get_prompt_list(name, tenant)

    @abc.abstractmethod
    def changes(self) -> ChangeFeed:
        """The feed of this store's scene changes (one per store object, started on first use)."""

    def ping(self) -> bool:
        return True

    def close(self) -> None:  # noqa: B027 - optional hook
        pass


def next_version(previous: float) -> float:
    """A record's next ``updated_at``: now, but always after ``previous`` (clocks of different
    hosts disagree, and caches compare versions for equality)."""
    return max(time.time(), previous + 1e-6)


def bumped(record: SceneRecord) -> SceneRecord:
    return record.model_copy(update={"updated_at": next_version(record.updated_at)})


def check_expected(scene_id: str, record: SceneRecord | None, expect: SceneStatus | None) -> None:
    """Refuse a write that expects the scene in status ``expect`` (None: any, or none)."""
    if expect is None:
        return
    if record is None:
        raise NotFound(f"scene {scene_id!r} does not exist: refusing to write its artifacts")
    if record.status is not expect:
        raise Conflict(
            f"scene {scene_id!r} is {record.status.value}, not {expect.value}: "
            "refusing to write its artifacts"
        )


class RedisChangeFeed(ChangeFeed):
    """Every write of a scene publishes its id on ``keys.SCENE_CHANGES`` in the write's own
    MULTI/EXEC; this thread subscribes. When the subscription breaks, the feed is not live and
    says "anything may have changed" again once it is re-subscribed, so no change is ever lost
    to a cache: at worst it checks the store for a while."""

    RETRY_S = 1.0

    def __init__(self, url: str):
        super().__init__()
        self._url = url
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ovsg-store-changes", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.is_set():
            client = redis.Redis.from_url(self._url, socket_timeout=5, health_check_interval=10)
            pubsub = client.pubsub()
            try:
                pubsub.subscribe(keys.SCENE_CHANGES)
                while not self._stop.is_set():
                    message = pubsub.get_message(timeout=1.0)
                    if message is None:
                        continue
                    if message["type"] == "subscribe":
                        self.live = True
                        self.notify(None)  # whatever changed before we listened
                    elif message["type"] == "message":
                        self.notify(message["data"].decode())
            except redis.RedisError as e:
                log.warning("scene change feed interrupted (%s); caches check the store meanwhile", e)
            finally:
                self.live = False
                self.notify(None)
                pubsub.close()
                client.close()
            self._stop.wait(self.RETRY_S)


def write_atomic(path: Path, data: bytes) -> None:
    """Write to a temporary name beside ``path`` and rename: a reader never sees half a file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)


class RedisStore(Store):
    def __init__(self, url: str, blob_dir: str | os.PathLike[str] | None = None):
        """``blob_dir``: a folder every process of the deployment shares (the data volume) for the
        bulky artifacts; None keeps every artifact in Redis."""
        self.url = url
        self.blob_dir = Path(blob_dir) if blob_dir is not None else None
        # Any: redis-py types every reply as bytes | str | Awaitable; this client returns bytes.
        self.r: Any = redis.Redis.from_url(url)
        self._feed: RedisChangeFeed | None = None
        self._feed_lock = threading.Lock()

    def ping(self) -> bool:
        return bool(self.r.ping())

    def changes(self) -> ChangeFeed:
        with self._feed_lock:
            if self._feed is None:
                self._feed = RedisChangeFeed(self.url)
            return self._feed

    def close(self) -> None:
        if self._feed is not None:
            self._feed.close()
        self.r.close()

    def put_scene(self, record: SceneRecord) -> None:
        pipe = self.r.pipeline(transaction=True)
        pipe.set(keys.scene_record(record.id), record.model_dump_json())
        pipe.zadd(keys.SCENES_INDEX, {record.id: record.created_at})
        pipe.publish(keys.SCENE_CHANGES, record.id)
        pipe.execute()

    def get_scene(self, scene_id: str) -> SceneRecord | None:
        raw = self.r.get(keys.scene_record(scene_id))
        return SceneRecord.model_validate_json(raw) if raw else None

    def list_scenes(self) -> list[SceneRecord]:
        ids = [i.decode() for i in self.r.zrange(keys.SCENES_INDEX, 0, -1)]
        if not ids:
            return []
        raws = self.r.mget([keys.scene_record(i) for i in ids])
        return [SceneRecord.model_validate_json(raw) for raw in raws if raw]

    def put_artifacts(
        self, scene_id: str, artifacts: dict[str, bytes], *, expect: SceneStatus | None = None
    ) -> None:
        record_key = keys.scene_record(scene_id)
        names = {name: keys.scene_artifact(scene_id, name) for name in artifacts}
        files = {name: self._blob_path(scene_id, name) for name in artifacts if self._is_file(name)}

        def write(pipe: Any) -> None:
            # WATCH (redis-py's transaction()): the record checked here is the one the write
            # replaces; a concurrent change of it makes EXEC fail and this run again.
            raw = pipe.get(record_key)
            record = SceneRecord.model_validate_json(raw) if raw else None
            check_expected(scene_id, record, expect)  # before any file is replaced
            for name, path in files.items():
                write_atomic(path, artifacts[name])
            pipe.multi()
            for name, data in artifacts.items():
                if name in files:
                    pipe.delete(names[name])  # a copy from before blobs moved to files
                else:
                    pipe.set(names[name], data)
                pipe.sadd(keys.scene_artifact_index(scene_id), name)
            if record is not None:
                pipe.set(record_key, bumped(record).model_dump_json())
            pipe.publish(keys.SCENE_CHANGES, scene_id)

        self.r.transaction(write, record_key)

    def get_artifact(self, scene_id: str, name: str) -> bytes | None:
        if self._is_file(name):
            try:
                return self._blob_path(scene_id, name).read_bytes()
            except FileNotFoundError:
                pass  # written before blobs moved to files: in Redis, if anywhere
        return self.r.get(keys.scene_artifact(scene_id, name))

    def _is_file(self, name: str) -> bool:
        return self.blob_dir is not None and is_bulky(name)

    def _blob_path(self, scene_id: str, name: str) -> Path:
        assert self.blob_dir is not None
        return self.blob_dir / "scenes" / keys.check_scene_id(scene_id) / keys.check_artifact_name(name)

    def list_artifacts(self, scene_id: str) -> list[str]:
        return sorted(n.decode() for n in self.r.smembers(keys.scene_artifact_index(scene_id)))

    def delete_artifacts(self, scene_id: str) -> None:
        names = self.list_artifacts(scene_id)
        pipe = self.r.pipeline(transaction=True)
        for name in names:
            pipe.delete(keys.scene_artifact(scene_id, name))
        pipe.delete(keys.scene_artifact_index(scene_id))
        pipe.publish(keys.SCENE_CHANGES, scene_id)
        pipe.execute()
        if self.blob_dir is not None:
            shutil.rmtree(self.blob_dir / "scenes" / keys.check_scene_id(scene_id), ignore_errors=True)

    def delete_scene(self, scene_id: str) -> bool:
        existed = self.r.exists(keys.scene_record(scene_id)) > 0
        self.delete_artifacts(scene_id)
        pipe = self.r.pipeline(transaction=True)
        pipe.delete(keys.scene_record(scene_id))
        pipe.zrem(keys.SCENES_INDEX, scene_id)
        pipe.publish(keys.SCENE_CHANGES, scene_id)
        pipe.execute()
        return existed

    def create_prompt_list(self, name: str, labels: list[str], tenant: str = DEFAULT_TENANT) -> bool:
        field = keys.check_prompt_list_name(name)
        return bool(self.r.hsetnx(keys.prompt_lists(tenant), field, json.dumps(labels)))

    def get_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> list[str] | None:
        raw = self.r.hget(keys.prompt_lists(tenant), keys.check_prompt_list_name(name))
        return json.loads(raw) if raw is not None else None

    def list_prompt_lists(self, tenant: str = DEFAULT_TENANT) -> list[str]:
        return sorted(n.decode() for n in self.r.hkeys(keys.prompt_lists(tenant)))

    def delete_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> bool:
        return bool(self.r.hdel(keys.prompt_lists(tenant), keys.check_prompt_list_name(name)))


class LocalStore(Store):
    """A directory: ``scenes/<id>/record.json``, ``scenes/<id>/artifacts/<name>`` and
    ``prompt-lists/<name>.json``.

    Files are written to a temporary name and renamed, so a reader never sees half a file. One
    process owns the directory (``ovsg serve``): its change feed is that process's own writes,
    announced after each write returns to the disk, so it is always live.
    """

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)
        (self.root / "scenes").mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._feed = ChangeFeed()
        self._feed.live = True

    def changes(self) -> ChangeFeed:
        return self._feed

    def _scene_dir(self, scene_id: str) -> Path:
        return self.root / "scenes" / keys.check_scene_id(scene_id)

    def put_scene(self, record: SceneRecord) -> None:
        write_atomic(self._scene_dir(record.id) / "record.json", record.model_dump_json().encode())
        self._feed.notify(record.id)

    def get_scene(self, scene_id: str) -> SceneRecord | None:
        path = self._scene_dir(scene_id) / "record.json"
        try:
            return SceneRecord.model_validate_json(path.read_bytes())
        except FileNotFoundError:
            return None

    def list_scenes(self) -> list[SceneRecord]:
        records = []
        for d in (self.root / "scenes").iterdir():
            rec = self.get_scene(d.name) if (d / "record.json").exists() else None
            if rec is not None:
                records.append(rec)
        return sorted(records, key=lambda r: r.created_at)

    def _artifact_path(self, scene_id: str, name: str) -> Path:
        return self._scene_dir(scene_id) / "artifacts" / keys.check_artifact_name(name)

    def put_artifacts(
        self, scene_id: str, artifacts: dict[str, bytes], *, expect: SceneStatus | None = None
    ) -> None:
        paths = {name: self._artifact_path(scene_id, name) for name in artifacts}
        with self._lock:
            record = self.get_scene(scene_id)
            check_expected(scene_id, record, expect)
            for name, data in artifacts.items():
                write_atomic(paths[name], data)
            if record is not None:
                self.put_scene(bumped(record))
        self._feed.notify(scene_id)

    def get_artifact(self, scene_id: str, name: str) -> bytes | None:
        try:
            return self._artifact_path(scene_id, name).read_bytes()
        except FileNotFoundError:
            return None

    def list_artifacts(self, scene_id: str) -> list[str]:
        base = self._scene_dir(scene_id) / "artifacts"
        if not base.exists():
            return []
        return sorted(
            str(p.relative_to(base))
            for p in base.rglob("*")
            if p.is_file() and not p.name.startswith(".tmp-")
        )

    def delete_artifacts(self, scene_id: str) -> None:
        shutil.rmtree(self._scene_dir(scene_id) / "artifacts", ignore_errors=True)
        self._feed.notify(scene_id)

    def delete_scene(self, scene_id: str) -> bool:
        d = self._scene_dir(scene_id)
        existed = (d / "record.json").exists()
        shutil.rmtree(d, ignore_errors=True)
        self._feed.notify(scene_id)
        return existed

    def _prompt_list_dir(self, tenant: str) -> Path:
        # The default tenant keeps the folder lists had before tenants existed.
        base = self.root / "prompt-lists"
        return base if tenant == DEFAULT_TENANT else base / "tenants" / keys.check_tenant(tenant)

    def _prompt_list_path(self, name: str, tenant: str) -> Path:
        return self._prompt_list_dir(tenant) / f"{keys.check_prompt_list_name(name)}.json"

    def create_prompt_list(self, name: str, labels: list[str], tenant: str = DEFAULT_TENANT) -> bool:
        path = self._prompt_list_path(name, tenant)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-")
        with os.fdopen(fd, "wb") as f:
            f.write(json.dumps(labels).encode())
        try:
            os.link(tmp, path)  # unlike a rename, a link never replaces: create-if-absent, atomically
            return True
        except FileExistsError:
            return False
        finally:
            os.unlink(tmp)

    def get_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> list[str] | None:
        try:
            return json.loads(self._prompt_list_path(name, tenant).read_bytes())
        except FileNotFoundError:
            return None

    def list_prompt_lists(self, tenant: str = DEFAULT_TENANT) -> list[str]:
        base = self._prompt_list_dir(tenant)
        return sorted(p.stem for p in base.glob("*.json")) if base.exists() else []

    def delete_prompt_list(self, name: str, tenant: str = DEFAULT_TENANT) -> bool:
        try:
            self._prompt_list_path(name, tenant).unlink()
            return True
        except FileNotFoundError:
            return False
