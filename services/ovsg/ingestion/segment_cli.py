"""``ovsg segment``: region growing alone on a point cloud file, timed like PCL's program."""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment a point cloud (.ply/.pcd) with region growing; writes per-point labels (.npy)",
        description="Normals and curvature from the k-NN covariance, then PCL-style region growing. "
        "Prints `points=N segments=S seconds=T`, where T spans normals + growing (the span PCL's "
        "NormalEstimationOMP + RegionGrowing program reports). Labels: 0..S-1 by decreasing size, -1 "
        "for points of segments smaller than --min-size.",
    )
    p.add_argument("cloud", help="input point cloud, .ply or .pcd (positions are used)")
    p.add_argument("--out", required=True, help="output labels, .npy (int32, one per point)")
    p.add_argument("--knn", type=int, default=100, help="neighbours for normals and growing (100)")
    p.add_argument("--smoothness", type=float, default=0.05, help="normal angle threshold, radians (0.05)")
    p.add_argument("--curvature", type=float, default=1.0, help="curvature threshold for seeds (1.0)")
    p.add_argument("--min-size", type=int, default=50, help="smaller segments stay unassigned (50)")
    p.add_argument("--threads", type=int, default=None, help="threads (default: all cores)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    import open3d as o3d

    from .segmentation import segment_points

    cloud = o3d.io.read_point_cloud(args.cloud)
    points = np.asarray(cloud.points, dtype=np.float32)
    if len(points) == 0:
        print(f"error: no points read from {args.cloud}")
        return 2
    seg = segment_points(
        points,
        knn=args.knn,
        smoothness_rad=args.smoothness,
        curvature_threshold=args.curvature,
        min_size=args.min_size,
        threads=args.threads,
    )
    np.save(args.out, seg.labels, allow_pickle=False)
    seconds = seg.seconds_normals + seg.seconds_growing
    print(
        f"points={len(points)} segments={seg.n_segments} seconds={seconds:.3f} "
        f"(normals {seg.seconds_normals:.3f}, growing {seg.seconds_growing:.3f}, unassigned {seg.n_unassigned})"
    )
    return 0
