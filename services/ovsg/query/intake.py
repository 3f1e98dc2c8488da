"""Upload intake: stream a multipart body's ``file`` part straight to the uploads directory.

Starlette's form parser spools the whole body to a temporary file before the endpoint runs, so
neither the size limit nor the destination could apply while the bytes arrive. This module
drives python-multipart's streaming parser itself: the file goes to its final path in chunks,
its bytes are counted against the limit as they come, and the archive type is sniffed from the
first bytes, so a too-large or non-archive upload is refused early and leaves nothing behind.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import anyio.to_thread
from python_multipart.exceptions import FormParserError
from python_multipart.multipart import MultipartParser, parse_options_header
from starlette.requests import Request

from ..common.errors import InvalidInput, TooLarge

if TYPE_CHECKING:  # a typing-only name in python-multipart
    from python_multipart.multipart import MultipartCallbacks

FILE_FIELD = "file"
TEXT_FIELD_LIMITS = {"name": 256, "format": 64, "params": 64 * 1024}  # bytes
# Room for the text fields, part headers and boundaries when checking Content-Length up front.
_FORM_OVERHEAD = 1024 * 1024
_SNIFF_BYTES = 262  # the tar magic ends at offset 262
_MAX_HEADER_BYTES = 16 * 1024


def looks_like_archive(head: bytes) -> bool:
    """zip (local file header or empty archive), gzip (.tar.gz) or POSIX/GNU tar ('ustar')."""
    return head.startswith((b"PK\x03\x04", b"PK\x05\x06", b"\x1f\x8b")) or head[257:262] == b"ustar"


@dataclass
class UploadForm:
    filename: str  # as the client named it; may be empty
    size: int  # bytes of the file part written to disk
    fields: dict[str, str]  # the text fields that were sent (name, format, params)


@dataclass
class _Part:
    name: str = ""
    is_file: bool = False
    data: bytearray = field(default_factory=bytearray)


class _FormCollector:
    """python-multipart callbacks: file bytes queued for writing, text fields kept in memory."""

    def __init__(self, max_file_bytes: int):
        self.max_file_bytes = max_file_bytes
        self.filename: str | None = None  # None until the file part starts
        self.file_bytes = 0
        self.head = b""
        self.sniffed = False
        self.fields: dict[str, str] = {}
        self.pending: list[bytes] = []
        self.complete = False  # the closing boundary was seen
        self._part = _Part()
        self._header_name = b""
        self._header_value = b""
        self._disposition = b""

    def callbacks(self) -> MultipartCallbacks:
        return {
            "on_part_begin": self._on_part_begin,
            "on_header_field": self._on_header_field,
            "on_header_value": self._on_header_value,
            "on_header_end": self._on_header_end,
            "on_headers_finished": self._on_headers_finished,
            "on_part_data": self._on_part_data,
            "on_part_end": self._on_part_end,
            "on_end": self._on_end,
        }

    def take_pending(self) -> list[bytes]:
        chunks, self.pending = self.pending, []
        return chunks

    def _on_header_field(self, data: bytes, start: int, end: int) -> None:
        self._header_name += data[start:end]
        self._check_header_size()

    def _on_header_value(self, data: bytes, start: int, end: int) -> None:
        self._header_value += data[start:end]
        self._check_header_size()

    def _check_header_size(self) -> None:
        if len(self._header_name) + len(self._header_value) > _MAX_HEADER_BYTES:
            raise InvalidInput("a multipart part header is too long")

    def _on_part_begin(self) -> None:
        self._part = _Part()
        self._disposition = b""

    def _on_header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        self._header_name = self._header_value = b""

    def _on_headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        name = options.get(b"name", b"").decode("utf-8", "replace")
        seen = self.filename is not None if name == FILE_FIELD else name in self.fields
        if seen:
            raise InvalidInput(f"form field {name!r} sent more than once")
        if name == FILE_FIELD:
            self._part = _Part(name, is_file=True)
            self.filename = options.get(b"filename", b"").decode("utf-8", "replace")
        elif name in TEXT_FIELD_LIMITS:
            self._part = _Part(name)
        else:
            expected = ", ".join([FILE_FIELD, *TEXT_FIELD_LIMITS])
            raise InvalidInput(f"unknown form field {name!r}; expected {expected}")

    def _on_part_data(self, data: bytes, start: int, end: int) -> None:
        chunk = bytes(data[start:end])
        if not self._part.is_file:
            self._part.data += chunk
            if len(self._part.data) > TEXT_FIELD_LIMITS[self._part.name]:
                raise InvalidInput(f"form field {self._part.name!r} is longer than its limit")
            return
        self.file_bytes += len(chunk)
        if self.file_bytes > self.max_file_bytes:
            raise TooLarge(f"upload is larger than the limit of {self.max_file_bytes // 2**20} MiB")
        if not self.sniffed:
            self.head += chunk[: _SNIFF_BYTES - len(self.head)]
            if len(self.head) >= _SNIFF_BYTES:
                self._sniff()
        self.pending.append(chunk)

    def _on_part_end(self) -> None:
        if not self._part.is_file:
            try:
                self.fields[self._part.name] = self._part.data.decode("utf-8")
            except UnicodeDecodeError as e:
                raise InvalidInput(f"form field {self._part.name!r} is not UTF-8") from e
        elif self.file_bytes == 0:
            raise InvalidInput("the uploaded file is empty")
        elif not self.sniffed:
            self._sniff()

    def _on_end(self) -> None:
        self.complete = True

    def _sniff(self) -> None:
        self.sniffed = True
        if not looks_like_archive(self.head):
            raise InvalidInput("the uploaded file is not a .zip, .tar or .tar.gz archive")


async def receive_upload(request: Request, path: Path, max_file_bytes: int) -> UploadForm:
    """Write the body's ``file`` part to ``path``; on any error the partial file is removed."""
    content_type, options = parse_options_header(request.headers.get("content-type"))
    if content_type != b"multipart/form-data" or b"boundary" not in options:
        raise InvalidInput(f"expected a multipart/form-data body with a {FILE_FIELD!r} field")
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > max_file_bytes + _FORM_OVERHEAD:
        raise TooLarge(f"upload is larger than the limit of {max_file_bytes // 2**20} MiB")
    form = _FormCollector(max_file_bytes)
    parser = MultipartParser(options[b"boundary"], form.callbacks())
    try:
        with path.open("wb") as out:
            async for chunk in request.stream():
                parser.write(chunk)
                if form.pending:  # file writes block, so they leave the event loop
                    await anyio.to_thread.run_sync(out.writelines, form.take_pending())
            parser.finalize()
        if not form.complete:
            raise InvalidInput("the multipart body ended before its closing boundary")
        if form.filename is None:
            raise InvalidInput(f"missing form field {FILE_FIELD!r}")
    except FormParserError as e:
        path.unlink(missing_ok=True)
        raise InvalidInput(f"malformed multipart body: {e}") from e
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return UploadForm(form.filename, form.file_bytes, form.fields)
