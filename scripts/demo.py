"""The main job, end to end: start `ovsg serve`, upload a scene, ask "where is a place to sit".

Scene: the real 7-Scenes redkitchen frames in ../shared/data when present (every 10th of frames
0-499), else the synthetic test room. Model: $OVSG_MODEL, default ViT-B-32:laion2b_s34b_b79k. Its
weights are fetched once into the Hugging Face cache (`ovsg encoder --fetch-weights`, from the Hub
or the mirror in $HF_ENDPOINT); only when that fails does the demo say why and run with
random:ViT-B-32 (the real architecture with random weights: every stage runs for real, the ranking
means nothing).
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
HUB = "https://huggingface.co"


def fetch_or_fall_back(model: str, env: dict[str, str] | None = None) -> tuple[str, str | None]:
    """(model to run, None) when ``model``'s weights are in the HF cache or could be fetched there;
    (FALLBACK_MODEL, why) when not. Names that need no download (checkpoint paths, random:, the
    probe) are returned as they are."""
    import httpx

    from ovsg.encoder.models import parse_model_name

    env = {**os.environ, **(env or {})}
    if parse_model_name(model).kind != "tag":
        return model, None
    endpoint = env.get("HF_ENDPOINT", HUB)
    try:  # a quick look first: without network huggingface_hub retries for half a minute per file
        httpx.head(endpoint, timeout=5.0)
    except httpx.HTTPError as e:
        return FALLBACK_MODEL, f"cannot reach {endpoint} to fetch the weights of {model} ({e})"
    print(f"fetching the weights of {model} into the Hugging Face cache (once) ...", flush=True)
    # stderr stays on the terminal: the download's progress bar, or the reason it failed.
    fetch = subprocess.run(
        [sys.executable, "-m", "ovsg", "encoder", "--fetch-weights", "--model", model],
        env=env,
        stdout=subprocess.PIPE,
        text=True,
    )
    if fetch.returncode == 0:
        print(f"weights: {fetch.stdout.strip()}")
        return model, None
    return FALLBACK_MODEL, f"fetching the weights of {model} failed (the message above says why)"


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
    model, why_not = fetch_or_fall_back(os.environ.get("OVSG_MODEL", "ViT-B-32:laion2b_s34b_b79k"))
    if why_not:
        print(f"\nNo weights: {why_not}")
        print(f"Running with {FALLBACK_MODEL} instead: every stage runs for real, but with random weights")
        print("the ranking means nothing. For real answers run this where the Hugging Face Hub (or an")
        print("HF_ENDPOINT mirror) is reachable, or set OVSG_MODEL=ViT-B-32:/path/to/open_clip_model.pt.\n")
    with tempfile.TemporaryDirectory(prefix="ovsg-demo-") as tmp:
        work = Path(tmp)
        port = free_port()
        client = OvsgClient(f"http://127.0.0.1:{port}", timeout=120)
        log = work / "serve.log"
        proc = start_server(model, port, work / "data", log)
        if not wait_healthy(client, proc):
            print(f"could not start with model {model}:\n  " + log.read_text()[-2000:].strip())
            proc.kill()
            proc.wait()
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
