"""Each role starts from a fresh venv holding only its dependency set, the set its image installs
(deploy/Dockerfile targets): the query image, which also runs selection, has no torch, numba or
open3d.

The ingestion and encoder sets carry torch (a CUDA build of several GB from PyPI): their checks are
marked ``images`` and left out of ``make test``; ``make test-images`` runs them.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import TEST_REDIS_URL, free_port
from tests.procs import ServiceProcess
from tests.wheels import build_wheel

pytestmark = [pytest.mark.slow, pytest.mark.redis]

TORCH_PINS = ["torch==2.14.1", "torchvision==0.29.1"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_wheel(tmp_path_factory.mktemp("wheel"))


def fresh_venv(root: Path, requirements: list[str]) -> Path:
    """A new venv with ``requirements`` installed; returns its python."""
    subprocess.run([sys.executable, "-m", "venv", str(root)], check=True)
    python = root / "bin" / "python"
    install = subprocess.run(
        [str(python), "-m", "pip", "install", "-q", *requirements], capture_output=True, text=True
    )
    assert install.returncode == 0, install.stderr[-3000:]
    return python


def has_module(python: Path, name: str) -> bool:
    probe = subprocess.run([str(python), "-c", f"import {name}"], capture_output=True)
    return probe.returncode == 0


def role(python: Path, name: str, args: list[str], tmp: Path) -> ServiceProcess:
    env = {
        "OVSG_REDIS_URL": TEST_REDIS_URL,
        "OVSG_DATA_DIR": str(tmp / "data"),
        "OVSG_MODEL": "probe-color",
        "PYTHONPATH": "",  # nothing of this checkout: only what the venv holds
    }
    return ServiceProcess(name, args, tmp, env, python=str(python)).start()


@pytest.fixture(scope="module")
def query_venv(wheel: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Path]:
    yield fresh_venv(tmp_path_factory.mktemp("venv") / "query", [str(wheel)])


def test_query_and_selection_start_from_the_slim_set(query_venv: Path, tmp_path: Path) -> None:
    for heavy in ("torch", "numba", "open3d", "open_clip"):
        assert not has_module(query_venv, heavy), f"{heavy} is in the query image's set"
    http_port, grpc_port, sel_port = free_port(), free_port(), free_port()
    query = role(
        query_venv, "query", ["query", "--port", str(http_port), "--grpc-port", str(grpc_port)], tmp_path
    )
    selection = role(query_venv, "selection", ["selection", "--port", str(sel_port)], tmp_path)
    try:
        query.wait_http(f"http://127.0.0.1:{http_port}/healthz")
        query.wait_grpc(f"127.0.0.1:{grpc_port}")
        selection.wait_grpc(f"127.0.0.1:{sel_port}")
    finally:
        query.stop()
        selection.stop()


@pytest.mark.images
def test_ingestion_starts_from_its_set(wheel: Path, tmp_path: Path) -> None:
    python = fresh_venv(tmp_path / "venv", [f"{wheel}[ingestion]", TORCH_PINS[0]])
    assert not has_module(python, "open_clip")
    port = free_port()
    worker = role(python, "ingestion", ["ingestion", "--health-port", str(port)], tmp_path)
    try:
        worker.wait_http(f"http://127.0.0.1:{port}/healthz", timeout=300)
    finally:
        worker.stop()


@pytest.mark.images
def test_encoder_starts_from_its_set(wheel: Path, tmp_path: Path) -> None:
    python = fresh_venv(tmp_path / "venv", [f"{wheel}[encoder]", *TORCH_PINS])
    assert not has_module(python, "numba")
    port = free_port()
    encoder = role(
        python, "encoder", ["encoder", "--port", str(port), "--model", "random:ViT-B-32"], tmp_path
    )
    try:
        encoder.wait_grpc(f"127.0.0.1:{port}", timeout=300)
    finally:
        encoder.stop()
