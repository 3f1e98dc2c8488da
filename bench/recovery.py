"""Object recovery: the "paper" segmenter (PCL's region growing) against "convex", side by side.

    python bench/recovery.py [--seeds 0 1 2 3] [--objects] [--same-colour] [--no-support-too]
                             [--redkitchen] [--png-dir DIR] [--skip-synthetic]

Synthetic: the cluttered room of tests/synthetic/clutter.py per seed, clean and seen through the
Kinect-like sensor model (tests/synthetic/sensor.py), fused by the pipeline's fusion at the default
2 cm voxel; per segmenter the recovery metric of tests/synthetic/recovery.py (objects recovered at
IoU >= 0.5, pieces per object, share of object points unassigned, objects merged into floor/walls).
With --same-colour also the same rooms with every object in the table's colour, where only shape
can tell objects apart (the convex segmenter uses colour as a tie-breaker: this shows its cost).
With --no-support-too also "convex-nosupport", the convex segmenter without step 7's support test
(part_standoff=None), on the same clouds and in the redkitchen timing runs.
Each segmenter runs with its default parameters (SceneParams' defaults, min_segment_points 50).
Real: 7-Scenes redkitchen (../shared/data), every 5th frame, 1 cm voxel, depth cut at 4 m, fused
by the pipeline's fusion: unassigned share, segments of >= 100 points, the largest segment's share
of the scene, segmentation seconds after warm-up (median of 3 runs, the segmenters alternating);
with --png-dir a top-down picture per segmenter, and one of the first seed's noisy room.
With --objects, each object that is not recovered whole (IoU < 0.5, more than one piece, unassigned
points or merged into floor/walls) is printed with the segments that hold its pieces.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from ovsg.common.schemas import SceneParams  # noqa: E402
from ovsg.core import stages  # noqa: E402
from ovsg.core.fusion import FusedCloud  # noqa: E402
from ovsg.core.relations import camera_up, estimate_up  # noqa: E402
from ovsg.core.segmentation import Segmentation, segment_convex, warm_up  # noqa: E402
from tests.synthetic.clutter import make_cluttered_room  # noqa: E402
from tests.synthetic.recovery import fuse_scene, point_truth, recovery, structure_ids  # noqa: E402
from tests.synthetic.scene import with_sensor  # noqa: E402
from tests.synthetic.sensor import SensorModel  # noqa: E402

SEGMENTERS = ("paper", "convex")
REDKITCHEN = Path("/work/shared/data/7scenes-redkitchen")


def segment(cloud: FusedCloud, segmenter: str) -> tuple[Segmentation, float]:
    start = time.perf_counter()
    if segmenter == "convex-nosupport":  # not a SceneParams choice: the ablation of step 7's test
        seg = segment_convex(
            cloud.points,
            cloud.view_dirs,
            cloud.colors,
            min_size=SceneParams().min_segment_points,
            part_standoff=None,
        )
    else:
        seg = stages.segment(cloud, SceneParams(segmenter=segmenter))  # type: ignore[arg-type]
    return seg, time.perf_counter() - start


def object_failures(score, truth: np.ndarray, labels: np.ndarray, names: dict[int, str]) -> None:
    """Each object that is not one whole segment, and what its pieces are mostly made of."""
    sizes = np.bincount(labels[labels >= 0])
    ids = {name: object_id for object_id, name in names.items()}
    for o in score.objects:
        if o.best_iou >= 0.5 and o.pieces == 1 and o.unassigned == 0 and o.in_structure < 0.25:
            continue
        own = labels[truth == ids[o.name]]
        overlap = np.bincount(own[own >= 0], minlength=len(sizes))
        pieces = []
        for s in np.flatnonzero(overlap >= 0.05 * o.n_points):
            majority = np.bincount(truth[labels == s]).argmax()
            pieces.append(f"{overlap[s]}/{sizes[s]} of a {names.get(int(majority), 'none')} segment")
        print(
            f"    {o.name:10} {o.n_points:6d} pts, IoU {o.best_iou:.2f}, {o.unassigned:.0%} unassigned: "
            + "; ".join(pieces)
        )


def synthetic(
    seeds: list[int],
    objects: bool,
    png_dir: Path | None,
    same_colour: bool = False,
    segmenters: tuple[str, ...] = SEGMENTERS,
) -> None:
    print(
        f"{'room':14} {'segmenter':16} {'recovered':>9} {'pieces':>6} {'unassigned':>10} "
        f"{'merged':>6} {'seconds':>7}"
    )
    rows: dict[tuple[bool, str], list] = {}
    for seed in seeds:
        for noisy in (False, True):
            scene = make_cluttered_room(seed, same_colour=same_colour)
            if noisy:
                scene = with_sensor(scene, SensorModel(), seed)
            cloud = fuse_scene(scene, SceneParams().voxel_size)
            truth = point_truth(scene, cloud.points)
            names = {o.id: o.name for o in scene.objects}
            for segmenter in segmenters:
                seg, seconds = segment(cloud, segmenter)
                score = recovery(truth, seg.labels, names, structure_ids(scene))
                rows.setdefault((noisy, segmenter), []).append(score)
                room = f"seed {seed} {'noisy' if noisy else 'clean'}"
                print(
                    f"{room:14} {segmenter:16} {score.recovered:9.0%} {score.pieces:6.2f} "
                    f"{score.unassigned:10.1%} {score.merged_into_structure:6d} {seconds:7.2f}"
                )
                if objects:
                    object_failures(score, truth, seg.labels, names)
                if png_dir is not None and noisy and seed == seeds[0] and not same_colour:
                    png_dir.mkdir(parents=True, exist_ok=True)
                    up = np.array([0.0, 0.0, 1.0])  # the synthetic rooms are z up
                    top_down_png(
                        cloud.points,
                        seg.labels,
                        up,
                        png_dir / f"segmentation-room-{segmenter}.png",
                        pixel=0.02,
                    )
    print("medians (and means of pieces) over seeds:")
    for (noisy, segmenter), scores in rows.items():
        print(
            f"  {'noisy' if noisy else 'clean'} {segmenter:16}: recovered "
            f"{statistics.median(s.recovered for s in scores):.0%}, pieces "
            f"{statistics.median(s.pieces for s in scores):.2f} (mean "
            f"{statistics.mean(s.pieces for s in scores):.2f}), unassigned "
            f"{statistics.median(s.unassigned for s in scores):.1%}, merged into floor/walls "
            f"{statistics.median(s.merged_into_structure for s in scores)}"
        )


def top_down_png(
    points: np.ndarray, labels: np.ndarray, up: np.ndarray, path: Path, pixel: float = 0.01
) -> None:
    """The cloud seen from above (the highest point per pixel), coloured by segment; unassigned grey."""
    from PIL import Image

    up = up / np.linalg.norm(up)
    east = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    east /= np.linalg.norm(east)
    north = np.cross(up, east)
    uv = points @ np.stack([east, north], 1)
    uv = np.floor((uv - uv.min(axis=0)) / pixel).astype(np.int64)
    order = np.argsort(points @ up)  # lowest first, so the highest point of each pixel is drawn last
    palette = np.random.default_rng(0).integers(40, 256, size=(int(labels.max()) + 2, 3)).astype(np.uint8)
    colour = np.where((labels >= 0)[:, None], palette[labels.clip(min=0)], np.uint8(90))
    image = np.full((uv[:, 1].max() + 1, uv[:, 0].max() + 1, 3), 255, np.uint8)
    image[uv[order, 1], uv[order, 0]] = colour[order]
    Image.fromarray(image).save(path)


def redkitchen(png_dir: Path | None, segmenters: tuple[str, ...] = SEGMENTERS) -> None:
    from ovsg.core.datasets import open_dataset

    params = SceneParams(stride=5, voxel_size=0.01, depth_trunc=4.0)
    dataset = open_dataset(REDKITCHEN, "7scenes")
    plan = stages.select_frames(dataset, params)
    start = time.perf_counter()
    cloud = stages.fuse(dataset, plan, params)
    n = len(cloud.points)
    print(
        f"redkitchen: {len(plan.positions)} frames fused to {n:,} points "
        f"in {time.perf_counter() - start:.1f} s"
    )
    seconds: dict[str, list[float]] = {s: [] for s in segmenters}
    results: dict[str, Segmentation] = {}
    for _ in range(3):  # alternating, so that both see the same load on the shared cores
        for segmenter in segmenters:
            results[segmenter], took = segment(cloud, segmenter)
            seconds[segmenter].append(took)
    for segmenter in segmenters:
        seg = results[segmenter]
        sizes = np.bincount(seg.labels[seg.labels >= 0])
        times = ", ".join(f"{t:.2f}" for t in seconds[segmenter])
        print(
            f"  {segmenter:16}: unassigned {seg.n_unassigned / n:.1%}, "
            f"{int((sizes >= 100).sum())} segments of >= 100 points ({seg.n_segments} in all), "
            f"largest {sizes.max() / n:.1%} of the scene, {statistics.median(seconds[segmenter]):.2f} s "
            f"(median of {times})"
        )
        if png_dir is not None:
            png_dir.mkdir(parents=True, exist_ok=True)
            poses = np.stack([dataset.pose(i) for i in plan.positions])
            up = np.array(estimate_up(cloud.points, seg.labels, camera_up(poses)).up)
            top_down_png(cloud.points, seg.labels, up, png_dir / f"segmentation-redkitchen-{segmenter}.png")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--redkitchen", action="store_true", help="also the real frames")
    parser.add_argument("--png-dir", type=Path, default=None, help="write the redkitchen pictures here")
    parser.add_argument("--skip-synthetic", action="store_true")
    parser.add_argument("--objects", action="store_true", help="print the objects not recovered whole")
    parser.add_argument(
        "--no-support-too",
        action="store_true",
        help='also "convex-nosupport": the convex segmenter without step 7\'s support test',
    )
    parser.add_argument(
        "--same-colour",
        action="store_true",
        help="also the rooms with every object in the table's colour (shape alone tells them apart)",
    )
    args = parser.parse_args()
    segmenters = (*SEGMENTERS, "convex-nosupport") if args.no_support_too else SEGMENTERS
    warm_up()
    if not args.skip_synthetic:
        synthetic(args.seeds, args.objects, args.png_dir, segmenters=segmenters)
        if args.same_colour:
            print("every object in the table's colour:")
            synthetic(args.seeds, args.objects, None, same_colour=True, segmenters=segmenters)
    if args.redkitchen:
        redkitchen(args.png_dir, segmenters)


if __name__ == "__main__":
    main()
