"""``ovsg stream DIR``: replay a dataset folder (any layout ``ovsg upload`` takes) as a live scene,
frame by frame at ``--fps``, as a robot would send it; prints the scene id first, then progress.

Each frame goes as a PNG colour image and a 16-bit PNG depth in millimetres (lossless for the
7-Scenes and ScanNet layouts, whose depth is millimetres). Layouts whose colour and depth differ in
size (ScanNet, ScanNet++) send the colour resized to the depth image with the depth intrinsics: a
live camera is one registered pinhole.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from .client import ProgressBar, _add_server_arguments, _client_call, _DefaultsShown

DEPTH_SCALE = 1000.0  # millimetres


def register(subparsers: argparse._SubParsersAction) -> None:
    stream = subparsers.add_parser(
        "stream",
        help="replay a dataset folder as a live scene (frames at --fps; query it while it streams)",
        description=__doc__,
        formatter_class=_DefaultsShown,
    )
    stream.add_argument("path", type=Path, help="dataset folder")
    stream.add_argument("--fps", type=float, default=15.0, help="frames per second (0: as fast as possible)")
    stream.add_argument("--finish", action="store_true", help="finish the scene at the end and wait for it")
    stream.add_argument("--batch", type=int, default=1, help="frames per request")
    stream.add_argument("--limit", type=int, default=None, help="send only the first N frames")
    stream.add_argument("--name", default=None, help="scene name (default: the folder name)")
    stream.add_argument("--format", default=None, help="input layout (default: auto-detected)")
    stream.add_argument("--params", default=None, help="scene parameters as JSON, e.g. '{\"stride\": 5}'")
    _add_server_arguments(stream)
    stream.set_defaults(func=run_stream)


def _png(array: Any) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format="PNG", compress_level=1)  # fast: sensor rate matters
    return buf.getvalue()


def dataset_frames(
    path: Path, fmt: str | None, limit: int | None
) -> tuple[dict[str, float], int, Iterator[Any]]:
    """The folder's camera, its frame count and its frames as ``ovsg_client.LiveFrame``s."""
    import numpy as np
    from PIL import Image

    from ovsg_client import LiveFrame

    from ..common.errors import InvalidInput
    from ..core.datasets import open_dataset

    dataset = open_dataset(path, fmt)
    n = len(dataset) if limit is None else min(limit, len(dataset))
    first = dataset.load(0)
    K = first.K_color if dataset.registered else first.K_depth
    h, w = first.depth.shape
    camera = {"w": w, "h": h, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}

    def frames() -> Iterator[Any]:
        for i in range(n):
            frame = dataset.load(i)
            K_i = frame.K_color if dataset.registered else frame.K_depth
            if not np.allclose(K_i, K) or frame.depth.shape != (h, w):
                raise InvalidInput(
                    f"frame {i}: its camera differs from the first frame's; a live scene has one"
                )
            color = frame.color
            if color.shape[:2] != (h, w):
                color = np.asarray(Image.fromarray(color).resize((w, h), Image.Resampling.BILINEAR))
            depth = np.clip(np.rint(frame.depth * DEPTH_SCALE), 0, 65535).astype(np.uint16)
            yield LiveFrame(_png(color), _png(depth), frame.world_T_camera, index=frame.index)

    return camera, n, frames()


def _progress_line(sent: int, total: int, record: dict[str, Any]) -> str:
    stats = record.get("stats", {})
    return (
        f"sent {sent}/{total} frames, mapped {stats.get('frames_mapped', 0)}, "
        f"objects {stats.get('n_objects', '-')}, status {record['status']}"
    )


def run_stream(args: argparse.Namespace) -> int:
    try:
        params = json.loads(args.params) if args.params is not None else None
    except json.JSONDecodeError as e:
        print(f"error: --params is not valid JSON: {e}", file=sys.stderr)
        return 2
    camera, total, frames = dataset_frames(args.path, args.format, args.limit)

    def stream(client: Any) -> int:
        live = client.live_scene(
            camera, DEPTH_SCALE, name=args.name or args.path.resolve().name, params=params
        )
        print(live.id, flush=True)
        period = 1.0 / args.fps if args.fps > 0 else 0.0
        start = time.monotonic()
        sent, batch, last_report = 0, [], 0.0
        for frame in frames:
            batch.append(frame)
            if len(batch) < args.batch:
                continue
            time.sleep(max(0.0, start + sent * period - time.monotonic()))  # hold the rate
            live.send_frames(batch)
            sent += len(batch)
            batch = []
            if time.monotonic() - last_report >= 1.0:
                last_report = time.monotonic()
                print(_progress_line(sent, total, live.status()), file=sys.stderr, flush=True)
        if batch:
            live.send_frames(batch)
            sent += len(batch)
        rate = sent / max(time.monotonic() - start, 1e-9)
        print(
            f"{_progress_line(sent, total, live.status())}, {rate:.1f} frames/s", file=sys.stderr, flush=True
        )
        if not args.finish:
            return 0
        live.finish()
        bar = ProgressBar(sys.stderr)
        scene = None
        for scene in client.watch(live.id):
            bar.update(scene)
        bar.finish()
        if scene is not None and scene["status"] == "failed":
            print(f"error: the live scene failed: {scene.get('error')}", file=sys.stderr)
            return 1
        return 0

    return _client_call(args, stream)
