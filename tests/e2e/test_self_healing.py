"""Self-healing and durability with real processes on a Redis of the test's own (AOF, as shipped):
a worker killed with SIGKILL mid-scene has its scene taken over within job_reclaim_s and its
scratch removed; a scene whose workers keep dying fails after job_max_attempts with a clear error;
Redis restarted (SIGTERM, then SIGKILL) under the running cluster loses nothing, ready scenes
answer, and a new upload completes without restarting any service."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

import grpc
import pytest

from ovsg.v1 import query_pb2, query_pb2_grpc
from tests.procs import ServiceProcess
from tests.redis_server import RedisServer

from .cluster import API_KEY, Cluster, running_cluster
from .scene_checks import E2E_PARAMS, build_archive, upload_and_check_colours

pytestmark = [pytest.mark.slow, pytest.mark.redis]

RECLAIM_S = 2.0
MAX_ATTEMPTS = 2


@pytest.fixture(scope="module")
def redis_server(tmp_path_factory) -> Iterator[RedisServer]:
    server = RedisServer(tmp_path_factory.mktemp("redis")).start()
    yield server
    server.stop()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory, redis_server: RedisServer) -> Iterator[Cluster]:
    settings = {
        "OVSG_JOB_RECLAIM_S": str(RECLAIM_S),
        "OVSG_JOB_HEARTBEAT_S": "0.5",
        "OVSG_JOB_MAX_ATTEMPTS": str(MAX_ATTEMPTS),
    }
    tmp = tmp_path_factory.mktemp("healing")
    with running_cluster(tmp, "probe-color", 1, redis_server.url, settings, ingestion=False) as c:
        yield c


def wait_for(condition: Callable[[], object], what: str, timeout: float = 120.0) -> object:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise TimeoutError(what)


def scratch_locks(cluster: Cluster) -> set[Path]:
    return set((cluster.tmp / "data" / "scratch").glob("*.lock"))


def kill_mid_run(cluster: Cluster, worker: ServiceProcess, known: set[Path]) -> Path:
    """SIGKILL ``worker`` once its run of a scene holds a scratch folder; returns its lock."""
    (lock,) = wait_for(lambda: scratch_locks(cluster) - known, f"{worker.name} started no run")  # type: ignore[misc]
    worker.kill()
    return lock


def test_a_killed_workers_scene_is_taken_over_and_its_scratch_removed(cluster, tmp_path) -> None:
    """Two workers; the one that takes the scene is killed with SIGKILL mid-run. The other takes
    the scene over within job_reclaim_s (+ its 0.5 s claim poll), counts it as an attempt,
    removes the dead run's scratch and finishes the scene."""
    scene, archive = build_archive(tmp_path, "replica", "zip")
    workers = {name: cluster.start_ingestion(name) for name in ("worker-a", "worker-b")}
    scene_id = cluster.client.upload(archive, name="killed", params=E2E_PARAMS)["id"]
    owner = wait_for(
        lambda: next((n for n, w in workers.items() if f"scene {scene_id} started by {n}" in w.log()), None),
        "no worker took the scene",
    )
    survivor = next(n for n in workers if n != owner)
    dead_lock = kill_mid_run(cluster, workers[owner], set())  # type: ignore[index]
    killed_at = time.monotonic()
    assert dead_lock.with_suffix("").is_dir()  # what SIGKILL leaves behind
    taken_over = f"scene {scene_id} started by {survivor} (attempt 2"
    wait_for(lambda: taken_over in workers[survivor].log(), f"{survivor} never took the scene over")
    taken_over_s = time.monotonic() - killed_at
    record = cluster.client.wait(scene_id, timeout=300)
    assert record["status"] == "ready", record
    assert not dead_lock.exists() and not dead_lock.with_suffix("").exists()
    assert f"worker {owner} stopped without finishing it (attempt 1 of 2)" in workers[survivor].log()
    assert taken_over_s < RECLAIM_S + 5  # a bound for a busy machine; the figure is printed
    print(f"killed worker's scene taken over after {taken_over_s:.1f} s (job_reclaim_s {RECLAIM_S})")
    workers[survivor].stop()
    cluster.client.delete_scene(scene_id)


