"""Decompression bombs against a real `ovsg serve` process: each is refused with a clear error, the
server keeps running, and its peak memory while refusing them stays < 300 MB above idle (VmHWM,
the kernel's own peak, reset once the server is warm; no sampling)."""

from __future__ import annotations

import gzip
import tarfile
import zipfile
from pathlib import Path

import pytest

from ovsg_client import OvsgClient
from tests.bombs import png_bomb
from tests.conftest import free_port
from tests.procs import ServiceProcess
from tests.synthetic.scene import make_room_scene
from tests.synthetic.writers import write_7scenes

from .scene_checks import E2E_PARAMS

pytestmark = pytest.mark.slow

MAX_UPLOAD_MB = 4  # unpack limit 4 x 4 = 16 MiB
TAIL = 1 << 30  # 1 GiB of zeros behind a valid scene, in ~1 MB of gzip
MAX_GROWTH_MB = 300


def status_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise KeyError(field)


def tail_bomb(scene_dir: Path, path: Path) -> Path:
    """The scene as a tar, then TAIL zero bytes, all in one gzip stream."""
    raw = path.with_suffix(".raw.tar")
    with tarfile.open(raw, "w") as tar:
        tar.add(scene_dir, "room")
    with gzip.open(path, "wb", compresslevel=6) as out:
        out.write(raw.read_bytes())
        zeros = bytes(1 << 20)
        for _ in range(TAIL >> 20):
            out.write(zeros)
    return path


def frame_bomb(scene_dir: Path, path: Path) -> Path:
    """The scene as a zip whose first colour frame is 13000x13000 (0.5 MB, 0.5 GB decoded)."""
    png_bomb(scene_dir / "frame-000000.color.png", 13000, 13000)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as archive:
        for file in sorted(scene_dir.iterdir()):
            archive.write(file, f"room/{file.name}")
    return path


def test_rejected_bombs_keep_memory_flat(tmp_path: Path) -> None:
    port = free_port()
    args = ["serve", "--port", str(port), "--data", str(tmp_path / "data"), "--model", "probe-color"]
    proc = ServiceProcess("serve", [*args, "--max-upload-mb", str(MAX_UPLOAD_MB)], tmp_path).start()
    try:
        proc.wait_http(f"http://127.0.0.1:{port}/healthz")
        client = OvsgClient(f"http://127.0.0.1:{port}", timeout=120)
        scene_dir = write_7scenes(
            make_room_scene(n_frames=12, width=160, height=120, seed=0), tmp_path / "room"
        )
        # Warm: one real scene through every stage (imports, numba kernels, caches), so that idle
        # is the server's steady state.
        good = tmp_path / "good.zip"
        with zipfile.ZipFile(good, "w") as archive:
            for file in sorted(scene_dir.iterdir()):
                archive.write(file, f"room/{file.name}")
        warm = client.wait(client.upload(good, params=E2E_PARAMS)["id"], timeout=300)
        assert warm["status"] == "ready", warm
        pid = proc.proc.pid  # type: ignore[union-attr]
        idle_kb = status_kb(pid, "VmRSS")
        Path(f"/proc/{pid}/clear_refs").write_text("5")  # VmHWM := VmRSS from here on

        bombs = [
            (tail_bomb(scene_dir, tmp_path / "tail.tar.gz"), "unpacks to more than 16.0 MiB"),
            (frame_bomb(scene_dir, tmp_path / "frame.zip"), "is 13000x13000: more than 40 M pixels"),
        ]
        for archive, message in bombs:
            assert archive.stat().st_size < MAX_UPLOAD_MB << 20
            record = client.wait(client.upload(archive, params=E2E_PARAMS)["id"], timeout=300)
            assert record["status"] == "failed" and message in record["error"], record
        peak_kb = status_kb(pid, "VmHWM")
        growth_mb = (peak_kb - idle_kb) / 1024
        print(f"idle RSS {idle_kb / 1024:.0f} MB, peak while refusing bombs {peak_kb / 1024:.0f} MB")
        assert growth_mb < MAX_GROWTH_MB, f"peak RSS {growth_mb:.0f} MB above idle"
        assert client.health() and proc.proc.poll() is None  # type: ignore[union-attr]
    finally:
        proc.stop()
