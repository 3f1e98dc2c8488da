"""The ``ovsg`` command. Each service registers its own subcommands; handlers import their
heavy dependencies lazily so that client commands (`ovsg ask`) start fast."""

from __future__ import annotations

import argparse
import sys

from . import __version__, client_cli, embedded, healthcheck, segment_cli
from .encoder import cli as encoder_cli
from .evaluation import cli as evaluation_cli
from .ingestion import cli as ingestion_cli
from .query import cli as query_cli
from .selection import cli as selection_cli


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ovsg",
        description="Open-vocabulary 3D scene graphs as a service: upload RGB-D frames with poses, ask "
        "where things are.",
    )
    parser.add_argument("--version", action="version", version=f"ovsg {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (
        embedded,
        client_cli,
        query_cli,
        ingestion_cli,
        encoder_cli,
        selection_cli,
        segment_cli,
        evaluation_cli,
        healthcheck,
    ):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .common.errors import OvsgError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except OvsgError as e:  # what the user must fix (a model without weights, bad input): no traceback
        print(f"ovsg {args.command}: error: {e.message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
