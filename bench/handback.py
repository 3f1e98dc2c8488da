"""Scale-in of ingestion: how much later a scene is ready when the worker building it gets SIGTERM.

A cluster of real processes on one machine (one encoder, selection, query, two ingestion workers,
Redis): the same synthetic scene is uploaded twice. The first run is undisturbed; in the second,
the worker that holds the scene gets SIGTERM once half of its views are encoded, hands the scene
back, and the other worker resumes it. Prints the upload-to-ready time of both and the delay.

    python bench/handback.py [--model random:ViT-B-32] [--redis-url redis://127.0.0.1:6379/13]
"""

from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path

import redis

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ovsg.common import keys  # noqa: E402
from ovsg_client import OvsgClient  # noqa: E402
from tests.conftest import free_port  # noqa: E402
from tests.e2e.scene_checks import E2E_PARAMS, build_archive  # noqa: E402
from tests.procs import ServiceProcess  # noqa: E402

PARAMS = {**E2E_PARAMS, "max_views": 4}


def holder(redis_url: str, scene_id: str) -> str:
    r = redis.Redis.from_url(redis_url)
    try:
        for entry in r.xpending_range(keys.JOBS_STREAM, keys.JOBS_GROUP, "-", "+", 100):
            body = r.xrange(keys.JOBS_STREAM, entry["message_id"], entry["message_id"])
            if body and scene_id.encode() in body[0][1][b"job"]:
                return entry["consumer"].decode()
    finally:
        r.close()
    raise RuntimeError(f"no worker holds scene {scene_id}")


def time_to_ready(client: OvsgClient, archive: Path, stop_at: float | None, stop) -> float:  # type: ignore[no-untyped-def]
    start = time.monotonic()
    scene_id = client.upload(archive, params=PARAMS)["id"]
    stopped = stop_at is None
    while (rec := client.get_scene(scene_id))["status"] in ("queued", "running"):
        # Encoding spans 0.40-0.95 of the progress, its first 30% is view association.
        if not stopped and rec["stage"] == "encoding" and rec["progress"] >= stop_at:
            stop(scene_id)
            stopped = True
        time.sleep(0.05)
    if rec["status"] != "ready":
        raise RuntimeError(f"scene ended {rec['status']}: {rec.get('error')}")
    return time.monotonic() - start


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--model", default="random:ViT-B-32")
    parser.add_argument("--redis-url", default="redis://127.0.0.1:6379/13", help="a database of its own")
    args = parser.parse_args()
    r = redis.Redis.from_url(args.redis_url)
    r.flushdb()
    r.close()
    with tempfile.TemporaryDirectory(prefix="ovsg-handback-") as tmp_name:
        tmp = Path(tmp_name)
        _, archive = build_archive(tmp, "replica", "zip")
        enc, sel, http, grpc_port = free_port(), free_port(), free_port(), free_port()
        env = {
            "OVSG_REDIS_URL": args.redis_url,
            "OVSG_MODEL": args.model,
            "OVSG_DATA_DIR": str(tmp / "data"),
            "OVSG_ENCODER_ADDR": f"127.0.0.1:{enc}",
            "OVSG_SELECTION_ADDR": f"127.0.0.1:{sel}",
            "OVSG_JOB_RECLAIM_S": "3600",
        }
        procs = [ServiceProcess("encoder", ["encoder", "--port", str(enc)], tmp, env).start()]
        try:
            procs[0].wait_grpc(f"127.0.0.1:{enc}", timeout=300)
            procs.append(ServiceProcess("selection", ["selection", "--port", str(sel)], tmp, env).start())
            procs[-1].wait_grpc(f"127.0.0.1:{sel}")
            workers = {}
            for name in ("worker-a", "worker-b", "worker-c"):
                args_ = ["ingestion", "--consumer", name, "--health-port", str(free_port())]
                workers[name] = ServiceProcess(name, args_, tmp, env).start()
            procs += workers.values()
            query = ["query", "--port", str(http), "--grpc-port", str(grpc_port), "--workers", "1"]
            procs.append(ServiceProcess("query", query, tmp, env).start())
            procs[-1].wait_http(f"http://127.0.0.1:{http}/readyz")
            client = OvsgClient(f"http://127.0.0.1:{http}", timeout=120)

            def sigterm_holder(scene_id: str) -> None:
                proc = workers[holder(args.redis_url, scene_id)].proc
                assert proc is not None
                proc.send_signal(signal.SIGTERM)

            time_to_ready(client, archive, None, None)  # warm-up: model, kernels, caches
            clean = time_to_ready(client, archive, None, None)
            moved = time_to_ready(client, archive, 0.40 + 0.55 * (0.3 + 0.7 * 0.5), sigterm_holder)
        finally:
            for proc in reversed(procs):
                proc.stop()
    print(f"model {args.model}, params {PARAMS}")
    print(f"undisturbed: ready {clean:.1f} s after upload")
    print(f"worker SIGTERMed at half its views: ready {moved:.1f} s after upload")
    print(f"delay = {moved - clean:+.1f} s (ratio {moved / clean:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
