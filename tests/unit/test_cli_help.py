"""Every command's --help renders (a '%' in a setting's description once broke `ovsg serve --help`)."""

from __future__ import annotations

import argparse

import pytest

from ovsg.cli import build_parser


def _commands() -> dict[str, argparse.ArgumentParser]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.mark.parametrize("name", sorted(_commands()))
def test_help_renders(name: str) -> None:
    assert _commands()[name].format_help().startswith("usage: ovsg")
