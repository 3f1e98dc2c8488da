"""The REST API from a shell, through the ``ovsg_client`` package: ``ovsg upload``, ``ask``,
``export``, ``scenes ls|show|rm`` and ``prompt-lists ls|show|add|rm``.

Every one takes the same ``--server`` (env OVSG_SERVER) and ``--api-key`` (env OVSG_API_KEY): the
settings ``server`` and ``api_key``. Progress and errors go to stderr, results to stdout; ``--json``
prints the server's answer as it came.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TextIO

from ..common import settings as settings_module

BAR_WIDTH = 30
CLIENT_SETTINGS = ["server", "api_key"]


RELATIONS = {"on": "on", "under": "under", "inside": "inside", "next-to": "next_to", "near": "near"}
EXPORT_SUFFIXES = {"json": "graph.json", "npz": "npz", "rrd": "rrd"}


class _DefaultsShown(argparse.ArgumentDefaultsHelpFormatter):
    """Shows a flag's default in --help unless there is none to show (None, False)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        if action.default in (None, False):
            return action.help
        return super()._get_help_string(action)


def register(subparsers: argparse._SubParsersAction) -> None:
    fmt = _DefaultsShown
    upload = subparsers.add_parser(
        "upload",
        help="upload a dataset folder or archive to an ovsg server",
        description="Upload a dataset folder (packed to .tar.gz on the fly) or a .zip/.tar/.tar.gz "
        "archive. Prints the new scene id on stdout.",
        formatter_class=fmt,
    )
    upload.add_argument("path", help="dataset folder or archive")
    upload.add_argument("--name", default=None, help="scene name (default: the folder or archive name)")
    upload.add_argument("--format", default=None, help="input layout (default: auto-detected)")
    upload.add_argument("--params", default=None, help="scene parameters as JSON, e.g. '{\"stride\": 5}'")
    upload.add_argument(
        "--wait", action="store_true", help="show progress until the scene is ready or failed"
    )
    _add_server_arguments(upload)
    upload.set_defaults(func=run_upload)

    ask = subparsers.add_parser(
        "ask",
        help="ask a ready scene (or every scene: --all) where something is",
        description="Rank a ready scene's objects by similarity to a text (or a picture) and print them "
        'as a table: `ovsg ask SCENE "text"`, or across every ready scene: `ovsg ask --all "text"` (a '
        "scene column is added; --scene ID, repeated, ranks across those scenes only). Relations: "
        '`ovsg ask SCENE "cup --on table"` or `ovsg ask SCENE cup --on table`.',
        formatter_class=fmt,
    )
    ask.add_argument("words", nargs="+", metavar="[SCENE] TEXT", help="scene id and what to look for")
    ask.add_argument("--all", action="store_true", help="rank across scenes (then give only TEXT)")
    ask.add_argument(
        "--scene", action="append", dest="scenes", metavar="ID", help="with --all: only these scenes"
    )
    relation = ask.add_mutually_exclusive_group()
    for flag, name in RELATIONS.items():
        relation.add_argument(
            f"--{flag}",
            dest=f"relation_{name}",
            metavar="TEXT",
            help=f"only objects {flag.replace('-', ' ')} TEXT",
        )
    ask.add_argument("--image", type=Path, default=None, help="a picture to look for instead of text")
    ask.add_argument("--top-k", type=int, default=5, help="how many objects to list")
    ask.add_argument("--json", action="store_true", help="print the server's JSON answer")
    _add_server_arguments(ask)
    ask.set_defaults(func=run_ask)

    export = subparsers.add_parser(
        "export",
        help="download a scene graph as graph.json, .npz or a rerun recording",
        description="Write a ready scene's objects, relations, parameters and model to a file "
        "(formats: docs/exports.md).",
        formatter_class=fmt,
    )
    export.add_argument("scene", help="scene id")
    export.add_argument("--format", choices=list(EXPORT_SUFFIXES), default="json", help="file format")
    export.add_argument("--features", action="store_true", help="json: include the features (float16)")
    export.add_argument(
        "--out", default=None, help="file to write, - for stdout (default: ID.graph.json, ID.npz, ID.rrd)"
    )
    _add_server_arguments(export)
    export.set_defaults(func=run_export)

    scenes = subparsers.add_parser("scenes", help="list, show and remove scenes", formatter_class=fmt)
    scene_commands = scenes.add_subparsers(dest="scenes_command", required=True, metavar="ACTION")
    ls = scene_commands.add_parser("ls", help="list the scenes, oldest first", formatter_class=fmt)
    ls.add_argument("--json", action="store_true", help="print the server's JSON answer")
    _add_server_arguments(ls)
    ls.set_defaults(func=run_scenes_ls)
    show = scene_commands.add_parser("show", help="one scene's record", formatter_class=fmt)
    show.add_argument("scene", help="scene id")
    _add_server_arguments(show)
    show.set_defaults(func=run_scenes_show)
    rm = scene_commands.add_parser("rm", help="remove scenes and everything of them", formatter_class=fmt)
    rm.add_argument("scenes", nargs="+", metavar="scene", help="scene ids")
    _add_server_arguments(rm)
    rm.set_defaults(func=run_scenes_rm)

    lists = subparsers.add_parser(
        "prompt-lists", help="named label lists (@name in scene params)", formatter_class=fmt
    )
    list_commands = lists.add_subparsers(dest="lists_command", required=True, metavar="ACTION")
    lls = list_commands.add_parser(
        "ls", help="names of the built-in and registered lists", formatter_class=fmt
    )
    lls.add_argument("--json", action="store_true", help="print the server's JSON answer")
    _add_server_arguments(lls)
    lls.set_defaults(func=run_lists_ls)
    lshow = list_commands.add_parser("show", help="the labels of a list", formatter_class=fmt)
    lshow.add_argument("name", help="list name, without the @")
    _add_server_arguments(lshow)
    lshow.set_defaults(func=run_lists_show)
    add = list_commands.add_parser(
        "add",
        help="register a list",
        description="Register a named list of labels; @other entries are expanded now.",
        formatter_class=fmt,
    )
    add.add_argument("name", help="list name, without the @")
    add.add_argument("labels", nargs="*", help="labels (or --file)")
    add.add_argument("--file", type=Path, default=None, help="a text file with one label per line")
    _add_server_arguments(add)
    add.set_defaults(func=run_lists_add)
    lrm = list_commands.add_parser("rm", help="remove a registered list", formatter_class=fmt)
    lrm.add_argument("name", help="list name, without the @")
    _add_server_arguments(lrm)
    lrm.set_defaults(func=run_lists_rm)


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


