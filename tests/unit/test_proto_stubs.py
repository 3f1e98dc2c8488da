"""The checked-in gRPC stubs must be what `make proto` generates from proto/ today."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def test_generated_stubs_are_up_to_date(tmp_path: Path) -> None:
    protos = sorted(str(p.relative_to(REPO)) for p in (REPO / "proto" / "ovsg" / "v1").glob("*.proto"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            "-Iproto",
            f"--python_out={tmp_path}",
            f"--grpc_python_out={tmp_path}",
            f"--pyi_out={tmp_path}",
            *protos,
        ],
        cwd=REPO,
        check=True,
    )
    generated = sorted(p.name for p in (tmp_path / "ovsg" / "v1").iterdir())
    checked_in = REPO / "services" / "ovsg" / "v1"
    stale = [
        n
        for n in generated
        if not (checked_in / n).exists()
        or (checked_in / n).read_bytes() != (tmp_path / "ovsg" / "v1" / n).read_bytes()
    ]
    assert not stale, f"stale gRPC stubs {stale}: run `make proto` and commit the result"
