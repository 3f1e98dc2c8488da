"""Precision and recall of the scene graph's relations on synthetic rooms whose truth is known.

    python bench/relations.py [--seeds 5] [--frames 48] [--skip-pipeline]

Each room (tests/synthetic/relations_room.py: a ball and a box on a table, a crate under it, a mug on
a side table, boxes 3-5 cm from walls, a cube in an open bin, clutter) is rendered by ray casting
with Kinect-like depth noise (sigma = 1.2 mm + 1.9 mm (z - 0.4 m)^2, Nguyen et al. 2012), then:

1. **instances**: the noisy points of every frame, each labelled with the object its pixel saw,
   voxelised at 2 cm (majority label): the relations alone, on perfect segments.
2. **pipeline**: the same noisy frames through ovsg's own fusion and region growing
   (ovsg.core.stages, the paper's parameters at a 2 cm voxel); each segment stands for the object
   most of its points lie on; edges between two segments of one object are not scored.

The up axis comes from the cameras' poses refined by horizontal planes (ovsg.core.relations), not
from the known z. Printed: per relation, true/false positives, misses, precision and recall, summed
over the rooms; the up axis' error; the time of one scene_relations call (median).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from ovsg.core.relations import RELATIONS, SYMMETRIC, camera_up, estimate_up, scene_relations  # noqa: E402
from tests.synthetic.relations_room import STRUCTURE, RelationsRoom, make_relations_room  # noqa: E402
from tests.synthetic.scene import SyntheticScene  # noqa: E402

Triple = tuple[str, str, str]


def noisy(depth: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
    out = depth + rng.normal(size=depth.shape) * sigma
    return np.where(depth > 0, out, 0.0).astype(np.float32)


def instance_cloud(
    scene: SyntheticScene, rng: np.random.Generator, voxel: float = 0.02, depth_trunc: float = 4.0
):
    """Noisy back-projected points of every frame up to ``depth_trunc`` (the pipeline's default:
    beyond 4 m the noise model gives a sigma over 2.6 cm), voxelised, with the majority instance
    per voxel."""
    points, labels = [], []
    K = scene.K
    for i, pose in enumerate(scene.poses):
        _, depth, instance = scene.render(i)
        depth = noisy(depth, rng)
        v, u = np.nonzero((depth > 0) & (depth <= depth_trunc))
        z = depth[v, u].astype(np.float64)
        cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
        points.append(cam @ pose[:3, :3].T + pose[:3, 3])
        labels.append(instance[v, u].astype(np.int64))
    pts, lab = np.concatenate(points), np.concatenate(labels)
    keep = lab > 0
    pts, lab = pts[keep], lab[keep]
    key = np.floor(pts / voxel).astype(np.int64)
    _, voxel_of, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    voxel_of = voxel_of.ravel()
    # majority label per voxel: count (voxel, label) pairs, keep the largest per voxel
    pair, pair_counts = np.unique(np.stack([voxel_of, lab], 1), axis=0, return_counts=True)
    order = np.lexsort((-pair_counts, pair[:, 0]))
    first = np.r_[True, pair[order][1:, 0] != pair[order][:-1, 0]]
    majority = pair[order][first]
    centroids = np.zeros((len(counts), 3))
    np.add.at(centroids, voxel_of, pts)
    centroids /= counts[:, None]
    label = np.zeros(len(counts), np.int64)
    label[majority[:, 0]] = majority[:, 1]
    return centroids.astype(np.float32), label.astype(np.int32)


def pipeline_cloud(room: RelationsRoom, rng: np.random.Generator, workdir: Path):
    """The room through ovsg's fusion and region growing; segments mapped to their majority object."""
    from PIL import Image

    from ovsg.common.schemas import SceneParams
    from ovsg.core import stages
    from ovsg.core.datasets import open_dataset

    scene = room.scene
    root = workdir / "frames"
    root.mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(scene.poses):
        color, depth, _ = scene.render(i)
        Image.fromarray(color).save(root / f"frame-{i:06d}.color.png")
        mm = np.clip(np.rint(noisy(depth, rng) * 1000), 0, 65535).astype(np.uint16)
        Image.fromarray(mm).save(root / f"frame-{i:06d}.depth.png")
        np.savetxt(root / f"frame-{i:06d}.pose.txt", pose)
    np.savetxt(root / "camera-intrinsics.txt", scene.K)
    dataset = open_dataset(root, None)
    params = SceneParams(voxel_size=0.02, min_segment_points=20, segmenter="paper")
    plan = stages.select_frames(dataset, params)
    cloud = stages.fuse(dataset, plan, params)
    seg = stages.segment(cloud, params)
    instance = scene.instance_at(cloud.points.astype(np.float64), tol=0.05)
    segment_object = {}
    for s in range(seg.n_segments):
        ids = instance[seg.labels == s]
        ids = ids[ids > 0]
        if len(ids):
            segment_object[s] = int(np.bincount(ids).argmax())
    return cloud.points, seg.labels, segment_object


