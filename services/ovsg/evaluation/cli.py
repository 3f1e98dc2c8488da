"""``ovsg eval``: score a ready scene of a running server against its Replica ground truth;
``ovsg study`` (``study_cli``): the paper's classification studies on a dataset, in process."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from ..common import settings as settings_module
from . import study_cli

# The label list each protocol is scored with unless --labels says otherwise: the paper labels its
# objects with its evaluation list; ConceptGraphs and HOV-SG label with the dataset's classes.
DEFAULT_LABELS = {"paper": "@paper-eval", "conceptgraphs": "@replica", "hovsg": "@replica"}


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval",
        help="score a scene's labelled segmentation against Replica ground truth (mIOU, F-mIOU, mAcc)",
        description=__doc__,
    )
    parser.add_argument("scene_id")
    parser.add_argument("--gt", required=True, type=Path, help="the scene's Replica habitat folder")
    parser.add_argument("--protocol", default="paper", choices=list(DEFAULT_LABELS))
    parser.add_argument(
        "--labels",
        default=None,
        help="label list: a file (one label a line), a,b,c or @name (default: @paper-eval for paper, "
        "@replica otherwise)",
    )
    parser.add_argument("--json", dest="json_out", type=Path, default=None, help="write all scores here")
    settings_module.add_arguments(parser, ["server", "api_key"])
    parser.add_argument("--timeout", type=float, default=300.0, help="HTTP timeout in seconds")
    parser.set_defaults(func=run)
    study_cli.add_parser(subparsers)


def parse_labels(spec: str) -> list[str]:
    """A file with one label a line ('#' starts a comment), else a comma-separated list."""
    path = Path(spec)
    if not spec.startswith("@") and path.is_file():
        lines = (line.split("#", 1)[0].strip() for line in path.read_text().splitlines())
        return [line for line in lines if line]
    return [s.strip() for s in spec.split(",") if s.strip()]


def run(args: argparse.Namespace) -> int:
    import httpx

    from ..common.artifacts import decode_ply
    from ..common.errors import OvsgError
    from .protocols import evaluate
    from .replica_gt import load_replica_gt

    labels = parse_labels(args.labels or DEFAULT_LABELS[args.protocol])
    settings = settings_module.from_args(args)
    headers = {"X-API-Key": settings.api_key} if settings.api_key else {}
    try:
        gt = load_replica_gt(args.gt)
        with httpx.Client(base_url=settings.server, headers=headers, timeout=args.timeout) as http:
            cloud = http.get(f"/v1/scenes/{args.scene_id}/pointcloud.ply")
            cloud.raise_for_status()
            answer = http.post(f"/v1/scenes/{args.scene_id}/label", json={"labels": labels})
            answer.raise_for_status()
            objects = http.get(f"/v1/scenes/{args.scene_id}/objects")
            objects.raise_for_status()
            record = http.get(f"/v1/scenes/{args.scene_id}")
            record.raise_for_status()
    except httpx.HTTPStatusError as e:
        request, response = e.request, e.response
        print(
            f"ovsg eval: {request.method} {request.url}: {response.status_code} {response.text}",
            file=sys.stderr,
        )
        return 1
    except (httpx.HTTPError, OvsgError) as e:
        print(f"ovsg eval: {e}", file=sys.stderr)
        return 1
    segmenter = record.json().get("params", {}).get("segmenter")
    if args.protocol == "paper" and segmenter != "paper":
        print(
            f"ovsg eval: note: the scene was segmented by {segmenter!r}; the paper's numbers are "
            'reproduced with params {"segmenter": "paper"}',
            file=sys.stderr,
        )
    xyz, _rgb, segment = decode_ply(cloud.content)
    # An object that got no view has a zero feature: whatever label it scores 0 with is no prediction.
    seen = {int(o["id"]) for o in objects.json() if o.get("best_view") is not None}
    segment_labels = {int(oid): item["label"] for oid, item in answer.json().items() if int(oid) in seen}
    scores = evaluate(gt, xyz, segment, segment_labels, args.protocol)
    result = {
        "scene_id": args.scene_id,
        "protocol": args.protocol,
        "n_labels": len(labels),
        **scores.to_dict(),
    }
    print(
        f"{args.scene_id} [{args.protocol}] mIOU {scores.miou:.4f}  F-mIOU {scores.fmiou:.4f}  "
        f"mAcc {scores.macc:.4f}  ({len(scores.classes)} classes, {scores.n_points} points)"
    )
    if args.json_out:
        args.json_out.write_text(json.dumps(result, indent=1))
    return 0