def test_a_scene_that_keeps_killing_its_workers_fails_after_max_attempts(cluster, tmp_path) -> None:
    scene, archive = build_archive(tmp_path, "replica", "zip")
    first = cluster.start_ingestion("worker-c")
    scene_id = cluster.client.upload(archive, name="deadly", params=E2E_PARAMS)["id"]
    first_lock = kill_mid_run(cluster, first, set())
    second = cluster.start_ingestion("worker-d")
    kill_mid_run(cluster, second, {first_lock})
    third = cluster.start_ingestion("worker-e")
    record = cluster.client.wait(scene_id, timeout=120)
    assert record["status"] == "failed", record
    assert record["error"].startswith(f"gave up after {MAX_ATTEMPTS} attempts: the ingestion worker"), record
    assert scratch_locks(cluster) == set() and not list((cluster.tmp / "data" / "scratch").iterdir())
    assert not list((cluster.tmp / "data" / "uploads").glob(f"{scene_id}*"))
    assert "worker worker-d stopped without finishing it (attempt 2 of 2)" in third.log()
    third.stop()
    cluster.client.delete_scene(scene_id)


def grpc_search(cluster: Cluster, scene_id: str) -> list[int]:
    with grpc.insecure_channel(cluster.grpc_address) as channel:
        reply = query_pb2_grpc.QueryStub(channel).Search(
            query_pb2.SearchRequest(scene_id=scene_id, text="red", top_k=3),
            metadata=[("x-api-key", API_KEY)],
            timeout=30,
        )
    return [hit.object_id for hit in reply.results]


@pytest.mark.parametrize("kill", [False, True], ids=["sigterm", "sigkill"])
def test_redis_restart_under_the_cluster_loses_nothing(cluster, redis_server, tmp_path, kill: bool) -> None:
    worker = cluster.start_ingestion(f"worker-redis-{'kill' if kill else 'term'}")
    scene, archive = build_archive(tmp_path, "replica", "tar")
    scene_id = upload_and_check_colours(cluster.client, scene, archive)
    before = cluster.client.query(scene_id, "red", top_k=3), grpc_search(cluster, scene_id)
    keys_before = redis_server.dbsize()
    time.sleep(1.5)  # appendfsync everysec: what SIGKILL may lose is the last second's writes
    redis_server.stop(kill=kill)
    redis_server.start()
    keys_after = redis_server.dbsize()
    assert keys_after == keys_before
    # The services reconnect on their own: the same answers over REST and gRPC...
    wait_for(lambda: _answers(cluster, scene_id) == before, "the ready scene does not answer as before")
    # ...and the job bus works (its consumer group survived): a new scene becomes ready.
    second = upload_and_check_colours(cluster.client, scene, archive)
    assert worker.proc is not None and worker.proc.poll() is None
    print(
        f"redis {'SIGKILL' if kill else 'SIGTERM'}: {keys_before} keys before the restart, {keys_after} after"
    )
    for s in (scene_id, second):
        cluster.client.delete_scene(s)
    worker.stop()


def _answers(cluster: Cluster, scene_id: str) -> object:
    try:
        return cluster.client.query(scene_id, "red", top_k=3), grpc_search(cluster, scene_id)
    except Exception:  # Redis is still coming back: not yet
        return None


def test_a_redis_that_lost_everything_still_takes_new_uploads(cluster, redis_server, tmp_path) -> None:
    """Kept last (it empties the Redis): issue 10's second finding. Restarted without its data,
    the stream and its consumer group are gone; the worker must not loop on NOGROUP, a new upload
    must complete with no service restarted."""
    worker = cluster.start_ingestion("worker-empty")
    redis_server.stop()
    for path in sorted(redis_server.folder.glob("appendonly*"), reverse=True):
        if path.is_dir():
            for f in path.iterdir():
                f.unlink()
            path.rmdir()
        else:
            path.unlink()
    redis_server.start()
    assert redis_server.dbsize() == 0
    scene, archive = build_archive(tmp_path, "replica", "zip")
    scene_id = wait_for(lambda: _upload(cluster, archive), "uploads are refused after the restart")
    record = cluster.client.wait(scene_id, timeout=300)  # type: ignore[arg-type]
    assert record["status"] == "ready", record
    assert worker.proc is not None and worker.proc.poll() is None
    cluster.client.delete_scene(scene_id)  # type: ignore[arg-type]
    worker.stop()


def _upload(cluster: Cluster, archive: Path) -> str | None:
    try:
        return cluster.client.upload(archive, name="after-loss", params=E2E_PARAMS)["id"]
    except Exception:  # the query process's Redis connection is coming back
        return None
