"""The "convex" segmenter against its PCL peer, SupervoxelClustering + LCCPSegmentation, same run.

    python bench/lccp.py [--workdir DIR] [--seeds 0 1] [--threads 2] [--skip-redkitchen]

Clouds, each fused by the pipeline's fusion (``stages.fuse``; the convex segmenter needs the view
directions only that fusion keeps) and written once as a binary PCD (x y z, the view directions as
normals, which ``ovsg segment --method convex`` reads and PCL's program ignores, and the colours,
which the convex segmenter uses as the pipeline does):
- noisy synthetic rooms: tests/synthetic/clutter.py seen through the Kinect-like sensor model
  (tests/synthetic/sensor.py), one per seed, at the default 2 cm voxel;
- real: 7-Scenes redkitchen, every 5th of frames 0-499, 1 cm voxel, depth cut at 4 m (the frames and
  settings of bench/fuse_redkitchen.py).
Per cloud, each in its own process reporting its own seconds (after loading) and peak RSS:
- PCL 1.13: bench/pcl/lccp.cpp with the parameters of PCL's LCCP example (concavity tolerance
  10 deg, smoothness check 0.1, colour 0 / spatial 1 / normal 4) and its -ec -sc switches (extended
  convexity, sanity criterion: without them one noisy convex edge joins the floor, walls and 10 of
  11 objects into one segment), voxel resolution = the cloud's voxel, seed resolution = max(3 cm,
  3 voxels) (the example's 3 cm seed at our 1 cm; 6 cm at 2 cm, so that a supervoxel still spans
  several voxels); normals: k = 60 nearest neighbours (NormalEstimationOMP, as ovsg's k) flipped
  towards each point's view direction, since PCL's own flip towards the origin only suits a single
  camera's cloud;
- ovsg: ``python -m ovsg.cli.segment --method convex`` (segment_convex's defaults, min size 50).
LCCP labels every supervoxel: segments under 50 points count as unassigned, as ovsg's min size does.
Quality: synthetic, the recovery metric of tests/synthetic/recovery.py; redkitchen, the unassigned
share, segments of >= 100 points and the largest segment's share. Target: ovsg >= 10x faster.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from segmentation import build_pcl_program, run, write_pcd  # noqa: E402

from ovsg.common.schemas import SceneParams  # noqa: E402
from ovsg.core import stages  # noqa: E402
from ovsg.core.fusion import FusedCloud  # noqa: E402

LCCP_SOURCE = REPO / "bench" / "pcl" / "lccp.cpp"
LCCP_PACKAGES = ["pcl_segmentation", "pcl_octree", "pcl_features", "pcl_io", "pcl_search", "pcl_kdtree"]
LCCP_PACKAGES += ["pcl_common"]
REDKITCHEN = Path("/work/shared/data/7scenes-redkitchen")
MIN_SIZE = 50


def small_segments_unassigned(labels: np.ndarray, min_size: int = MIN_SIZE) -> np.ndarray:
    """LCCP's labels renumbered 0.. by size, segments under ``min_size`` points (and points in no
    supervoxel) as -1: the convention of ovsg's labels."""
    out = np.full(len(labels), -1, dtype=np.int64)
    valid = labels >= 0
    ids, inverse, sizes = np.unique(labels[valid], return_inverse=True, return_counts=True)
    rank = np.full(len(ids), -1, dtype=np.int64)
    kept = np.flatnonzero(sizes >= min_size)
    rank[kept[np.argsort(-sizes[kept], kind="stable")]] = np.arange(len(kept))
    out[valid] = rank[inverse]
    return out


def both(
    name: str, cloud: FusedCloud, voxel: float, workdir: Path, binary: Path, threads: int
) -> tuple[dict, np.ndarray, dict, np.ndarray]:
    """PCL's LCCP and ovsg's convex segmenter on ``cloud``, each in its own process."""
    pcd, pcl_out, our_out = (
        workdir / f"{name}.pcd",
        workdir / f"{name}-lccp.bin",
        workdir / f"{name}-ours.npy",
    )
    write_pcd(pcd, cloud.points, cloud.view_dirs, cloud.colors)
    seed = max(0.03, 3 * voxel)
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    # voxel seed knn concavity smoothness min_segment_size threads extended sanity
    settings = [str(voxel), str(seed), "60", "10", "0.1", "0", str(threads), "1", "1"]
    pcl = run([str(binary), str(pcd), str(pcl_out), *settings], env)
    our_cmd = [
        sys.executable,
        "-m",
        "ovsg.cli.segment",
        str(pcd),
        "--out",
        str(our_out),
        "--method",
        "convex",
    ]
    our_cmd += ["--min-size", str(MIN_SIZE), "--threads", str(threads)]
    ours = run(our_cmd, dict(env, PYTHONPATH=str(REPO / "services")))
    pcl_labels = small_segments_unassigned(np.fromfile(pcl_out, dtype=np.int32))
    return pcl, pcl_labels, ours, np.load(our_out)


