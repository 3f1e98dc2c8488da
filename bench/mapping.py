"""Mapping speed: ovsg's fusion of 100 real frames against open3d's own path, side by side in one run.

    python bench/mapping.py [--data DIR] [--frames 100] [--step 5] [--rounds 3] [--baseline REPO]

The frames: 7-Scenes redkitchen (640x480 Kinect RGB-D), every 5th, 1 cm voxel, depth cut at 4 m,
read from disk in every round (PNG/JPEG decode included).
- ovsg: ``stages.fuse``, the pipeline's mapping (decode, back-project, voxel sums with colour,
  camera position and provenance).
- open3d: per frame ``o3d.io.read_image`` (colour, depth), ``create_rgbd_image_from_color_and_depth``,
  ``PointCloud.create_from_rgbd_image``, concatenated, then one ``voxel_down_sample`` (as
  bench/fuse_redkitchen.py fuses the segmentation cloud, with colour).
- with ``--baseline REPO``: ovsg's mapping as another checkout has it, in a subprocess of the same
  round (e.g. main before the hash-table fusion: ``git archive 319b35f services | tar -x -C REPO``).
Rounds alternate the paths after one warm-up (compiled kernels loaded); prints each path's seconds
per 100 frames, the median over rounds and the ratios.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
DEFAULT_DATA = Path("/work/shared/data/7scenes-redkitchen")
VOXEL, DEPTH_TRUNC = 0.01, 4.0


def time_ovsg(data: Path, positions: list[int]) -> tuple[float, float, int]:
    """Wall and CPU seconds and points of the pipeline's mapping of ``positions`` (imports whichever
    ovsg is on sys.path: this checkout's, or the baseline's in its subprocess)."""
    from ovsg.common.schemas import SceneParams
    from ovsg.core import stages
    from ovsg.core.datasets import open_dataset

    dataset = open_dataset(data)
    params = SceneParams(voxel_size=VOXEL, depth_trunc=DEPTH_TRUNC)
    start, cpu = time.perf_counter(), time.process_time()
    cloud = stages.fuse(dataset, stages.FramePlan(positions, len(dataset)), params)
    return time.perf_counter() - start, time.process_time() - cpu, len(cloud.points)


def time_open3d(data: Path, positions: list[int]) -> tuple[float, float, int]:
    import open3d as o3d

    k = np.loadtxt(data / "camera-intrinsics.txt")
    start, cpu = time.perf_counter(), time.process_time()
    intrinsic = o3d.camera.PinholeCameraIntrinsic(640, 480, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    fused = o3d.geometry.PointCloud()
    for i in positions:
        stem = data / f"frame-{i:06d}"
        color = f"{stem}.color.png" if Path(f"{stem}.color.png").exists() else f"{stem}.color.jpg"
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.io.read_image(color),
            o3d.io.read_image(f"{stem}.depth.png"),
            depth_scale=1000.0,
            depth_trunc=DEPTH_TRUNC,
            convert_rgb_to_intensity=False,
        )
        world_t_camera = np.loadtxt(f"{stem}.pose.txt")
        extrinsic = np.linalg.inv(world_t_camera)
        fused += o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intrinsic, extrinsic)
    cloud = fused.voxel_down_sample(VOXEL)
    return time.perf_counter() - start, time.process_time() - cpu, len(cloud.points)


def time_baseline(repo: Path, data: Path, positions: list[int]) -> tuple[float, float, int]:
    """``time_ovsg`` with ``repo``'s ovsg, in a fresh process (warmed up there first)."""
    env = dict(os.environ, PYTHONPATH=str(repo / "services"))
    cmd = [sys.executable, __file__, "--data", str(data), "--child", ",".join(map(str, positions))]
    out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True).stdout.split()
    return float(out[-3]), float(out[-2]), int(out[-1])


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    parser.add_argument("--frames", type=int, default=100)
    parser.add_argument("--step", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--baseline", type=Path, help="another checkout whose ovsg mapping to time as well")
    parser.add_argument("--child", help=argparse.SUPPRESS)  # the baseline's subprocess: positions
    args = parser.parse_args()
    if args.child:  # PYTHONPATH names the baseline's services: warm up, time once, print
        positions = [int(p) for p in args.child.split(",")]
        time_ovsg(args.data, positions[:3])
        print(*time_ovsg(args.data, positions))
        return
    sys.path.insert(0, str(REPO / "services"))
    positions = list(range(0, args.frames * args.step, args.step))
    time_ovsg(args.data, positions[:3])  # numba kernels loaded, page cache warm
    time_open3d(args.data, positions[:3])
    paths = {
        "ovsg": lambda: time_ovsg(args.data, positions),
        "open3d": lambda: time_open3d(args.data, positions),
    }
    if args.baseline:
        paths[f"baseline {args.baseline}"] = lambda: time_baseline(args.baseline, args.data, positions)
    seconds: dict[str, list[float]] = {name: [] for name in paths}
    cpu_seconds: dict[str, list[float]] = {name: [] for name in paths}
    per_100 = 100 / len(positions)
    print(
        f"{len(positions)} redkitchen frames (every {args.step}th), {VOXEL * 100:.0f} cm voxel; "
        "seconds per 100 frames"
    )
    for r in range(args.rounds):
        for name, run in paths.items():
            s, cpu, n = run()
            seconds[name].append(s * per_100)
            cpu_seconds[name].append(cpu * per_100)
            print(
                f"  round {r + 1} {name:10}: {s * per_100:6.2f} s, CPU {cpu * per_100:6.2f} s ({n:,} points)",
                flush=True,
            )
    median = {name: statistics.median(v) for name, v in seconds.items()}
    cpu_median = {name: statistics.median(v) for name, v in cpu_seconds.items()}
    for name, m in median.items():
        ratio = "" if name == "ovsg" else f"; {m / median['ovsg']:.2f}x ovsg's time"
        print(
            f"{name:10} median {m:6.2f} s per 100 frames (CPU {cpu_median[name]:.2f} s: all threads, "
            f"less sensitive to a loaded machine){ratio}"
        )
    print(f"target: ovsg <= 8.3 s per 100 frames: {'met' if median['ovsg'] <= 8.3 else 'NOT met'}")


if __name__ == "__main__":
    main()
