"""The view budget against every view: does capping and de-duplicating each object's views change
the view selection picks and the label it gives?

    python bench/view_budget.py [--seeds 0 1 2 3 4] [--frames 24 96] [--budgets 4 8 12 16 24]
                                [--models probe-color random:ViT-B-32] [--redkitchen]

For each synthetic colour room (tests/synthetic, seeds x frame counts, the e2e parameters) the
frames, fused cloud and segments are ovsg.core.stages' own (default keyframes); every view that
passes the visibility test is encoded once, and for each budget (``max_views``) the views the
budget keeps are looked up in it (a view's crop, hence its feature, does not depend on the other
views). Per model and budget it prints the views encoded, and the share of objects whose
min-entropy view and label equal those of the all-views run (``max_views: null``): the target is
>= 98 %. ``--redkitchen`` adds the views per budget on the shared 7-Scenes frames (no encoding).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "services"))

from ovsg.common.prompts import default_entropy_prompts, default_label_prompts, prompt_text  # noqa: E402
from ovsg.common.schemas import SceneParams  # noqa: E402
from ovsg.core import stages  # noqa: E402
from ovsg.core.datasets import open_dataset  # noqa: E402
from ovsg.core.entropy import l2_normalise  # noqa: E402
from ovsg.core.views import ViewTable  # noqa: E402
from ovsg.encoder.models import load_model  # noqa: E402
from ovsg.evaluation.study import PromptEmbeddings, object_choices  # noqa: E402
from ovsg.evaluation.views import SceneObjects, build_objects  # noqa: E402
from tests.synthetic import make_room_scene, write_replica  # noqa: E402

E2E_PARAMS = {"voxel_size": 0.02, "min_segment_points": 20}  # tests/e2e/scene_checks.py
REDKITCHEN = REPO.parent / "shared" / "data" / "7scenes-redkitchen"
ENCODE_BATCH = 64


def prompts_for(model) -> PromptEmbeddings:
    name = model.info().name
    labels, entropy = default_label_prompts(name), default_entropy_prompts(name)

    def embed(texts: list[str]) -> np.ndarray:
        return l2_normalise(model.encode_texts([prompt_text(t) for t in texts]))

    return PromptEmbeddings(labels, embed(labels), embed(entropy), model.info().logit_scale)


def tables(objects: SceneObjects, params: SceneParams, budgets: list[int | None]) -> dict:
    return {
        b: stages.find_views(
            objects.dataset,
            objects.plan,
            objects.cloud,
            objects.segment,
            params.model_copy(update={"max_views": b}),
        )
        for b in budgets
    }


def encode_all(objects: SceneObjects, table: ViewTable, model):
    views, chunks = [], []
    for crops, batch in stages.crop_batches(
        objects.dataset, objects.plan, table, model.info().input_size, ENCODE_BATCH
    ):
        views.extend(batch)
        chunks.append(model.encode_images(crops))
    return views, np.concatenate(chunks)


def agreement(objects: SceneObjects, views, features, table_b: ViewTable, prompts) -> tuple[int, int, int]:
    """(objects, same view, same label) of the budget's views against every view's."""
    row_of = {(v.object_id, v.frame): i for i, v in enumerate(views)}
    frame_ids = objects.cloud.frame_ids  # frame position -> the frame's own index (ViewRef.frame)
    rows = [
        row_of[(int(s), frame_ids[int(p)])] for s, p in zip(table_b.segment, table_b.frame_pos, strict=True)
    ]
    full = object_choices(views, features, prompts, "min_entropy")
    budget = object_choices([views[r] for r in rows], features[rows], prompts, "min_entropy")
    same_view = sum(budget[o].view == full[o].view for o in full)
    same_label = sum(budget[o].label == full[o].label for o in full)
    return len(full), same_view, same_label


def room_objects(seed: int, n_frames: int, tmp: Path, params: SceneParams) -> SceneObjects:
    root = write_replica(make_room_scene(n_frames=n_frames, seed=seed), tmp / f"room-{seed}-{n_frames}")
    return build_objects(open_dataset(root), params, "region-growing")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--frames", type=int, nargs="+", default=[24])
    ap.add_argument("--budgets", type=int, nargs="+", default=[8, 12, 16, 20])
    ap.add_argument("--models", nargs="+", default=["probe-color", "random:ViT-B-32"])
    ap.add_argument("--redkitchen", action="store_true")
    args = ap.parse_args()
    params = SceneParams(**E2E_PARAMS)
    budgets: list[int | None] = [None, *args.budgets]
    totals = {(m, b): np.zeros(4, np.int64) for m in args.models for b in args.budgets}
    with tempfile.TemporaryDirectory(prefix="ovsg-budget-") as tmp:
        rooms = []
        for n_frames in args.frames:
            for seed in args.seeds:
                objects = room_objects(seed, n_frames, Path(tmp), params)
                rooms.append(
                    (f"room seed {seed}, {n_frames} frames", objects, tables(objects, params, budgets))
                )
                print(
                    f"{rooms[-1][0]}: frames kept {len(objects.plan.positions)}/{n_frames}, "
                    f"segments {objects.stats['n_segments']}, views "
                    + " ".join(f"{b or 'all'}:{len(t)}" for b, t in rooms[-1][2].items()),
                    flush=True,
                )
        for name in args.models:
            model = load_model(name, device="cpu")
            prompts = prompts_for(model)
            t = time.perf_counter()
            for _, objects, by_budget in rooms:
                views, features = encode_all(objects, by_budget[None], model)
                for b in args.budgets:
                    n, view, label = agreement(objects, views, features, by_budget[b], prompts)
                    totals[(name, b)] += (n, view, label, len(by_budget[b]))
            n_all = sum(len(r[2][None]) for r in rooms)
            print(f"\n{name}: {n_all} views in all, encoded in {time.perf_counter() - t:.0f} s")
            header = ("max_views", "views", "share", "objects", "same view", "same label")
            print(" ".join(f"{h:>{w}}" for h, w in zip(header, (9, 7, 6, 7, 10, 10), strict=True)))
            for b in args.budgets:
                n, view, label, encoded = totals[(name, b)]
                print(
                    f"{b:>9} {encoded:>7} {encoded / n_all:>6.2f} {n:>7} {100 * view / n:>9.1f}% "
                    f"{100 * label / n:>9.1f}%"
                )
            model.close()
    if args.redkitchen:
        redkitchen(budgets)
    return 0


def redkitchen(budgets: list[int | None]) -> None:
    if not REDKITCHEN.exists():
        print(f"needs {REDKITCHEN}")
        return
    params = SceneParams()
    objects = build_objects(open_dataset(REDKITCHEN), params, "region-growing")
    counts = {b: len(t) for b, t in tables(objects, params, budgets).items()}
    print(
        f"\nredkitchen (default params: {len(objects.plan.positions)} keyframes of 500, "
        f"{objects.stats['n_segments']} segments): views "
        + " ".join(f"{b or 'all'}:{n}" for b, n in counts.items())
    )


if __name__ == "__main__":
    sys.exit(main())
