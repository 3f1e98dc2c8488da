"""ovsg_client without a server: what gets uploaded, and how error bodies become exceptions."""

from __future__ import annotations

import sys
import tarfile
from pathlib import Path

import httpx
import pytest

from ovsg_client import OvsgClientError
from ovsg_client.packing import upload_file


def test_a_folder_is_packed_to_a_temporary_tar_gz(tmp_path: Path) -> None:
    folder = tmp_path / "office0"
    (folder / "results").mkdir(parents=True)
    (folder / "traj.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n")
    (folder / "results" / "frame000000.jpg").write_bytes(b"\xff\xd8jpeg")
    with upload_file(folder) as path:
        assert path.name == "office0.tar.gz" and path.read_bytes()[:2] == b"\x1f\x8b"
        with tarfile.open(path) as tar:
            names = sorted(tar.getnames())
            assert tar.extractfile("office0/results/frame000000.jpg").read() == b"\xff\xd8jpeg"
    assert names == ["office0", "office0/results", "office0/results/frame000000.jpg", "office0/traj.txt"]
    assert not path.exists()  # removed after the upload


def test_an_archive_is_sent_as_it_is(tmp_path: Path) -> None:
    archive = tmp_path / "scene.zip"
    archive.write_bytes(b"PK\x05\x06" + bytes(18))
    with upload_file(archive) as path:
        assert path == archive
    assert archive.exists()
    with pytest.raises(FileNotFoundError), upload_file(tmp_path / "nope"):
        pass


def test_errors_carry_the_servers_code_and_message() -> None:
    err = OvsgClientError.from_response(
        httpx.Response(409, json={"error": {"code": "conflict", "message": "scene 'x' is queued, not ready"}})
    )
    assert (err.status, err.code, err.message) == (409, "conflict", "scene 'x' is queued, not ready")
    assert str(err) == "409 conflict: scene 'x' is queued, not ready"
    proxy = OvsgClientError.from_response(httpx.Response(502, text="<html>Bad Gateway</html>"))
    assert (proxy.status, proxy.code, proxy.message) == (502, "http_502", "<html>Bad Gateway</html>")


def test_the_client_does_not_pull_in_torch_or_ovsg() -> None:
    import subprocess

    code = "import sys, ovsg_client; print(sorted(m for m in ('torch', 'numpy', 'ovsg') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
