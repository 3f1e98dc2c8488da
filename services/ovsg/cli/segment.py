"""``ovsg segment``: normals + region growing on a point cloud file, labels to a .npy file."""

from __future__ import annotations

import argparse
import sys


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment a point cloud (.ply/.pcd) by region growing, write per-point labels (.npy)",
        description="Normals and curvature from the k nearest neighbours, then PCL-style region growing "
        "(smooth mode). Labels: int32 per point, 0 = largest segment, -1 = in a segment smaller than "
        "--min-size. Prints points=, segments=, unassigned=, seconds= (normals + growing, after the "
        "compiled kernels are loaded), normals_seconds=, growing_seconds=, peak_rss_mb=.",
    )
    p.add_argument("cloud", help="input point cloud, .ply or .pcd (read with open3d)")
    p.add_argument("--out", required=True, help="output labels, .npy")
    p.add_argument(
        "--method",
        choices=["paper", "convex"],
        default="paper",
        help="paper: PCL's region growing exactly (default, what bench/segmentation.py compares with "
        "PCL); convex: the service's default segmenter (normals in the file, if any, are taken as the "
        "directions the points were seen from)",
    )
    p.add_argument(
        "--knn", type=int, default=None, help="neighbours per point (default: 100 paper, 60 convex)"
    )
    p.add_argument(
        "--smoothness", type=float, default=0.05, help="paper: angle threshold in radians (default 0.05)"
    )
    p.add_argument(
        "--curvature", type=float, default=1.0, help="paper: curvature threshold for seeds (default 1.0)"
    )
    p.add_argument("--min-size", type=int, default=50, help="smallest segment kept (default 50)")
    p.add_argument("--threads", type=int, default=None, help="compute threads (default: all cores)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    import numpy as np
    import open3d as o3d

    from ..core.segmentation import segment_convex, segment_points, warm_up

    path = Path(args.cloud)
    if not path.is_file():
        print(f"ovsg segment: no such file: {path}", file=sys.stderr)
        return 2
    cloud = o3d.io.read_point_cloud(path)
    points = np.asarray(cloud.points, dtype=np.float32)
    if len(points) == 0:
        print(f"ovsg segment: no points read from {path} (open3d reads .ply and .pcd)", file=sys.stderr)
        return 2
    warm_up()
    if args.method == "convex":
        view_dirs = np.asarray(cloud.normals, dtype=np.float32) if cloud.has_normals() else None
        # open3d reads colours as floats in [0, 1]; the segmenter compares them as 8-bit RGB.
        colors = np.rint(np.asarray(cloud.colors) * 255).astype(np.uint8) if cloud.has_colors() else None
        seg = segment_convex(
            points, view_dirs, colors, knn=args.knn or 60, min_size=args.min_size, threads=args.threads
        )
    else:
        seg = segment_points(
            points,
            knn=args.knn or 100,
            smoothness_rad=args.smoothness,
            curvature_threshold=args.curvature,
            min_size=args.min_size,
            threads=args.threads,
        )
    np.save(args.out, seg.labels)
    print(
        f"points={len(points)} segments={seg.n_segments} unassigned={seg.n_unassigned} "
        f"seconds={seg.seconds_normals + seg.seconds_growing:.3f} normals_seconds={seg.seconds_normals:.3f} "
        f"growing_seconds={seg.seconds_growing:.3f} peak_rss_mb={_peak_rss_mb():.0f}"
    )
    return 0


def _peak_rss_mb() -> float:
    """Peak resident set of this process image (VmHWM; ru_maxrss would include a forking parent's)."""
    try:
        with open("/proc/self/status") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


if __name__ == "__main__":  # `python -m ovsg.cli.segment ...`, used by bench/segmentation.py
    parser = argparse.ArgumentParser(prog="ovsg")
    register(parser.add_subparsers(dest="command", required=True))
    sys.exit(run(parser.parse_args(["segment", *sys.argv[1:]])))