def format_related(results: Sequence[dict[str, Any]]) -> str:
    """Results of a relational query: the table plus the relation and its anchor."""
    table = format_results(results).splitlines()
    anchors = ["relation"] + [
        f"{hit['relation'].replace('_', ' ')} {hit['anchor']['label'] or 'object'} #{hit['anchor']['id']}"
        for hit in results
    ]
    width = max(len(line) for line in table)
    return "\n".join(f"{line.ljust(width)}  {anchor}" for line, anchor in zip(table, anchors, strict=True))


def format_scenes(scenes: Sequence[dict[str, Any]]) -> str:
    header = ("id", "name", "status", "progress", "objects", "created")
    rows = [
        (
            s["id"],
            s["name"],
            s["status"] if s["status"] != "running" else f"running: {s['stage']}",
            f"{100 * (1.0 if s['status'] == 'ready' else s['progress']):.0f}%",
            str(s["stats"].get("n_objects", "")),
            time.strftime("%Y-%m-%d %H:%M", time.localtime(s["created_at"])),
        )
        for s in scenes
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) for cell, w in zip(row, widths, strict=True)).rstrip()
        for row in [header, *rows]
    )


def _client_call(args: argparse.Namespace, call: Callable[[Any], int]) -> int:
    """Run ``call(client)``; a failed request prints ``error: <status> <code>: <message>`` and exits 1."""
    from ovsg_client import OvsgClient, OvsgClientError

    settings = settings_module.from_args(args)
    try:
        with OvsgClient(settings.server, api_key=settings.api_key) as client:
            return call(client)
    except (OvsgClientError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1


def run_upload(args: argparse.Namespace) -> int:
    try:
        params = json.loads(args.params) if args.params is not None else None
    except json.JSONDecodeError as e:
        print(f"error: --params is not valid JSON: {e}", file=sys.stderr)
        return 2

    def upload(client: Any) -> int:
        accepted = client.upload(args.path, name=args.name, format=args.format, params=params)
        print(accepted["id"], flush=True)
        if not args.wait:
            return 0
        bar = ProgressBar(sys.stderr)
        scene = None
        for scene in client.watch(accepted["id"]):  # Server-Sent Events: a line per change
            bar.update(scene)
        bar.finish()
        if scene is not None and scene["status"] == "failed":
            print(f"error: ingestion failed: {scene.get('error')}", file=sys.stderr)
            return 1
        return 0

    return _client_call(args, upload)


USAGE_ASK = 'usage: ovsg ask SCENE "text"  or  ovsg ask --all [--scene ID ...] "text"'


class QueryUsageError(ValueError):
    """A command line that cannot be a query; ``ovsg ask`` prints it and exits 2."""


def parse_query(args: argparse.Namespace) -> tuple[str | None, str | None, str | None, str | None]:
    """(scene, text, relation, anchor) from the arguments (scene None with --all); a relation flag
    inside the text ("cup --on table") counts like one outside it. QueryUsageError for a query that
    cannot be sent."""
    if args.all:
        scene, words = None, args.words
        if args.image is not None:
            raise QueryUsageError("error: --image asks one scene, not --all")
    else:
        scene, words = args.words[0], args.words[1:]
        if args.scenes:
            raise QueryUsageError(f"error: --scene goes with --all\n{USAGE_ASK}")
    if len(words) > 1:
        raise QueryUsageError(f"error: quote the text\n{USAGE_ASK}")
    text = words[0] if words else None
    relation = anchor = None
    for name in RELATIONS.values():
        if getattr(args, f"relation_{name}") is not None:
            relation, anchor = name, getattr(args, f"relation_{name}")
    tokens = shlex.split(text) if text else []
    flags = [i for i, w in enumerate(tokens) if w.startswith("--") and w[2:] in RELATIONS]
    if flags:
        i = flags[0]
        if relation is not None or len(flags) > 1 or i + 1 >= len(tokens):
            raise QueryUsageError('error: give one relation, e.g. "cup --on table"')
        relation, anchor = RELATIONS[tokens[i][2:]], " ".join(tokens[i + 1 :])
        text = " ".join(tokens[:i])
    if relation is not None and args.all:
        raise QueryUsageError("error: relations need one scene's graph, not --all")
    if args.image is not None and (text or relation):
        raise QueryUsageError("error: --image replaces the text; give one or the other")
    if args.image is None and not (text and text.strip()):
        raise QueryUsageError(f"error: say what to look for (TEXT or --image PATH)\n{USAGE_ASK}")
    return scene, text, relation, anchor


def run_ask(args: argparse.Namespace) -> int:
    try:
        scene, text, relation, anchor = parse_query(args)
    except QueryUsageError as e:
        print(e, file=sys.stderr)
        return 2

    def ask(client: Any) -> int:
        if args.all:
            answer = client.query_scenes(text, top_k=args.top_k, scenes=args.scenes)
        elif args.image is not None:
            answer = client.query_image(scene, args.image, top_k=args.top_k)
        else:
            answer = client.query(scene, text, top_k=args.top_k, relation=relation, anchor=anchor)
        if args.json:
            print(json.dumps(answer, indent=2))
        elif relation is not None:
            print(format_related(answer["results"]))
        else:
            print(format_results(answer["results"], with_scene=args.all))
        return 0

    return _client_call(args, ask)


def run_export(args: argparse.Namespace) -> int:
    def export(client: Any) -> int:
        data = client.export(args.scene, format=args.format, features=args.features)
        if args.out == "-":
            sys.stdout.buffer.write(data)
            return 0
        out = Path(args.out or f"{args.scene}.{EXPORT_SUFFIXES[args.format]}")
        out.write_bytes(data)
        print(out)
        return 0

    return _client_call(args, export)


def run_scenes_ls(args: argparse.Namespace) -> int:
    def ls(client: Any) -> int:
        scenes = client.list_scenes()
        print(json.dumps(scenes, indent=2) if args.json else format_scenes(scenes))
        return 0

    return _client_call(args, ls)


def run_scenes_show(args: argparse.Namespace) -> int:
    return _client_call(args, lambda client: print(json.dumps(client.get_scene(args.scene), indent=2)) or 0)


def run_scenes_rm(args: argparse.Namespace) -> int:
    def rm(client: Any) -> int:
        for scene_id in args.scenes:
            client.delete_scene(scene_id)
            print(f"removed {scene_id}")
        return 0

    return _client_call(args, rm)


def run_lists_ls(args: argparse.Namespace) -> int:
    def ls(client: Any) -> int:
        names = client.prompt_lists()
        if args.json:
            print(json.dumps(names, indent=2))
        else:
            print(
                "\n".join(
                    [f"@{n}  (built-in)" for n in names["builtin"]] + [f"@{n}" for n in names["registered"]]
                )
            )
        return 0

    return _client_call(args, ls)


def run_lists_show(args: argparse.Namespace) -> int:
    return _client_call(args, lambda client: print("\n".join(client.prompt_list(args.name)["labels"])) or 0)


def run_lists_add(args: argparse.Namespace) -> int:
    labels = list(args.labels)
    if args.file is not None:
        try:
            labels += [line.strip() for line in args.file.read_text().splitlines() if line.strip()]
        except OSError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if not labels:
        print("error: give labels or --file", file=sys.stderr)
        return 2

    def add(client: Any) -> int:
        created = client.create_prompt_list(args.name, labels)
        print(f"@{created['name']}: {len(created['labels'])} labels")
        return 0

    return _client_call(args, add)


def run_lists_rm(args: argparse.Namespace) -> int:
    def rm(client: Any) -> int:
        client.delete_prompt_list(args.name)
        print(f"removed @{args.name}")
        return 0

    return _client_call(args, rm)
