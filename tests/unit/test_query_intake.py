"""Upload intake pieces: archive sniffing, form-field parsing, and the streaming multipart reader
fed in tiny chunks (so every boundary, header and sniff window is split across reads)."""

from __future__ import annotations

import gzip
import io
import tarfile
import zipfile
from pathlib import Path

import anyio
import httpx
import pytest
from starlette.requests import Request

from ovsg.common.errors import InvalidInput, TooLarge
from ovsg.query.intake import looks_like_archive, receive_upload
from ovsg.query.uploads import default_name, parse_format, parse_params


def zip_bytes() -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("a.txt", "hello")
    return buf.getvalue()


def tar_bytes(mode: str = "w") -> bytes:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode=mode) as tar:
        info = tarfile.TarInfo("scene/a.txt")
        info.size = 5
        tar.addfile(info, io.BytesIO(b"hello"))
    return buf.getvalue()


def test_archives_are_recognised_by_their_magic() -> None:
    for data in (zip_bytes(), tar_bytes(), tar_bytes("w:gz"), gzip.compress(b"x")):
        assert looks_like_archive(data[:262])
    for data in (b"", b"hello world" * 40, b"\x89PNG\r\n\x1a\n" + bytes(300), b'{"frames": []}'):
        assert not looks_like_archive(data[:262])


def test_params_field() -> None:
    assert parse_params(None).stride == 1 and parse_params("  ").stride == 1
    params = parse_params('{"stride": 4, "label_prompts": ["chair", " "]}')
    assert params.stride == 4 and params.label_prompts == ["chair"]
    with pytest.raises(InvalidInput, match=r"params\.crop_scale"):
        parse_params('{"crop_scale": 0}')
    with pytest.raises(InvalidInput, match="not valid JSON"):
        parse_params("{")


def test_format_and_name_fields() -> None:
    assert parse_format(None) is None and parse_format(" Replica ") == "replica"
    with pytest.raises(InvalidInput):
        parse_format("../etc")
    assert [default_name(n) for n in ["k.tar.gz", "C:\\x\\k.ZIP", "a/b/k.tgz", "k.tar", "k"]] == ["k"] * 5


def multipart(files: dict, data: dict | None = None) -> tuple[dict[str, str], bytes]:
    request = httpx.Request("POST", "http://x/v1/scenes", files=files, data=data or {})
    return dict(request.headers), request.read()


def feed(headers: dict[str, str], body: bytes, path: Path, limit: int, chunk: int = 7):
    """receive_upload on a real Starlette Request whose body arrives ``chunk`` bytes at a time."""
    pieces = [body[i : i + chunk] for i in range(0, len(body), chunk)] or [b""]
    messages = [
        {"type": "http.request", "body": p, "more_body": i < len(pieces) - 1} for i, p in enumerate(pieces)
    ]

    async def receive() -> dict:
        return messages.pop(0)

    scope = {"type": "http", "method": "POST", "path": "/v1/scenes",
             "headers": [(k.lower().encode(), v.encode()) for k, v in headers.items()]}  # fmt: skip
    return anyio.run(receive_upload, Request(scope, receive), path, limit)


def test_streaming_reader_writes_the_file_and_keeps_the_fields(tmp_path: Path) -> None:
    archive = tar_bytes("w:gz") * 3  # several hundred bytes: the sniff window spans many chunks
    headers, body = multipart({"file": ("k.tar.gz", archive)}, {"name": "kitchen", "params": '{"stride": 2}'})
    path = tmp_path / "x.upload"
    form = feed(headers, body, path, limit=10_000)
    assert path.read_bytes() == archive
    assert (form.filename, form.size) == ("k.tar.gz", len(archive))
    assert form.fields == {"name": "kitchen", "params": '{"stride": 2}'}


@pytest.mark.parametrize(
    ("files", "data", "limit", "error", "message"),
    [
        ({"file": ("big.zip", zip_bytes() + bytes(500))}, {}, 400, TooLarge, "larger than the limit"),
        ({"file": ("t.txt", b"plain text " * 40)}, {}, 10_000, InvalidInput, "not a .zip"),
        ({"file": ("tiny", b"PK")}, {}, 10_000, InvalidInput, "not a .zip"),  # shorter than the window
        (
            {"file": ("z.zip", zip_bytes()), "extra": ("e.zip", zip_bytes())},
            {},
            10_000,
            InvalidInput,
            "'extra'",
        ),
        ({"file": ("z.zip", zip_bytes())}, {"name": "n" * 300}, 10_000, InvalidInput, "'name' is longer"),
    ],
)
def test_streaming_reader_refuses_and_leaves_nothing(tmp_path, files, data, limit, error, message) -> None:
    headers, body = multipart(files, data)
    path = tmp_path / "x.upload"
    with pytest.raises(error, match=message):
        feed(headers, body, path, limit)
    assert not path.exists()


def test_a_truncated_body_is_refused(tmp_path: Path) -> None:
    headers, body = multipart({"file": ("z.zip", zip_bytes())})
    path = tmp_path / "x.upload"
    with pytest.raises(InvalidInput, match="closing boundary"):
        feed(headers, body[:-20], path, limit=10_000)
    assert not path.exists()


def test_fields_after_the_file_are_read_too(tmp_path: Path) -> None:
    archive = zip_bytes()
    parts = [
        b'--B\r\nContent-Disposition: form-data; name="file"; filename="z.zip"\r\n\r\n' + archive + b"\r\n",
        b'--B\r\nContent-Disposition: form-data; name="name"\r\n\r\nlate\r\n',
        b"--B--\r\n",
    ]
    headers = {"content-type": "multipart/form-data; boundary=B"}
    form = feed(headers, b"".join(parts), tmp_path / "x.upload", limit=10_000, chunk=3)
    assert (form.filename, form.fields) == ("z.zip", {"name": "late"})
    assert (tmp_path / "x.upload").read_bytes() == archive
