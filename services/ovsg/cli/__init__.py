"""The ``ovsg`` command. One module per command group registers its subcommands; handlers import
their heavy dependencies lazily so that client commands (``ovsg ask``) start fast.

Service commands read every knob from ``ovsg.common.settings.Settings`` (env ``OVSG_*`` or the
flag of the same name) and build their process through ``ovsg.wiring``.
"""

from __future__ import annotations

import argparse
import sys

from .. import __version__


def build_parser() -> argparse.ArgumentParser:
    from ..evaluation import cli as evaluation
    from . import client, encoder, health, ingestion, query, segment, selection, serve, stream

    parser = argparse.ArgumentParser(
        prog="ovsg",
        description="Open-vocabulary 3D scene graphs as a service: upload RGB-D frames with poses, ask "
        "where things are.",
    )
    parser.add_argument("--version", action="version", version=f"ovsg {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (serve, client, stream, query, ingestion, encoder, selection, segment, evaluation, health):
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from ..common.errors import OvsgError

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
