"""docker-compose.yml and the k8s manifests run commands the CLI really has, with flags it parses."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from ovsg.cli import build_parser

REPO = Path(__file__).resolve().parents[2]


def _compose_commands() -> dict[str, list[str]]:
    compose = yaml.safe_load((REPO / "docker-compose.yml").read_text())
    return {name: svc["command"] for name, svc in compose["services"].items() if name != "redis"}


def _k8s_commands() -> dict[str, list[str]]:
    out = {}
    for doc in yaml.safe_load_all((REPO / "deploy" / "k8s" / "ovsg.yaml").read_text()):
        if doc and doc.get("kind") == "Deployment":
            for c in doc["spec"]["template"]["spec"]["containers"]:
                if c.get("image", "").startswith("ovsg"):
                    out[doc["metadata"]["name"]] = c["args"]
    return out


def test_compose_runs_every_service() -> None:
    assert set(_compose_commands()) == {"encoder", "selection", "ingestion", "query"}


@pytest.mark.parametrize("source", [_compose_commands, _k8s_commands])
def test_commands_parse_with_the_real_cli(source) -> None:
    parser = build_parser()
    for name, command in source().items():
        args = parser.parse_args(command)  # SystemExit on an unknown subcommand or flag
        assert args.command == name
