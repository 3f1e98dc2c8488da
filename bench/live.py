"""Live scenes on the 7-Scenes redkitchen frames (640x480 RGB-D): how fast a live scene maps, how
soon a frame's objects answer queries, and the finished scene against the upload of its frames.

`ovsg serve`'s system in-process behind a real HTTP server (uvicorn), the client sending the
dataset's own files (JPEG colour, millimetre depth PNG). Per model:

1. sustained mapping rate: every frame sent as fast as the server takes it (4 per request); frames/s
   = frames / time until the worker has integrated them all (read, and fused if chosen; target
   >= 15 frames/s; encoding may lag);
2. delay at --fps (15): a sender holds the rate, a poller reads the scene record every 20 ms; a
   frame's delay is from its 202 until the published map covers it (``stats.frames_covered``), i.e.
   its objects answer queries (median, p95; target <= 2 s with probe-color). Also whether mapping
   kept up (frames integrated when the last frame was sent);
3. the peer: the upload of the same frames as an archive (seconds to ready), and the finished live
   scene compared with it: same objects (ids, points, labels) and, with probe-color, the same top
   hit for every colour query.

    OMP_NUM_THREADS=1 python bench/live.py [--frames 150] [--models probe-color random:ViT-B-32]
        [--keyframes every|default]   (every: each frame fused, the hard case; default: SceneParams')
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ovsg.common.settings import Settings
from ovsg.wiring import build_embedded
from ovsg_client import LiveFrame, OvsgClient

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.servers import http_server  # noqa: E402  (the tests' uvicorn-in-a-thread)

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen"
COLOURS = ["red", "green", "blue", "yellow", "white", "black", "brown", "grey"]


def load_frames(n: int) -> tuple[dict[str, float], list[LiveFrame]]:
    K = np.loadtxt(DATA / "camera-intrinsics.txt")
    camera = {"w": 640, "h": 480, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    frames = []
    for i in range(n):
        stem = DATA / f"frame-{i:06d}"
        pose = np.loadtxt(f"{stem}.pose.txt")
        color = Path(f"{stem}.color.jpg").read_bytes()
        frames.append(LiveFrame(color, Path(f"{stem}.depth.png").read_bytes(), pose, index=i))
    return camera, frames


def wait(client: OvsgClient, scene_id: str, condition, poll: float = 0.02, timeout: float = 1800) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        record = client.get_scene(scene_id)
        if condition(record) or record["status"] == "failed" or time.monotonic() > deadline:
            return record
        time.sleep(poll)


def sustained(client: OvsgClient, camera, frames, params) -> tuple[float, float, float, str]:
    live = client.live_scene(camera, params=params)
    cpu = time.process_time()  # this process is the whole server (and the client)
    start = time.monotonic()
    for k in range(0, len(frames), 4):
        live.send_frames(frames[k : k + 4])
    sent = time.monotonic() - start
    # Integrated: read, decided keyframe or not, and fused if it is one.
    wait(client, live.id, lambda r: r["stats"].get("frames_integrated") == len(frames))
    fused = time.monotonic() - start
    cpu_per_frame = (time.process_time() - cpu) / len(frames)
    return len(frames) / fused, len(frames) / sent, cpu_per_frame, live.id


def delays(client: OvsgClient, camera, frames, params, fps: float) -> tuple[list[float], int, str]:
    live = client.live_scene(camera, params=params)
    arrived: list[float] = []
    mapped_at: dict[int, float] = {}
    done = threading.Event()

    def poll() -> None:
        seen = 0
        while not done.is_set() or seen < len(frames):
            mapped = int(client.get_scene(live.id)["stats"].get("frames_covered", 0))
            now = time.monotonic()
            for k in range(seen, mapped):
                mapped_at[k] = now
            seen = max(seen, mapped)
            time.sleep(0.02)

    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    start = time.monotonic()
    for k, frame in enumerate(frames):
        time.sleep(max(0.0, start + k / fps - time.monotonic()))
        live.send_frame(frame)
        arrived.append(time.monotonic())
    fused_when_sent = int(client.get_scene(live.id)["stats"].get("frames_integrated", 0))
    done.set()
    poller.join(600)
    return [mapped_at[k] - arrived[k] for k in range(len(frames)) if k in mapped_at], fused_when_sent, live.id


def upload_seconds(client: OvsgClient, frames: list[LiveFrame], params, tmp: Path) -> tuple[float, str]:
    folder = tmp / "same-frames"
    folder.mkdir()
    (folder / "camera-intrinsics.txt").write_bytes((DATA / "camera-intrinsics.txt").read_bytes())
    for f in frames:
        stem = f"frame-{f.index:06d}"
        for suffix in (".color.jpg", ".depth.png", ".pose.txt"):
            os.link(DATA / f"{stem}{suffix}", folder / f"{stem}{suffix}")
    start = time.monotonic()
    scene_id = client.upload(folder, params=params)["id"]
    record = client.wait(scene_id, poll=0.1)
    assert record["status"] == "ready", record
    return time.monotonic() - start, scene_id


def compare(client: OvsgClient, live_id: str, upload_id: str, colours: bool) -> str:
    live = {o["id"]: o for o in client.objects(live_id)}
    upload = {o["id"]: o for o in client.objects(upload_id)}
    same = live.keys() == upload.keys() and all(
        live[i]["n_points"] == upload[i]["n_points"] and live[i]["label"] == upload[i]["label"] for i in live
    )
    text = f"objects {len(live)} vs {len(upload)}, identical: {same}"
    if colours:
        agree = sum(
            client.query(live_id, c, top_k=1)["results"][0]["id"]
            == client.query(upload_id, c, top_k=1)["results"][0]["id"]
            for c in COLOURS
        )
        text += f"; colour queries with the same top hit: {agree}/{len(COLOURS)}"
    return text


def run_model(model: str, camera, frames, fps: float, params: dict) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        settings = Settings(data_dir=Path(tmp) / "data", model=model, live_update_s=0.25, live_idle_s=3600)
        system = build_embedded(settings)
        try:
            with http_server(system.app) as url, OvsgClient(url, timeout=600) as client:
                rate, taken, cpu, live_id = sustained(client, camera, frames, params)
                print(
                    f"{model}: sustained mapping {rate:.1f} frames/s ({taken:.1f} frames/s taken by POST); "
                    f"CPU {cpu * 1000:.0f} ms per frame (all threads: intake, fusion, map updates), i.e. "
                    f"{2 / cpu:.1f} frames/s on 2 free cores; load average {os.getloadavg()[0]:.1f}"
                )
                start = time.monotonic()
                final = client._json("POST", f"/v1/scenes/{live_id}/finish") and client.wait(
                    live_id, poll=0.1
                )
                finish_s = time.monotonic() - start
                print(f"{model}: finish to ready {finish_s:.1f} s ({final['status']})")
                d, fused, delay_id = delays(client, camera, frames, params, fps)
                print(
                    f"{model}: at {fps:g} frames/s: delay to answering median {statistics.median(d):.2f} s, "
                    f"p95 {np.percentile(d, 95):.2f} s, max {max(d):.2f} s over {len(d)} frames; "
                    f"integrated when the last was sent: {fused}/{len(frames)}"
                )
                client.delete_scene(delay_id)
                upload_s, upload_id = upload_seconds(client, frames, params, Path(tmp))
                print(
                    f"{model}: peer (upload of the same frames) {upload_s:.1f} s to ready vs live finish "
                    f"{finish_s:.1f} s after the last frame ({upload_s / finish_s:.1f}x)"
                )
                print(
                    f"{model}: live vs upload: {compare(client, live_id, upload_id, model == 'probe-color')}"
                )
        finally:
            system.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--models", nargs="+", default=["probe-color", "random:ViT-B-32"])
    ap.add_argument("--max-views", type=int, default=3, help="views per object (bounds the CLIP finish)")
    ap.add_argument(
        "--keyframes",
        choices=["every", "default"],
        default="every",
        help="every: fuse every frame (keyframe_translation 0, the hard case); default: SceneParams'",
    )
    args = ap.parse_args()
    params: dict = {"max_views": args.max_views}
    if args.keyframes == "every":
        params["keyframe_translation"] = 0.0
    if not DATA.exists():
        print(f"needs {DATA}")
        return 1
    camera, frames = load_frames(args.frames)
    print(
        f"{len(frames)} frames of 7-Scenes redkitchen, 640x480, keyframes {args.keyframes}; "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    for model in args.models:
        run_model(model, camera, frames, args.fps, params)
    return 0


if __name__ == "__main__":
    sys.exit(main())
