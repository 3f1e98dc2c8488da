"""``ovsg study``: the paper's Studies 1-3 on a dataset with Replica ground truth, in process (no
server): per-view accuracy, the any-view upper bound and every fusion / selection strategy."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

from ..common import settings as settings_module
from ..common.errors import OvsgError

if TYPE_CHECKING:
    from .study import StudyScores

# Objects: the service's region-growing segments, or the ground-truth objects (the paper's studies).
SEGMENTATIONS = ("region-growing", "gt")
# Fused points of an aligned scene lie on the mesh: a median distance to its vertices above this
# (a few vertex spacings) means the poses are in another frame than the ground truth.
MISALIGNED_M = 0.1
HELP = "the paper's Studies 1-3 (per-view accuracy, upper bound, every strategy) on a dataset with GT"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("study", help=HELP, description=__doc__)
    parser.add_argument(
        "dataset", type=Path, help="a dataset folder or an archive of one (.zip, .tar, .tar.gz)"
    )
    parser.add_argument("--gt", required=True, type=Path, help="the scene's Replica habitat folder")
    parser.add_argument("--format", default=None, help="input layout (default: detected)")
    parser.add_argument(
        "--labels",
        default=None,
        help="label list: a file, a,b,c or @name (default: the model's label prompts)",
    )
    parser.add_argument(
        "--entropy-prompts", default=None, help="entropy prompt list, same forms (default: the model's)"
    )
    parser.add_argument(
        "--params",
        default=None,
        help='SceneParams as JSON, e.g. \'{"stride": 10}\'; segmenter defaults to "paper" here',
    )
    parser.add_argument(
        "--crop-scales",
        default=None,
        help="comma-separated crop scales, one study each (Study 1: 1.0,1.2,1.5,1.8,2.0); default: params",
    )
    parser.add_argument(
        "--view-budgets",
        default=None,
        help="comma-separated max_views, one study each ('all' keeps every view), e.g. all,16,8: the "
        "view budget's effect per strategy; default: params",
    )
    parser.add_argument(
        "--segments",
        default="region-growing",
        choices=SEGMENTATIONS,
        help="objects: the service's region-growing segments, or the ground-truth objects (the paper's "
        "studies)",
    )
    parser.add_argument("--json", dest="json_out", type=Path, default=None, help="write all results here")
    settings_module.add_arguments(
        parser, ["model", "device", "precision", "torch_threads", "max_upload_mb", "log_level"]
    )
    parser.set_defaults(func=run)


def _parse_params(text: str | None):
    from pydantic import ValidationError

    from ..common.errors import InvalidInput
    from ..common.schemas import SceneParams

    try:
        # The studies reproduce the paper: its segmentation unless --params names another.
        return SceneParams.model_validate({"segmenter": "paper", **(json.loads(text) if text else {})})
    except (json.JSONDecodeError, ValidationError, TypeError) as e:
        raise InvalidInput(f"--params: {e}") from e


def _crop_scales(text: str | None, default: float) -> list[float]:
    from ..common.errors import InvalidInput

    try:
        scales = [float(s) for s in text.split(",") if s.strip()] if text else [default]
    except ValueError as e:
        raise InvalidInput(f"--crop-scales: {e}") from e
    if not scales or any(not 0.1 < s <= 10.0 for s in scales):
        raise InvalidInput("--crop-scales: each scale must be in (0.1, 10]")
    return scales


def _view_budgets(text: str | None, default: int | None) -> list[int | None]:
    from ..common.errors import InvalidInput

    if not text:
        return [default]
    budgets: list[int | None] = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        if item == "all":
            budgets.append(None)
        elif item.isdigit() and int(item) >= 1:
            budgets.append(int(item))
        else:
            raise InvalidInput(f"--view-budgets: {item!r} is neither 'all' nor a count >= 1")
    if not budgets:
        raise InvalidInput("--view-budgets: name at least one budget")
    return budgets


def run_title(crop_scale: float, max_views: int | None, several_budgets: bool) -> str:
    """A column's heading: the crop scale, and the view budget when the study compares budgets."""
    title = f"crop {crop_scale:g}"
    return f"{title} views {max_views or 'all'}" if several_budgets else title