def timing_line(pcl: dict, ours: dict) -> str:
    return (
        f"PCL {pcl['seconds']:.2f} s (normals {pcl['normals_seconds']:.2f} + supervoxels "
        f"{pcl['supervoxel_seconds']:.2f} + LCCP "
        f"{pcl['lccp_seconds']:.2f}; {int(pcl['supervoxels'])} supervoxels), peak RSS "
        f"{pcl['peak_rss_mb'] / 1024:.2f} GB | ovsg {ours['seconds']:.2f} s, peak RSS "
        f"{ours['peak_rss_mb'] / 1024:.2f} GB | ovsg {pcl['seconds'] / ours['seconds']:.1f}x faster"
    )


def synthetic(seeds: list[int], workdir: Path, binary: Path, threads: int) -> list[float]:
    from tests.synthetic.clutter import make_cluttered_room
    from tests.synthetic.recovery import fuse_scene, point_truth, recovery, structure_ids
    from tests.synthetic.scene import with_sensor
    from tests.synthetic.sensor import SensorModel

    voxel = SceneParams().voxel_size
    speedups = []
    for seed in seeds:
        scene = with_sensor(make_cluttered_room(seed), SensorModel(), seed)
        cloud = fuse_scene(scene, voxel)
        pcl, pcl_labels, ours, our_labels = both(f"room{seed}", cloud, voxel, workdir, binary, threads)
        truth = point_truth(scene, cloud.points)
        names = {o.id: o.name for o in scene.objects}
        print(f"noisy room seed {seed} ({len(cloud.points):,} points at {voxel * 100:.0f} cm):")
        for label, labels in (("PCL LCCP", pcl_labels), ("ovsg convex", our_labels)):
            print(f"  {label:12} {recovery(truth, labels, names, structure_ids(scene)).summary()}")
        print(f"  {timing_line(pcl, ours)}")
        speedups.append(pcl["seconds"] / ours["seconds"])
    return speedups


def redkitchen(workdir: Path, binary: Path, threads: int) -> float:
    from ovsg.core.datasets import open_dataset

    params = SceneParams(stride=5, keyframe_translation=0, voxel_size=0.01, depth_trunc=4.0)
    dataset = open_dataset(REDKITCHEN, "7scenes")
    plan = stages.FramePlan(list(range(0, 500, 5)), len(dataset))
    cloud = stages.fuse(dataset, plan, params)
    pcl, pcl_labels, ours, our_labels = both("redkitchen", cloud, 0.01, workdir, binary, threads)
    n = len(cloud.points)
    print(f"redkitchen ({len(plan.positions)} frames, {n:,} points at 1 cm):")
    for label, labels in (("PCL LCCP", pcl_labels), ("ovsg convex", our_labels)):
        sizes = np.bincount(labels[labels >= 0])
        print(
            f"  {label:12} unassigned {(labels < 0).mean():.1%}, {int((sizes >= 100).sum())} segments of "
            f">= 100 points ({len(sizes)} in all), largest {sizes.max() / n:.1%} of the scene"
        )
    print(f"  {timing_line(pcl, ours)}")
    return pcl["seconds"] / ours["seconds"]


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ovsg-bench-lccp"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-redkitchen", action="store_true")
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    binary = build_pcl_program(args.workdir, LCCP_SOURCE, LCCP_PACKAGES)
    speedups = synthetic(args.seeds, args.workdir, binary, args.threads)
    if not args.skip_redkitchen:
        speedups.append(redkitchen(args.workdir, binary, args.threads))
    print(
        f"ovsg convex vs PCL LCCP: {statistics.median(speedups):.1f}x faster (median of {len(speedups)} "
        f"clouds; min {min(speedups):.1f}x; target >= 10x: {'met' if min(speedups) >= 10 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
