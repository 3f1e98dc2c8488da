"""Segmentation benchmark: ovsg's normals + region growing against PCL 1.13 on the same cloud, same run.

    python bench/segmentation.py [--workdir DIR] [--min-size 50] [--threads 2] [--skip-synthetic]

Steps: fuse the 7-Scenes redkitchen cloud (bench/fuse_redkitchen.py) and write it as a binary
float32 PCD; build bench/pcl/region_growing.cpp against the system's PCL (g++ + pkg-config; Debian:
`apt-get install -y libpcl-dev`); run PCL's program and `python -m ovsg.cli.segment`,
each in its own process (each reports its own peak RSS); compare the labels. Agreement: for every
PCL segment of >= 100 points, the best IoU with any of our segments, averaged with the segment
sizes as weights.
Then, unless skipped, over-/under-segmentation against ground-truth instances on the synthetic room
of tests/synthetic.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "bench"))
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from fuse_redkitchen import EXPECTED_POINTS, fuse_redkitchen  # noqa: E402

PCL_SOURCE = REPO / "bench" / "pcl" / "region_growing.cpp"
PCL_PACKAGES = ["pcl_segmentation", "pcl_features", "pcl_io", "pcl_search", "pcl_kdtree", "pcl_common"]


def write_pcd(
    path: Path, points: np.ndarray, normals: np.ndarray | None = None, colors: np.ndarray | None = None
) -> None:
    """Binary PCD with float32 x y z (and normal_x normal_y normal_z, and rgb — PCL's packed
    0x00RRGGBB in a float's bits — if given): both programs read exactly the same cloud."""
    fields = np.ascontiguousarray(points, dtype=np.float32)
    names = "x y z"
    if normals is not None:
        fields = np.ascontiguousarray(np.concatenate([fields, normals.astype(np.float32)], axis=1))
        names += " normal_x normal_y normal_z"
    if colors is not None:
        rgb = colors.astype(np.uint32)
        packed = ((rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]).view(np.float32)
        fields = np.ascontiguousarray(np.concatenate([fields, packed[:, None]], axis=1))
        names += " rgb"
    n, width = fields.shape
    header = (
        f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {names}\n"
        f"SIZE {' '.join(['4'] * width)}\nTYPE {' '.join(['F'] * width)}\nCOUNT {' '.join(['1'] * width)}\n"
        f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
    )
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(fields.tobytes())


def build_pcl_program(workdir: Path, source: Path = PCL_SOURCE, packages: list[str] = PCL_PACKAGES) -> Path:
    """``source`` (a bench/pcl/*.cpp) compiled against the system's PCL into ``workdir``, unless
    the binary there is newer than the source and the headers beside it."""
    binary = workdir / f"pcl_{source.stem}"
    newest_source = max(f.stat().st_mtime for f in [source, *source.parent.glob("*.h")])
    if binary.exists() and binary.stat().st_mtime > newest_source:
        return binary
    if shutil.which("pkg-config") is None or subprocess.run(["pkg-config", "--exists", *packages]).returncode:
        sys.exit("PCL not found: apt-get install -y libpcl-dev pkg-config g++")
    # pkg-config rather than CMake: Debian's PCLConfig.cmake pulls in a VTK target set that fails to
    # configure without MPI's CMake files.
    flags = subprocess.run(
        ["pkg-config", "--cflags", "--libs", *packages], check=True, capture_output=True, text=True
    ).stdout.split()
    cmd = ["g++", "-O2", "-std=c++17", "-fopenmp", str(source), "-o", str(binary), *flags]
    print("building the PCL peer:", " ".join(cmd[:6]), "... $(pkg-config ...)")
    subprocess.run(cmd, check=True, stderr=subprocess.DEVNULL)
    return binary


def run(cmd: list[str], env: dict[str, str]) -> dict[str, float]:
    """Run cmd; the key=value fields of its last output line (both programs report their own peak
    RSS as VmHWM: a child's ru_maxrss would include this process's fused cloud, copied at fork)."""
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if proc.returncode:
        sys.exit(f"{cmd[0]} failed with exit code {proc.returncode}:\n{proc.stdout}{proc.stderr}")
    return {key: float(value) for key, value in re.findall(r"(\w+)=([-\d.e]+)", proc.stdout.splitlines()[-1])}


def best_match_agreement(reference: np.ndarray, ours: np.ndarray, min_points: int = 100) -> tuple[float, int]:
    """Size-weighted mean over reference segments of >= min_points of the best IoU with one of ours."""
    ref_sizes = np.bincount(reference[reference >= 0])
    our_sizes = np.bincount(ours[ours >= 0], minlength=1)
    both = (reference >= 0) & (ours >= 0)
    width = np.int64(len(our_sizes))
    pairs, overlap = np.unique(reference[both].astype(np.int64) * width + ours[both], return_counts=True)
    ref_of, our_of = pairs // width, pairs % width
    iou = overlap / (ref_sizes[ref_of] + our_sizes[our_of] - overlap)
    best = np.zeros(len(ref_sizes))
    np.maximum.at(best, ref_of, iou)
    big = ref_sizes >= min_points
    return float((best[big] * ref_sizes[big]).sum() / max(ref_sizes[big].sum(), 1)), int(big.sum())


def redkitchen_versus_pcl(workdir: Path, min_size: int, threads: int) -> None:
    cloud_path = workdir / "redkitchen.pcd"
    start = time.perf_counter()
    cloud = fuse_redkitchen()
    points = np.asarray(cloud.points, dtype=np.float32)
    n = len(points)
    print(f"cloud: {n:,} points (fused in {time.perf_counter() - start:.1f} s)", end="")
    if n != EXPECTED_POINTS:
        # Not a voxel-origin effect: floor grids at two origins give 1,113,891 and 1,114,110.
        print(f"; the issue states {EXPECTED_POINTS:,} ({n - EXPECTED_POINTS:+,}; not a voxel-origin effect)")
    else:
        print()
    write_pcd(cloud_path, points)
    del cloud, points

    binary = build_pcl_program(workdir)
    pcl_labels, our_labels = workdir / "pcl_labels.bin", workdir / "ours.npy"
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    settings = [
        "100",
        "0.05",
        "1.0",
        str(min_size),
        str(threads),
    ]  # k, smoothness, curvature, min size, threads
    pcl = run([str(binary), str(cloud_path), str(pcl_labels), *settings], env)
    our_cmd = [sys.executable, "-m", "ovsg.cli.segment", str(cloud_path), "--out", str(our_labels)]
    our_cmd += ["--min-size", str(min_size), "--threads", str(threads)]
    ours = run(our_cmd, dict(env, PYTHONPATH=str(REPO / "services")))

    pcl["seconds"] = pcl["normals_seconds"] + pcl["growing_seconds"]
    reference = np.fromfile(pcl_labels, dtype=np.int32)
    pcl["unassigned"] = int((reference < 0).sum())
    for name, row in (("PCL 1.13", pcl), ("ovsg", ours)):
        normals, growing, total = row["normals_seconds"], row["growing_seconds"], row["seconds"]
        print(
            f"{name + ':':10} normals {normals:.2f} s + growing {growing:.2f} s = {total:.2f} s, "
            f"{int(row['segments'])} segments, {int(row['unassigned'])} points unassigned, "
            f"peak RSS {row['peak_rss_mb'] / 1024:.2f} GB"
        )
    agreement, n_big = best_match_agreement(reference, np.load(our_labels))
    print(f"speed-up:  {pcl['seconds'] / ours['seconds']:.1f}x (target >= 10x); peak RSS target <= 2.5 GB")
    print(
        f"agreement: {agreement:.4f} size-weighted best-match IoU over {n_big} PCL segments of >= 100 points "
        "(target >= 0.90)"
    )


def synthetic_room_quality(min_size: int, voxel: float = 0.02) -> None:
    """Over-/under-segmentation against the ground-truth instances of tests/synthetic's room."""
    try:
        from tests.synthetic.scene import make_room_scene
    except ImportError as exc:
        print(f"synthetic room: skipped ({exc})")
        return
    import open3d as o3d

    from ovsg.core.segmentation import segment_points

    scene = make_room_scene()
    fused = o3d.geometry.PointCloud()
    intrinsic = o3d.camera.PinholeCameraIntrinsic(
        scene.width, scene.height, scene.K[0, 0], scene.K[1, 1], scene.K[0, 2], scene.K[1, 2]
    )
    for i in range(len(scene.poses)):
        _, depth, _ = scene.render(i)
        fused += o3d.geometry.PointCloud.create_from_depth_image(
            o3d.geometry.Image(depth),
            intrinsic,
            np.linalg.inv(scene.poses[i]),
            depth_scale=1.0,
            depth_trunc=10.0,
        )
    points = np.asarray(fused.voxel_down_sample(voxel).points, dtype=np.float32)
    truth = scene.instance_at(points)
    seg = segment_points(points, min_size=min_size)
    labels = seg.labels
    # Under-segmentation: points in segments whose majority instance holds < 90% of them.
    impure = 0
    for s in range(seg.n_segments):
        ids = truth[labels == s]
        impure += len(ids) if np.bincount(ids).max() < 0.9 * len(ids) else 0
    assigned = int((labels >= 0).sum())
    # Over-segmentation: instances whose largest segment holds < 90% of them; segments per instance.
    split, per_instance = 0, []
    instances = [i for i in np.unique(truth) if i > 0 and (truth == i).sum() >= 100]
    for i in instances:
        own = labels[truth == i]
        counts = np.bincount(own[own >= 0], minlength=1)
        split += counts.max() < 0.9 * len(own)
        per_instance.append(int((counts >= 0.05 * len(own)).sum()))
    print(
        f"synthetic room ({len(points):,} points at {voxel * 100:.0f} cm, {len(instances)} instances, "
        f"{seg.n_segments} segments): under-segmented points {impure / max(assigned, 1):.3f}, "
        f"over-segmented instances {split}/{len(instances)}, segments (>= 5%) per instance "
        f"{np.mean(per_instance):.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/ovsg-bench-segmentation"))
    parser.add_argument("--min-size", type=int, default=50)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--skip-synthetic", action="store_true")
    args = parser.parse_args()
    args.workdir.mkdir(parents=True, exist_ok=True)
    redkitchen_versus_pcl(args.workdir, args.min_size, args.threads)
    if not args.skip_synthetic:
        synthetic_room_quality(args.min_size)


if __name__ == "__main__":
    main()