def format_table(runs: list[tuple[str, StudyScores]]) -> str:
    """Rows: views, objects, per-view accuracy, upper bound, strategies (percent); one column per
    run (crop scale, view budget), headed by its title."""
    from .study import STRATEGY_TITLES

    def pct(x: float) -> str:
        return "-" if math.isnan(x) else f"{100 * x:.1f}"

    rows = [
        ("objects with views", [str(len(s.objects)) for _, s in runs]),
        ("views", [str(s.n_views) for _, s in runs]),
        ("per-view accuracy (Study 1)", [pct(s.view_accuracy) for _, s in runs]),
        ("upper bound (any view)", [pct(s.upper_bound) for _, s in runs]),
        *((title, [pct(s.strategies[name]) for _, s in runs]) for name, title in STRATEGY_TITLES.items()),
    ]
    header = ("accuracy %", [title for title, _ in runs])
    width = max(len(name) for name, _ in [header, *rows])
    cols = [max(len(header[1][i]), *(len(r[1][i]) for r in rows)) for i in range(len(runs))]
    lines = [
        f"{name:<{width}}  " + "  ".join(f"{v:>{c}}" for v, c in zip(values, cols, strict=True))
        for name, values in [header, *rows]
    ]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except (OvsgError, FileNotFoundError) as e:
        print(f"ovsg study: {e}", file=sys.stderr)
        return 1


def _prompt_lists(args: argparse.Namespace, model: str) -> tuple[list[str], list[str]]:
    """Label and entropy prompt lists: the arguments' (built-in '@name' lists expanded) or the
    model's defaults."""
    from ..common.prompts import default_entropy_prompts, default_label_prompts, resolve_prompts
    from .cli import parse_labels

    labels = resolve_prompts(parse_labels(args.labels)) if args.labels else default_label_prompts(model)
    if args.entropy_prompts:
        return labels, resolve_prompts(parse_labels(args.entropy_prompts))
    return labels, default_entropy_prompts(model)


def _run(args: argparse.Namespace) -> int:
    import numpy as np

    from .. import runtime, wiring
    from ..common.prompts import prompt_text
    from ..core.archive import extract_archive
    from ..core.datasets import open_dataset
    from ..core.entropy import l2_normalise
    from .replica_gt import load_replica_gt
    from .study import PromptEmbeddings, classification_study, object_gt_classes
    from .views import build_objects, encode_views

    settings = settings_module.from_args(args)
    runtime.configure(runtime.Role.tool, settings)
    model = settings.model
    labels, entropy = _prompt_lists(args, model)
    params = _parse_params(args.params)
    scales = _crop_scales(args.crop_scales, params.crop_scale)
    budgets = _view_budgets(args.view_budgets, params.max_views)
    gt = load_replica_gt(args.gt)
    if not args.dataset.exists():
        raise FileNotFoundError(f"{args.dataset} does not exist")

    # The model first: a missing checkpoint should not wait for fusion and segmentation.
    with (
        wiring.encoder_service(settings) as encoder,
        tempfile.TemporaryDirectory(prefix="ovsg-study-") as tmp,
    ):

        def embed(texts: list[str]) -> np.ndarray:
            return l2_normalise(encoder.encode_texts([prompt_text(t) for t in texts]))

        prompts = PromptEmbeddings(labels, embed(labels), embed(entropy), encoder.info().logit_scale)
        root = args.dataset
        if root.is_file():
            limit = settings.max_unpacked_bytes
            root = extract_archive(root, Path(tmp) / "unpacked", limit)
        dataset = open_dataset(root, args.format)
        objects = build_objects(dataset, params, args.segments, gt)
        assigned = object_gt_classes(objects.cloud.points, objects.segment, gt)
        print(
            f"{args.dataset.name}: {dataset.format}, {objects.stats['n_frames']} frames, "
            f"{objects.stats['n_points']} points, {objects.stats['n_segments']} objects "
            f"({len(assigned.classes)} with a ground-truth class), segments: {args.segments}; "
            f"median distance to the ground-truth mesh {assigned.median_distance:.3f} m",
            flush=True,
        )
        if assigned.median_distance > MISALIGNED_M:
            print(
                f"ovsg study: warning: the fused cloud lies {assigned.median_distance:.2f} m from the "
                "ground-truth vertices (median); are the poses in the mesh's frame?",
                file=sys.stderr,
            )
        runs = []
        for scale in scales:
            for budget in budgets:
                run_params = params.model_copy(update={"max_views": budget})
                encoded = encode_views(objects, run_params, encoder, scale)
                scores = classification_study(encoded.views, encoded.features, assigned.classes, prompts)
                runs.append((scale, budget, scores))

    print(f"model {model}, {len(labels)} labels, {len(entropy)} entropy prompts")
    print(format_table([(run_title(c, b, len(budgets) > 1), scores) for c, b, scores in runs]))
    if args.json_out:
        distance = assigned.median_distance
        result = {
            "dataset": str(args.dataset),
            "format": dataset.format,
            "model": model,
            "segments": args.segments,
            "labels": labels,
            "entropy_prompts": entropy,
            "params": params.model_dump(),
            "stats": {
                **objects.stats,
                "n_objects_with_gt_class": len(assigned.classes),
                "median_gt_distance_m": None if math.isnan(distance) else distance,
            },
            "runs": [
                {"crop_scale": scale, "max_views": budget, **scores.to_dict()}
                for scale, budget, scores in runs
            ],
        }
        args.json_out.write_text(json.dumps(result, indent=1))
    return 0
