"""Query serving under load: `ovsg query` and `ovsg serve` beside a minimal FastAPI app doing the
same work, in one run (issue 14).

The work: POST a query {"text": "red", "top_k": 5} for a ready scene of 100 objects with 512-d
features (random:ViT-B-32, so the text embedding is 512-d too and cached after the first query);
the answer is the 5 best objects with every object field and the score. The minimal app is what a
FastAPI user writes for that: one `async def` route with a pydantic body, the 100x512 numpy
product and a top-5 over a matrix in memory, the same object fields in the answer, 2 uvicorn
workers, single-threaded BLAS, no access log. `ovsg query` runs with its defaults (one worker per
CPU) over Redis with an `ovsg encoder` beside it; `ovsg serve` is the embedded single process.

Load: wrk (apt `wrk`), 2 threads, 32 connections, `--duration` seconds per round; rounds of the
three servers alternate (--rounds, all servers up all the time, idle ones take no CPU) and the
median round of each counts. Then the gRPC Query.Search path of `ovsg query`: a Python grpc.aio
client with 32 calls in flight, in this process (a Python load generator costs the server more
CPU than wrk does, so this figure is low against the REST ones).

    python bench/query_load.py [--duration 10] [--rounds 3] [--redis-url redis://127.0.0.1:6379/0]

Targets: `ovsg query` >= 0.8x the minimal app's req/s with p99 <= 50 ms; `ovsg serve` >= 0.5x.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import numpy as np
from pydantic import BaseModel

BENCH = Path(__file__).resolve().parent
REPO = BENCH.parent
OBJECTS = 100
DIM = 512
MODEL = "random:ViT-B-32"
TEXT = "red"
BODY = '{"text": "red", "top_k": 5}'
CONNECTIONS = 32


def scene_objects() -> list[dict]:
    rng = np.random.default_rng(0)
    objects = []
    for i in range(OBJECTS):
        lo = rng.uniform(-3, 3, 3)
        hi = lo + rng.uniform(0.1, 1.0, 3)
        objects.append(
            {"id": i, "label": f"thing{i % 17}", "label_score": 0.25, "n_points": int(rng.integers(50, 9000)),
             "centroid": ((lo + hi) / 2).round(4).tolist(), "aabb_min": lo.round(4).tolist(),
             "aabb_max": hi.round(4).tolist(), "best_view": {"frame": i, "bbox": [10.0, 20.0, 110.0, 140.0]},
             "entropy": 1.5, "n_views": 4}
        )  # fmt: skip
    return objects


def scene_features() -> np.ndarray:
    m = np.random.default_rng(1).standard_normal((OBJECTS, DIM)).astype(np.float32)
    return m / np.linalg.norm(m, axis=1, keepdims=True)


class MinimalQuery(BaseModel):
    text: str
    top_k: int = 5


def minimal_app():  # type: ignore[no-untyped-def]
    """The peer (a uvicorn factory: `uvicorn --app-dir bench query_load:minimal_app --factory`)."""
    from fastapi import FastAPI
    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")
    features, objects = scene_features(), scene_objects()
    text = np.random.default_rng(2).standard_normal(DIM).astype(np.float32)
    text /= np.linalg.norm(text)  # the cached text embedding
    app = FastAPI()

    @app.post("/query")
    async def query(body: MinimalQuery) -> dict:
        scores = features @ text
        top = np.argsort(-scores)[: body.top_k]
        return {"results": [{**objects[i], "score": float(scores[i])} for i in top]}

    @app.get("/healthz")
    async def healthz() -> dict:
        return {"status": "ok"}

    return app


def write_scene(store, scene_id: str) -> None:  # type: ignore[no-untyped-def]
    from ovsg.common import artifacts
    from ovsg.common.schemas import ObjectNode, SceneRecord, SceneStatus

    nodes = [ObjectNode.model_validate(o) for o in scene_objects()]
    store.put_scene(SceneRecord(id=scene_id, name="bench", status=SceneStatus.running))
    store.put_artifacts(
        scene_id,
        {
            artifacts.OBJECTS: artifacts.encode_objects(nodes),
            artifacts.FEATURES: artifacts.encode_matrix(scene_features()),
        },
    )
    store.update_scene(scene_id, status=SceneStatus.ready, progress=1.0)


def free_port() -> int:
    sys.path.insert(0, str(REPO))
    from tests.conftest import free_port as pick

    return pick()


def http_ok(url: str) -> Callable[[], bool]:
    import httpx

    def ok() -> bool:
        try:
            return httpx.get(url, timeout=1).status_code == 200
        except httpx.HTTPError:
            return False

    return ok


class Server:
    def __init__(self, name: str, args: list[str], url: str, ready: Callable[[], bool], log_dir: Path):
        self.name, self.url, self.ready = name, url, ready
        env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
        self.log = open(log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            [sys.executable, *args], stdout=self.log, stderr=subprocess.STDOUT, env=env
        )

    def wait(self, timeout: float = 180) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"{self.name} exited: see {self.log.name}")
            if self.ready():
                return
            time.sleep(0.3)
        raise TimeoutError(f"{self.name} did not come up: see {self.log.name}")

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.log.close()


def wrk(url: str, duration: int, script: Path) -> tuple[float, float, float]:
    """req/s, p50 ms, p99 ms of one wrk run (non-2xx answers fail the bench)."""
    out = subprocess.run(
        ["wrk", "-t2", f"-c{CONNECTIONS}", f"-d{duration}s", "--latency", "-s", str(script), url],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    if "Non-2xx" in out or "Socket errors" in out:
        raise RuntimeError(f"wrk saw errors against {url}:\n{out}")

    def latency(pct: str) -> float:
        value, unit = re.search(rf"^\s+{pct}%\s+([\d.]+)(us|ms|s)\s*$", out, re.M).groups()  # type: ignore[union-attr]
        return float(value) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[unit]

    rps = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))  # type: ignore[union-attr]
    return rps, latency("50"), latency("99")


async def grpc_load(target: str, scene_id: str, duration: float) -> tuple[float, float, float]:
    import grpc

    from ovsg.v1 import query_pb2, query_pb2_grpc

    latencies: list[float] = []
    async with grpc.aio.insecure_channel(target) as channel:
        stub = query_pb2_grpc.QueryStub(channel)
        request = query_pb2.SearchRequest(scene_id=scene_id, text=TEXT, top_k=5)
        await stub.Search(request)
        stop_at = time.perf_counter() + duration

        async def caller() -> None:
            while time.perf_counter() < stop_at:
                t = time.perf_counter()
                await stub.Search(request)
                latencies.append(time.perf_counter() - t)

        started = time.perf_counter()
        await asyncio.gather(*(caller() for _ in range(CONNECTIONS)))
        elapsed = time.perf_counter() - started
    p50, p99 = np.quantile(latencies, [0.5, 0.99]) * 1e3
    return len(latencies) / elapsed, float(p50), float(p99)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=int, default=10, help="seconds per wrk round")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--redis-url", default=os.environ.get("OVSG_REDIS_URL", "redis://127.0.0.1:6379/0"))
    args = ap.parse_args()
    if shutil.which("wrk") is None:
        print("needs wrk: apt-get install wrk")
        return 1
    from ovsg.common.grpc_util import check_health
    from ovsg.common.store import LocalStore, RedisStore

    work = Path(tempfile.mkdtemp(prefix="query-load-"))
    script = work / "post.lua"
    script.write_text(
        f"wrk.method = 'POST'\nwrk.body = '{BODY}'\nwrk.headers['Content-Type'] = 'application/json'\n"
    )
    scene_id = uuid.uuid4().hex
    redis_store = RedisStore(args.redis_url)
    write_scene(redis_store, scene_id)
    write_scene(LocalStore(work / "serve" / "store"), scene_id)
    ports = {name: free_port() for name in ("minimal", "encoder", "query", "grpc", "serve")}
    ovsg = ["-m", "ovsg"]
    local = "http://127.0.0.1:{}".format
    minimal_args = ["--app-dir", str(BENCH), "query_load:minimal_app", "--factory", "--workers", "2"]
    servers = {
        "minimal FastAPI, 2 workers": Server(
            "minimal",
            ["-m", "uvicorn", *minimal_args, "--no-access-log", "--log-level", "warning",
             "--port", str(ports["minimal"])],
            local(ports["minimal"]) + "/query", http_ok(local(ports["minimal"]) + "/healthz"), work,
        ),
        "encoder": Server(
            "encoder", [*ovsg, "encoder", "--model", MODEL, "--port", str(ports["encoder"])], "",
            lambda: check_health(f"127.0.0.1:{ports['encoder']}", timeout=1.0), work,
        ),
        "ovsg query": Server(
            "query",
            [*ovsg, "query", "--port", str(ports["query"]), "--grpc-port", str(ports["grpc"]),
             "--redis-url", args.redis_url, "--encoder-addr", f"127.0.0.1:{ports['encoder']}",
             "--data", str(work / "query")],
            local(ports["query"]) + f"/v1/scenes/{scene_id}/query",
            http_ok(local(ports["query"]) + "/healthz"), work,
        ),
        "ovsg serve": Server(
            "serve",
            [*ovsg, "serve", "--port", str(ports["serve"]), "--data", str(work / "serve"), "--model", MODEL],
            local(ports["serve"]) + f"/v1/scenes/{scene_id}/query",
            http_ok(local(ports["serve"]) + "/healthz"), work,
        ),
    }  # fmt: skip
    loaded = [name for name in servers if name != "encoder"]
    try:
        for server in servers.values():
            server.wait()
        import httpx

        for name in loaded:  # first query: embeds the text, loads the scene
            httpx.post(
                servers[name].url, content=BODY, headers={"content-type": "application/json"}
            ).raise_for_status()
        rounds: dict[str, list[tuple[float, float, float]]] = {name: [] for name in loaded}
        for r in range(args.rounds):
            for name in loaded:
                rounds[name].append(wrk(servers[name].url, args.duration, script))
                print(f"round {r + 1} {name}: {rounds[name][-1][0]:.0f} req/s", flush=True)
        grpc_figures = asyncio.run(grpc_load(f"127.0.0.1:{ports['grpc']}", scene_id, args.duration))
    finally:
        for server in servers.values():
            server.stop()
        redis_store.delete_scene(scene_id)
        redis_store.close()
    median = {
        name: tuple(statistics.median(col) for col in zip(*runs, strict=True))
        for name, runs in rounds.items()
    }
    base = median["minimal FastAPI, 2 workers"][0]
    print(
        f"\ncpus={os.cpu_count()} wrk -t2 -c{CONNECTIONS} -d{args.duration}s, median of {args.rounds} rounds"
    )
    print(f"{'server':<28} {'req/s':>8} {'p50 ms':>8} {'p99 ms':>8} {'ratio':>6}")
    for name in loaded:
        rps, p50, p99 = median[name]
        print(f"{name:<28} {rps:>8.0f} {p50:>8.1f} {p99:>8.1f} {rps / base:>6.2f}")
    rps, p50, p99 = grpc_figures
    name = "ovsg query gRPC Search"
    print(f"{name:<28} {rps:>8.0f} {p50:>8.1f} {p99:>8.1f}   (Python client, {CONNECTIONS} in flight)")
    q, s = median["ovsg query"], median["ovsg serve"]
    print(f"query_ratio={q[0] / base:.2f} (target >= 0.8, p99 {q[2]:.1f} ms, target <= 50)")
    print(f"serve_ratio={s[0] / base:.2f} (target >= 0.5)")
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
