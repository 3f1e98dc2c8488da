"""``ovsg upload`` and ``ovsg ask``: the REST API from a shell, through the ``ovsg_client`` package.

The server is --server, else OVSG_SERVER, else http://127.0.0.1:8000; the API key is --api-key,
else OVSG_API_KEY (settings ``server`` and ``api_key``). Progress goes to stderr, results to stdout.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from typing import Any, TextIO

from ..common import settings as settings_module

BAR_WIDTH = 30
CLIENT_SETTINGS = ["server", "api_key"]


def register(subparsers: argparse._SubParsersAction) -> None:
    upload = subparsers.add_parser(
        "upload",
        help="upload a dataset folder or archive to an ovsg server",
        description="Upload a dataset folder (packed to .tar.gz on the fly) or a .zip/.tar/.tar.gz "
        "archive. Prints the new scene id on stdout.",
    )
    upload.add_argument("path", help="dataset folder or archive")
    _add_server_arguments(upload)
    upload.add_argument("--name", default=None, help="scene name (default: the folder or archive name)")
    upload.add_argument("--format", default=None, help="input layout (default: auto-detected)")
    upload.add_argument("--params", default=None, help="scene parameters as JSON, e.g. '{\"stride\": 5}'")
    upload.add_argument(
        "--wait", action="store_true", help="show progress until the scene is ready or failed"
    )
    upload.add_argument("--poll", type=float, default=0.5, help="seconds between status checks (--wait)")
    upload.set_defaults(func=run_upload)

    ask = subparsers.add_parser(
        "ask",
        help="ask a ready scene (or every scene: --all) where something is",
        description="Rank a ready scene's objects by similarity to a text and print them as a table: "
        '`ovsg ask SCENE "text"`, or across every ready scene: `ovsg ask --all "text"` (a scene column '
        "is added; --scene ID, repeated, ranks across those scenes only).",
    )
    ask.add_argument("words", nargs="+", metavar="[SCENE] TEXT", help="scene id and what to look for")
    ask.add_argument("--all", action="store_true", help="rank across scenes (then give only TEXT)")
    ask.add_argument(
        "--scene", action="append", dest="scenes", metavar="ID", help="with --all: only these scenes"
    )
    ask.add_argument("--top-k", type=int, default=5, help="how many objects to list (default 5)")
    _add_server_arguments(ask)
    ask.set_defaults(func=run_ask)


def _add_server_arguments(parser: argparse.ArgumentParser) -> None:
    settings_module.add_arguments(parser, CLIENT_SETTINGS)


def format_progress(scene: dict[str, Any], width: int = BAR_WIDTH) -> str:
    """One line: a bar of the scene's progress, the percentage and the status or stage."""
    fraction = 1.0 if scene["status"] == "ready" else min(max(float(scene.get("progress") or 0.0), 0.0), 1.0)
    filled = round(fraction * width)
    state = scene.get("stage") if scene["status"] == "running" and scene.get("stage") else scene["status"]
    return f"[{'#' * filled}{'.' * (width - filled)}] {fraction * 100:5.1f}% {state}"


class ProgressBar:
    """Redraws one line in place on a terminal, prints a line per change elsewhere (logs, CI)."""

    def __init__(self, stream: TextIO):
        self.stream = stream
        self.in_place = stream.isatty()

    def update(self, scene: dict[str, Any]) -> None:
        line = format_progress(scene)
        if self.in_place:
            self.stream.write(f"\r{line:<{BAR_WIDTH + 24}}")
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def finish(self) -> None:
        if self.in_place:
            self.stream.write("\n")
            self.stream.flush()


def format_results(results: Sequence[dict[str, Any]], with_scene: bool = False) -> str:
    """The ranked objects as a fixed-width table: rank, [scene,] id, label, score, n_points, centroid."""
    header = ("rank", *(("scene",) if with_scene else ()), "id", "label", "score", "n_points", "centroid")
    rows = [
        (
            str(rank),
            *((str(hit["scene_id"]),) if with_scene else ()),
            str(hit["id"]),
            str(hit["label"]),
            f"{hit['score']:.4f}",
            str(hit["n_points"]),
            "(" + ", ".join(f"{c:.2f}" for c in hit["centroid"]) + ")",
        )
        for rank, hit in enumerate(results, start=1)
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in [header, *rows]
    )


def run_upload(args: argparse.Namespace) -> int:
    from ovsg_client import OvsgClient, OvsgClientError

    settings = settings_module.from_args(args)
    try:
        params = json.loads(args.params) if args.params is not None else None
    except json.JSONDecodeError as e:
        print(f"error: --params is not valid JSON: {e}", file=sys.stderr)
        return 2
    try:
        with OvsgClient(settings.server, api_key=settings.api_key) as client:
            accepted = client.upload(args.path, name=args.name, format=args.format, params=params)
            print(accepted["id"], flush=True)
            if not args.wait:
                return 0
            bar = ProgressBar(sys.stderr)
            scene = client.wait(accepted["id"], on_progress=bar.update, poll=args.poll)
            bar.finish()
    except (OvsgClientError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    if scene["status"] == "failed":
        print(f"error: ingestion failed: {scene.get('error')}", file=sys.stderr)
        return 1
    return 0


def run_ask(args: argparse.Namespace) -> int:
    from ovsg_client import OvsgClient, OvsgClientError

    settings = settings_module.from_args(args)
    if len(args.words) != (1 if args.all else 2) or (args.scenes and not args.all):
        print('usage: ovsg ask SCENE "text"  or  ovsg ask --all [--scene ID ...] "text"', file=sys.stderr)
        return 2
    try:
        with OvsgClient(settings.server, api_key=settings.api_key) as client:
            if args.all:
                found = client.query_scenes(args.words[0], top_k=args.top_k, scenes=args.scenes)
            else:
                found = client.query(args.words[0], args.words[1], top_k=args.top_k)
    except OvsgClientError as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(format_results(found["results"], with_scene=args.all))
    return 0
