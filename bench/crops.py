"""Bulk crops vs one PIL resize per crop, on real boxes from the 7-Scenes redkitchen frames.

The boxes are the pipeline's own: frames 0-499 every 10th fused at 3 cm, region growing, view
association with the paper's crop scale 1.5. Prints crops/s of ovsg's bulk path
(ovsg.core.crops.crop_and_resize, one call per frame) and of the naive peer (PIL crop +
resize per view), both at 224 px, and the ratio. Target: >= 2,000 crops/s on 2 cores.

    python bench/crops.py [--size 224] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from ovsg.core.crops import crop_and_resize
from ovsg.core.datasets import open_dataset
from ovsg.core.fusion import fuse_frames
from ovsg.core.segmentation import segment_points
from ovsg.core.views import ViewParams, associate_views

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "7scenes-redkitchen"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--repeats", type=int, default=3)
    # The ingestion worker runs crops on one torch thread (see ovsg.ingestion.cli).
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    if not DATA.exists():
        print(f"needs {DATA}")
        return 1
    torch.set_num_threads(args.threads)
    ds = open_dataset(DATA)
    positions = list(range(0, len(ds), 10))
    frames = [ds.load(i) for i in positions]
    cloud = fuse_frames(iter(frames), voxel_size=0.03, depth_trunc=4.0)
    seg = segment_points(cloud.points, min_size=50)
    table = associate_views(cloud, seg.labels, enumerate(frames), ViewParams(crop_scale=1.5))
    by_frame = [(frames[p].color, table.bbox[table.frame_pos == p]) for p in np.unique(table.frame_pos)]
    n = len(table)
    sides = np.maximum(table.bbox[:, 2] - table.bbox[:, 0], table.bbox[:, 3] - table.bbox[:, 1])
    print(
        f"views={n} frames={len(by_frame)} box side median={np.median(sides):.0f}px max={sides.max():.0f}px"
    )

    def bulk() -> None:
        for image, boxes in by_frame:
            crop_and_resize(image, boxes, args.size)

    def naive() -> None:
        for image, boxes in by_frame:
            pil = Image.fromarray(image)
            for x0, y0, x1, y1 in boxes:
                np.asarray(pil.crop((int(x0), int(y0), int(x1), int(y1))).resize((args.size, args.size)))

    rates = {}
    for name, fn in (("bulk", bulk), ("naive_pil", naive)):
        fn()  # warm up
        times = []
        for _ in range(args.repeats):
            t = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t)
        rates[name] = n / statistics.median(times)
        print(f"{name}: {rates[name]:.0f} crops/s (median of {args.repeats})")
    print(f"ratio={rates['bulk'] / rates['naive_pil']:.2f} target_bulk>=2000 met={rates['bulk'] >= 2000}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
