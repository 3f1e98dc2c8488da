"""Time to a ready scene: the redkitchen upload with today's default params against the defaults
before keyframes and the view budget, side by side in one run, through the real pipeline.

    OMP_NUM_THREADS=1 python bench/time_to_ready.py [--old-frames 500] [--rooms 5] [--skip-redkitchen]

1. **Colour rooms** (tests/synthetic, seeds 0..rooms-1, the e2e parameters): ``ovsg serve --model
   probe-color``; each room is uploaded with the new defaults and with the old ones, and the top
   answer to "the <colour> object" for each of the six colours is compared (same object id) and
   checked against the ground truth. Target: every answer unchanged.
2. **redkitchen** (the shared 500 Kinect frames, uploaded as a folder, default params):
   ``ovsg serve --model random:ViT-B-32`` on the CPU; the seconds from upload to ready with the new
   defaults (keyframes, view budget) and with the old defaults (``OLD_DEFAULTS``: every frame,
   every view), and the ratio. Target: >= 5x sooner. ``--old-frames N`` runs the old defaults on
   the first N frames only (a prefix: its time is a lower bound of the whole upload's, so the
   ratio printed for it is a lower bound too) and then projects the whole upload's time: encoding
   is nearly all of it and each view costs the same, so the prefix's seconds are scaled by the
   views the old defaults give all 500 frames (counted through ``ovsg.core.stages``, no encoding)
   over the prefix's views. The default is all 500 (no projection).

The scene records' stats (per-stage seconds, frames kept, views considered and encoded) are
printed for every upload.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))
sys.path.insert(0, str(REPO / "clients" / "python"))

from ovsg.common import artifacts  # noqa: E402
from ovsg_client import OvsgClient  # noqa: E402
from tests.conftest import free_port  # noqa: E402
from tests.e2e.scene_checks import E2E_PARAMS, majority_instance  # noqa: E402
from tests.procs import ServiceProcess  # noqa: E402
from tests.synthetic import PROBE_COLORS, make_archive, make_room_scene, write_replica  # noqa: E402

REDKITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
# SceneParams' defaults before keyframes and the view budget: every frame (stride 1), every view.
OLD_DEFAULTS = {"keyframe_translation": 0.0, "keyframe_rotation": 0.0, "max_views": None}
STAT_KEYS = (
    "n_frames_total",
    "n_frames_kept",
    "n_points",
    "n_segments",
    "n_views_considered",
    "n_views_encoded",
    "seconds_loading",
    "seconds_mapping",
    "seconds_segmenting",
    "seconds_encoding",
    "seconds_finalizing",
)


def serve(model: str, tmp: Path) -> tuple[ServiceProcess, OvsgClient]:
    port = free_port()
    name = f"serve-{model.replace(':', '-')}"
    proc = ServiceProcess(
        name, ["serve", "--port", str(port), "--data", str(tmp / name), "--model", model], tmp
    ).start()
    proc.wait_http(f"http://127.0.0.1:{port}/healthz", timeout=300)
    return proc, OvsgClient(f"http://127.0.0.1:{port}", timeout=600)


def upload(client: OvsgClient, path: Path, params: dict, label: str) -> tuple[str, float, dict]:
    t = time.perf_counter()
    created = client.upload(path, name=label, params=params)
    record = client.wait(created["id"], timeout=24 * 3600)
    seconds = time.perf_counter() - t
    if record["status"] != "ready":
        raise RuntimeError(f"{label}: {record}")
    stats = record["stats"]
    print(
        f"{label}: ready in {seconds:.1f} s; " + ", ".join(f"{k}={stats.get(k)}" for k in STAT_KEYS),
        flush=True,
    )
    return created["id"], seconds, stats


def colour_rooms(n_rooms: int, tmp: Path) -> bool:
    proc, client = serve("probe-color", tmp)
    unchanged = right = total = 0
    try:
        for seed in range(n_rooms):
            scene = make_room_scene(n_frames=24, seed=seed)
            archive = make_archive(write_replica(scene, tmp / f"room-{seed}"), tmp / f"room-{seed}.zip")
            answers = {}
            for which, params in (("new", E2E_PARAMS), ("old", {**E2E_PARAMS, **OLD_DEFAULTS})):
                scene_id, _, _ = upload(client, archive, params, f"room {seed} {which} defaults")
                xyz, _, segment = artifacts.decode_ply(client.pointcloud(scene_id))
                for colour in PROBE_COLORS:
                    top = client.query(scene_id, f"the {colour} object", top_k=1)["results"][0]
                    truth = scene.object_by_color(colour).id
                    answers[(which, colour)] = (
                        top["id"],
                        majority_instance(scene, xyz, segment, top["id"]) == truth,
                    )
                client.delete_scene(scene_id)
            for colour in PROBE_COLORS:
                total += 1
                unchanged += answers[("new", colour)][0] == answers[("old", colour)][0]
                right += answers[("new", colour)][1]
    finally:
        proc.stop()
    print(f"colour rooms: {unchanged}/{total} top answers unchanged, {right}/{total} right (new defaults)")
    return unchanged == total


def prefix_copy(n_frames: int, tmp: Path) -> Path:
    """The first n_frames of redkitchen (and its intrinsics) in a folder of their own."""
    out = tmp / f"redkitchen-first-{n_frames}"
    out.mkdir()
    for path in REDKITCHEN.iterdir():
        number = path.name.split(".")[0].removeprefix("frame-")
        if not path.name.startswith("frame-") or int(number) < n_frames:
            shutil.copy2(path, out / path.name)
    return out


def redkitchen(old_frames: int, tmp: Path) -> None:
    proc, client = serve("random:ViT-B-32", tmp)
    try:
        _, new_s, new_stats = upload(client, REDKITCHEN, {}, "redkitchen new defaults (500 frames)")
        old_path = REDKITCHEN if old_frames >= new_stats["n_frames_total"] else prefix_copy(old_frames, tmp)
        label = (
            f"redkitchen old defaults ({old_frames} frames{'' if old_path == REDKITCHEN else ', a prefix'})"
        )
        _, old_s, old_stats = upload(client, old_path, OLD_DEFAULTS, label)
    finally:
        proc.stop()
    ratio = old_s / new_s
    bound = "" if old_path == REDKITCHEN else " (lower bound: the old run saw a prefix)"
    print(
        f"redkitchen time to ready: new {new_s:.1f} s vs old {old_s:.1f} s -> {ratio:.1f}x sooner{bound}; "
        f"views encoded {new_stats['n_views_encoded']} vs {old_stats['n_views_encoded']}; "
        f"target >= 5x met={ratio >= 5}",
        flush=True,
    )
    if old_path != REDKITCHEN:
        project(old_s, old_stats["n_views_encoded"], new_s)


def old_views_all_frames() -> int:
    """Views the old defaults encode for all of redkitchen: the pipeline's stages, no encoding."""
    from ovsg.common.schemas import SceneParams
    from ovsg.core import stages
    from ovsg.core.datasets import open_dataset
    from ovsg.evaluation.views import build_objects

    params = SceneParams(**OLD_DEFAULTS)
    objects = build_objects(open_dataset(REDKITCHEN), params, "region-growing")
    return len(stages.find_views(objects.dataset, objects.plan, objects.cloud, objects.segment, params))


def project(old_prefix_s: float, old_prefix_views: int, new_s: float) -> None:
    views = old_views_all_frames()
    old_s = old_prefix_s * views / old_prefix_views
    print(
        f"redkitchen old defaults, all 500 frames: {views} views -> projected {old_s:.0f} s "
        f"(the prefix's {old_prefix_s:.1f} s x {views}/{old_prefix_views} views); "
        f"projected ratio {old_s / new_s:.1f}x, target >= 5x met={old_s / new_s >= 5}"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--old-frames", type=int, default=500, help="frames of the old-defaults redkitchen run")
    ap.add_argument("--rooms", type=int, default=5)
    ap.add_argument("--skip-redkitchen", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ovsg-ttr-") as tmp:
        ok = colour_rooms(args.rooms, Path(tmp))
        if not args.skip_redkitchen:
            if not REDKITCHEN.exists():
                print(f"needs {REDKITCHEN}")
                return 1
            redkitchen(args.old_frames, Path(tmp))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
