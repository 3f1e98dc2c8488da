"""The main job, end to end: start `ovsg serve`, upload a scene, ask "where is a place to sit".

Scene: the real 7-Scenes redkitchen frames in ../shared/data when present (every 10th of frames
0-499), else the synthetic test room. Model: $OVSG_MODEL, default ViT-B-32:laion2b_s34b_b79k; when
its weights are not on this machine the demo says so and runs with random:ViT-B-32 (the real
architecture with random weights: every stage runs for real, the ranking means nothing).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from ovsg_client import OvsgClient

REPO = Path(__file__).resolve().parents[1]
REDKITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
QUESTION = "where is a place to sit"
FALLBACK_MODEL = "random:ViT-B-32"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pack_scene(workdir: Path) -> tuple[Path, dict]:
    if REDKITCHEN.exists():
        archive = workdir / "redkitchen-every10th.tar.gz"
        with tarfile.open(archive, "w:gz") as tar:
            tar.add(REDKITCHEN / "camera-intrinsics.txt", "redkitchen/camera-intrinsics.txt")
            for i in range(0, 500, 10):
                for kind in ("color.jpg", "depth.png", "pose.txt"):
                    name = f"frame-{i:06d}.{kind}"
                    tar.add(REDKITCHEN / name, f"redkitchen/{name}")
        print(f"scene: 7-Scenes redkitchen, 50 real Kinect frames ({archive.stat().st_size >> 20} MB)")
        return archive, {"voxel_size": 0.03, "max_views": 8}
    sys.path.insert(0, str(REPO))
    from tests.synthetic.scene import make_room_scene
    from tests.synthetic.writers import make_archive, write_replica

    root = write_replica(make_room_scene(), workdir / "synthetic-room")
    print("scene: synthetic room (../shared/data not found)")
    return make_archive(root, workdir / "synthetic-room.zip"), {"voxel_size": 0.03}


def start_server(model: str, port: int, data: Path, log: Path) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    with open(log, "wb") as out:
        return subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ovsg",
                "serve",
                "--port",
                str(port),
                "--data",
                str(data),
                "--model",
                model,
            ],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )


def wait_healthy(client: OvsgClient, proc: subprocess.Popen, timeout: float = 180) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            return False
        try:
            if client.health():
                return True
        except Exception:
            pass
        time.sleep(0.5)
    return False


def main() -> int:
    model = os.environ.get("OVSG_MODEL", "ViT-B-32:laion2b_s34b_b79k")
    with tempfile.TemporaryDirectory(prefix="ovsg-demo-") as tmp:
        work = Path(tmp)
        port = free_port()
        client = OvsgClient(f"http://127.0.0.1:{port}", timeout=120)
        log = work / "serve.log"
        proc = start_server(model, port, work / "data", log)
        if not wait_healthy(client, proc):
            print(
                f"could not start with model {model}:\n  "
                + log.read_text()[-800:].strip().replace("\n", "\n  ")
            )
            proc.kill()
            proc.wait()
            if model == FALLBACK_MODEL:
                return 1
            print(f"\nNo weights for {model} on this machine: running with {FALLBACK_MODEL} instead.")
            print("Every stage runs for real, but with random weights the ranking means nothing.")
            print("For real answers put the weights in the Hugging Face cache (HF_HOME) or set")
            print("OVSG_MODEL=ViT-B-32:/path/to/open_clip_checkpoint.pt, then run `make demo` again.\n")
            model = FALLBACK_MODEL
            proc = start_server(model, port, work / "data", log)
            if not wait_healthy(client, proc):
                print(log.read_text()[-2000:])
                return 1
        try:
            print(f"ovsg serve is up at http://127.0.0.1:{port} (model {model})")
            archive, params = pack_scene(work)
            created = client.upload(archive, name="demo", params=params)
            print(f"uploaded: scene {created['id']}")
            last = [None]

            def show(record: dict) -> None:
                stage = record.get("stage") or ""
                line = f"  {record['status']:>8} {stage:<11} {100 * record['progress']:5.1f}%"
                if line != last[0]:
                    print(line, flush=True)
                    last[0] = line

            record = client.wait(created["id"], on_progress=show, timeout=1800)
            if record["status"] != "ready":
                print(f"scene failed: {record['error']}")
                return 1
            s = record["stats"]
            print(
                f"ready: {s['n_points']} points, {s['n_segments']} segments, {s['n_views']} views, "
                f"{s['seconds_total']} s"
            )
            print(f'\nQ: "{QUESTION}"')
            for rank, hit in enumerate(client.query(created["id"], QUESTION, top_k=5)["results"], 1):
                c = ", ".join(f"{v:.2f}" for v in hit["centroid"])
                print(
                    f"  {rank}. object {hit['id']:>4}  score {hit['score']:.3f}  label {hit['label']!r:<18} "
                    f"{hit['n_points']:>6} points at ({c})"
                )
            if model.startswith("random:"):
                print("\n(random weights: the answer shows the pipeline works, not what CLIP would say)")
            return 0
        finally:
            proc.terminate()
            proc.wait(30)


if __name__ == "__main__":
    sys.exit(main())
