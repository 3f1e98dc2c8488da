"""The ``ovsg`` wheel alone is a working CLI: it carries the client package and the entry point, and
``ovsg upload`` run from it (nothing else of this checkout on the path) talks to a real server and
reports a dead one in one line, without a traceback."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from ovsg.common.settings import Settings
from ovsg.wiring import build_embedded
from tests.conftest import free_port
from tests.servers import http_server
from tests.synthetic.scene import make_room_scene
from tests.synthetic.writers import write_7scenes
from tests.wheels import build_wheel

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build_wheel(tmp_path_factory.mktemp("wheel"))


def run_from_wheel(wheel: Path, cwd: Path, *argv: str) -> subprocess.CompletedProcess[str]:
    """``python -m ovsg ...`` with the wheel first on the path: its ``ovsg`` and ``ovsg_client``
    shadow this checkout's (the interpreter's site-packages still provide the dependencies)."""
    env = {**os.environ, "PYTHONPATH": str(wheel), "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "ovsg", *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=120
    )


def test_the_wheel_carries_the_client_and_the_command(wheel: Path) -> None:
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        entry_points = next(z.read(n).decode() for n in names if n.endswith("entry_points.txt"))
        metadata = next(z.read(n).decode() for n in names if n.endswith("METADATA"))
    assert {"ovsg_client/client.py", "ovsg/cli/client.py", "ovsg/wiring.py"} <= names
    assert "ovsg = ovsg.cli:main" in entry_points
    assert "Requires-Dist: httpx" in metadata


def test_upload_from_the_wheel_to_a_server_and_to_a_dead_address(wheel: Path, tmp_path: Path) -> None:
    folder = write_7scenes(make_room_scene(n_frames=3, width=80, height=60, seed=2), tmp_path / "scene")
    dead = run_from_wheel(
        wheel, tmp_path, "upload", str(folder), "--server", f"http://127.0.0.1:{free_port()}"
    )
    assert dead.returncode == 1, dead
    assert "Traceback" not in dead.stderr and len(dead.stderr.strip().splitlines()) == 1, dead.stderr
    assert dead.stderr.startswith("error: ") and "127.0.0.1" in dead.stderr

    system = build_embedded(Settings(data_dir=tmp_path / "data", model="probe-color"))
    try:
        with http_server(system.app) as url:
            done = run_from_wheel(wheel, tmp_path, "upload", str(folder), "--server", url)
            assert done.returncode == 0, done.stderr
            scene_id = done.stdout.strip()
            assert system.store is not None and system.store.get_scene(scene_id) is not None
    finally:
        system.close()