def score(predicted: set[Triple], truth: set[Triple]) -> dict[str, Counter]:
    out: dict[str, Counter] = {r: Counter() for r in RELATIONS}
    for s, r, t in predicted:
        out[r]["tp" if (s, r, t) in truth else "fp"] += 1
    for s, r, t in truth:
        if (s, r, t) not in predicted:
            out[r]["fn"] += 1
    return out


def to_names(edges, name_of: dict[int, str]) -> set[Triple]:
    """Edges between segments as relations between the objects they stand for. When several
    segment pairs of one object pair disagree (the top of a box is near the floor, its sides on
    it), a vertical relation (inside, on, under) wins over next_to and near."""
    out: set[Triple] = set()
    for e in edges:
        s, t = name_of.get(e.source), name_of.get(e.target)
        if s is None or t is None or s == t or (s in STRUCTURE and t in STRUCTURE):
            continue
        if e.relation in SYMMETRIC:
            s, t = sorted((s, t))
        out.add((s, e.relation, t))
    vertical = {frozenset((s, t)) for s, r, t in out if r not in SYMMETRIC}
    return {(s, r, t) for s, r, t in out if r not in SYMMETRIC or frozenset((s, t)) not in vertical}


def run_relations(points, labels, poses) -> tuple[list, float, float, str]:
    axis = estimate_up(points, labels, camera_up(np.stack(poses)))
    error = float(np.degrees(np.arccos(np.clip(axis.up[2], -1, 1))))
    start = time.perf_counter()
    edges = scene_relations(points, labels, np.array(axis.up))
    return edges, time.perf_counter() - start, error, axis.source


def table(title: str, totals: dict[str, Counter]) -> None:
    print(f"\n{title}")
    print(f"{'relation':<9} {'tp':>4} {'fp':>4} {'fn':>4} {'precision':>10} {'recall':>8}")
    for r in RELATIONS:
        c = totals[r]
        p = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else float("nan")
        rec = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else float("nan")
        print(f"{r:<9} {c['tp']:>4} {c['fp']:>4} {c['fn']:>4} {p:>10.2f} {rec:>8.2f}")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--frames", type=int, default=48)
    parser.add_argument("--skip-pipeline", action="store_true")
    parser.add_argument("--verbose", action="store_true", help="list every wrong and missed edge")
    args = parser.parse_args()

    modes = ["instances"] + ([] if args.skip_pipeline else ["pipeline"])
    totals = {m: {r: Counter() for r in RELATIONS} for m in modes}
    seconds: dict[str, list[float]] = {m: [] for m in modes}
    for seed in range(args.seeds):
        room = make_relations_room(seed, n_frames=args.frames)
        rng = np.random.default_rng(100 + seed)
        points, labels = instance_cloud(room.scene, rng)
        edges, took, error, source = run_relations(points, labels, room.scene.poses)
        results = {"instances": (to_names(edges, room.names), took, len(points))}
        line = f"seed {seed}: up {error:.2f} deg off ({source}); instances: {len(points)} points {took:.2f} s"
        if not args.skip_pipeline:
            with tempfile.TemporaryDirectory() as tmp:
                pts, seg, segment_object = pipeline_cloud(room, rng, Path(tmp))
            edges, took, _, _ = run_relations(pts, seg, room.scene.poses)
            name_of = {s: room.names[o] for s, o in segment_object.items()}
            results["pipeline"] = (to_names(edges, name_of), took, len(pts))
            line += f"; pipeline: {len(pts)} points, {seg.max() + 1} segments, {took:.2f} s"
        print(line, flush=True)
        for mode, (predicted, took, _) in results.items():
            seconds[mode].append(took)
            for r, c in score(predicted, room.truth).items():
                totals[mode][r] += c
            if args.verbose:
                print(f"  {mode} wrong: {sorted(predicted - room.truth)}")
                print(f"  {mode} missed: {sorted(room.truth - predicted)}")
    for mode in modes:
        table(
            f"{mode} ({args.seeds} rooms; scene_relations median {statistics.median(seconds[mode]):.2f} s)",
            totals[mode],
        )


if __name__ == "__main__":
    main()
