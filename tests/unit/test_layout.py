"""The import rule of the source tree (README, "Repository"): ``common`` imports nothing of ovsg
above it, ``core`` only ``common``, a service only ``core`` and ``common``; only the composition
roots (the CLI, ``ovsg serve``, the wiring, evaluation) put services together."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "services" / "ovsg"
SERVICES = {"query", "ingestion", "encoder", "selection"}
# What each layer may import from ovsg (besides itself and the generated stubs, ovsg.v1).
ALLOWED = {"common": {"common"}, "core": {"common", "core"}}
ALLOWED.update({service: {"common", "core", service} for service in SERVICES})


def _ovsg_imports(path: Path) -> set[str]:
    """The top-level ovsg subpackages a module imports (absolute or relative)."""
    module = path.relative_to(PACKAGE.parent).with_suffix("").parts
    package = module[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                target = [*base, *(node.module.split(".") if node.module else [])]
                names = [[*target, alias.name] for alias in node.names] if not node.module else [target]
            else:
                names = [node.module.split(".")] if node.module else []
        elif isinstance(node, ast.Import):
            names = [alias.name.split(".") for alias in node.names]
        else:
            continue
        for parts in names:
            if parts[0] == "ovsg" and len(parts) > 1:
                found.add(parts[1])
    return found - {"v1", "__version__"}


def _layer_modules() -> list[tuple[str, Path]]:
    return [(layer, path) for layer in ALLOWED for path in sorted((PACKAGE / layer).rglob("*.py"))]


@pytest.mark.parametrize(("layer", "path"), _layer_modules(), ids=lambda v: getattr(v, "name", v))
def test_each_layer_imports_only_what_it_may(layer: str, path: Path) -> None:
    allowed = ALLOWED[layer] | ({"cli"} if path.name == "__main__.py" else set())  # python -m ovsg.X
    forbidden = _ovsg_imports(path) - allowed
    assert not forbidden, f"{path.relative_to(PACKAGE)} ({layer}) imports ovsg.{sorted(forbidden)}"


def test_the_rule_sees_relative_and_absolute_imports(tmp_path: Path) -> None:
    probe = PACKAGE / "core" / "_layout_probe.py"
    probe.write_text("from ..query import app\nimport ovsg.selection.service\nfrom . import fusion\n")
    try:
        assert _ovsg_imports(probe) == {"query", "selection", "core"}
    finally:
        probe.unlink()
