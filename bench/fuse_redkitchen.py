"""The segmentation benchmark cloud: 7-Scenes redkitchen fused with open3d.

Frames 0-499, every 5th, depth truncated at 4 m, back-projected with the dataset intrinsics, moved to
the world frame with each frame's world_T_camera pose, concatenated and voxel-downsampled at 1 cm
(open3d averages the points of each voxel). Usage:

    python bench/fuse_redkitchen.py OUT.ply [--data DIR]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import open3d as o3d

DEFAULT_DATA = Path("/work/shared/data/7scenes-redkitchen")
EXPECTED_POINTS = 1_020_131  # the count the dataset's SOURCE.md states for these settings


def fuse_redkitchen(
    data_dir: Path = DEFAULT_DATA,
    frames: range = range(0, 500, 5),
    depth_trunc: float = 4.0,
    voxel_size: float = 0.01,
) -> o3d.geometry.PointCloud:
    k = np.loadtxt(data_dir / "camera-intrinsics.txt")
    intrinsic = o3d.camera.PinholeCameraIntrinsic(640, 480, k[0, 0], k[1, 1], k[0, 2], k[1, 2])
    fused = o3d.geometry.PointCloud()
    for i in frames:
        depth = o3d.io.read_image(str(data_dir / f"frame-{i:06d}.depth.png"))
        world_t_camera = np.loadtxt(data_dir / f"frame-{i:06d}.pose.txt")
        # open3d drops depth 0 and anything beyond depth_trunc (which includes the 65535 invalid code).
        frame = o3d.geometry.PointCloud.create_from_depth_image(
            depth, intrinsic, np.linalg.inv(world_t_camera), depth_scale=1000.0, depth_trunc=depth_trunc
        )
        fused += frame
    return fused.voxel_down_sample(voxel_size)


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("out", type=Path, help="output .ply or .pcd")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA)
    args = parser.parse_args()
    start = time.perf_counter()
    cloud = fuse_redkitchen(args.data)
    n = len(cloud.points)
    note = (
        ""
        if n == EXPECTED_POINTS
        else f" (expected {EXPECTED_POINTS:,}, difference {n - EXPECTED_POINTS:+,})"
    )
    print(f"fused points={n:,}{note} seconds={time.perf_counter() - start:.1f}")
    o3d.io.write_point_cloud(str(args.out), cloud, write_ascii=False)


if __name__ == "__main__":
    main()
