"""The ``ovsg`` wheel of this checkout, built once per test module that needs it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO


def build_wheel(out: Path) -> Path:
    """``pip wheel`` of the repository (no dependencies, this venv's setuptools) into ``out``."""
    command = [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation"]
    subprocess.run([*command, "-w", str(out), str(REPO)], check=True, capture_output=True)
    (path,) = out.glob("ovsg-*.whl")
    return path
