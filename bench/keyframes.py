"""Frames kept by motion keyframes (ovsg.core.stages.select_frames), from the poses alone.

    python bench/keyframes.py [--seeds 0 1 2 3 4] [--room-frames 24 480]

Prints, for the shared 7-Scenes redkitchen frames, the camera's motion between consecutive frames
and the frames kept for a grid of (translation, rotation) thresholds, the defaults marked; then
the frames the defaults keep of the synthetic colour rooms (tests/synthetic: cameras on a 2.4 m
circle, seeds x frame counts).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from ovsg.common.schemas import SceneParams  # noqa: E402
from ovsg.core import stages  # noqa: E402
from ovsg.core.datasets import open_dataset  # noqa: E402
from tests.synthetic import make_room_scene  # noqa: E402

REDKITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
GRID = [(0.02, 5.0), (0.05, 5.0), (0.05, 10.0), (0.10, 10.0), (0.10, 15.0), (0.20, 20.0)]


def turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = (np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2
    return math.degrees(math.acos(min(max(cos, -1.0), 1.0)))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--room-frames", type=int, nargs="+", default=[24, 480])
    args = ap.parse_args()
    default = SceneParams()
    defaults = (default.keyframe_translation, default.keyframe_rotation)
    if REDKITCHEN.exists():
        dataset = open_dataset(REDKITCHEN)
        poses = [dataset.pose(i) for i in range(len(dataset))]
        moved = [float(np.linalg.norm(b[:3, 3] - a[:3, 3])) for a, b in zip(poses, poses[1:], strict=False)]
        turned = [turn_deg(a, b) for a, b in zip(poses, poses[1:], strict=False)]
        print(
            f"redkitchen: {len(poses)} frames; between consecutive frames the camera moves median "
            f"{1000 * np.median(moved):.1f} mm (max {1000 * max(moved):.1f}, path {sum(moved):.2f} m) and "
            f"turns median {np.median(turned):.2f} deg (max {max(turned):.2f}, total {sum(turned):.0f})"
        )
        print(f"{'translation m':>13} {'rotation deg':>12} {'kept':>5}")
        for t, r in GRID:
            kept = len(stages.keyframes(poses, t, r))
            mark = "  <- default" if (t, r) == defaults else ""
            print(f"{t:>13.2f} {r:>12.0f} {kept:>5}{mark}")
        for stride in (5, 10):
            print(f"(stride {stride} alone keeps {len(range(0, len(poses), stride))})")
    else:
        print(f"no {REDKITCHEN}: redkitchen skipped")
    for n_frames in args.room_frames:
        kept = [
            len(stages.keyframes(make_room_scene(n_frames=n_frames, seed=s).poses, *defaults))
            for s in args.seeds
        ]
        print(f"synthetic rooms, {n_frames} frames, seeds {args.seeds}: defaults keep {kept}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
