"""Safe extraction of an uploaded .zip / .tar / .tar.gz (.tgz, .tar.bz2, .tar.xz) dataset archive.

Every member is checked before anything is written: no absolute paths, drive letters or '..'
components, only regular files and folders (no symlinks, hard links, devices, FIFOs), a bounded
member count and a bounded declared size. Files are then copied in chunks while the bytes actually
written are counted against the same bound. Every decompressed byte counts: the declared size of
members that are skipped (macOS metadata, which a compressed tar still decompresses to step over)
and whatever follows the last tar member inside the compressed stream (a valid scene followed by
GiBs of zeros), read and counted against what the members left of the bound. On any error nothing
is left in the destination. macOS metadata (``__MACOSX/``, ``._*``, ``.DS_Store``) is skipped.
"""

from __future__ import annotations

import errno
import gzip
import lzma
import os
import re
import shutil
import stat
import tarfile
import zipfile
import zlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, Any, Protocol, TypeVar

from ovsg.common.errors import InvalidInput, TooLarge

_CHUNK = 1 << 20
_Ref = TypeVar("_Ref", zipfile.ZipInfo, tarfile.TarInfo)
_DRIVE = re.compile(r"^[A-Za-z]:")
_COMPRESSED_MAGIC = (b"\x1f\x8b", b"BZh", b"\xfd7zXZ\x00")  # gzip, bzip2, xz
# What the readers and decompressors raise on damaged input (bz2 raises a bare OSError, handled apart);
# zipfile raises NotImplementedError for compression methods it lacks (e.g. Deflate64).
_CORRUPT = (
    tarfile.TarError,
    zipfile.BadZipFile,
    zlib.error,
    lzma.LZMAError,
    gzip.BadGzipFile,
    EOFError,
    NotImplementedError,
)


@dataclass(frozen=True)
class _Member:
    name: str  # as stored in the archive, for messages
    path: PurePosixPath  # validated relative path
    is_dir: bool
    ref: zipfile.ZipInfo | tarfile.TarInfo


class _Reader(Protocol[_Ref]):
    def members(self) -> Iterator[tuple[str, _Ref]]: ...
    def kind(self, ref: _Ref) -> str: ...
    def size(self, ref: _Ref) -> int: ...
    def open(self, ref: _Ref) -> IO[bytes]: ...
    def finish(self, budget: int, limit: int) -> None: ...
    def close(self) -> None: ...


class _ZipReader:
    def __init__(self, archive: Path, max_members: int):
        # The central directory is parsed whole by ZipFile; read the entry count from the end record
        # first so a zip declaring millions of entries is refused before it costs memory.
        with archive.open("rb") as fp:
            end = zipfile._EndRecData(fp)  # type: ignore[attr-defined]
        if end is not None and end[zipfile._ECD_ENTRIES_TOTAL] > max_members:  # type: ignore[attr-defined]
            raise TooLarge(f"archive has more than {max_members} members (the limit)")
        self._zip = zipfile.ZipFile(archive)

    def members(self) -> Iterator[tuple[str, zipfile.ZipInfo]]:
        for info in self._zip.infolist():
            if info.flag_bits & 0x1:
                raise InvalidInput(f"archive member {info.filename!r}: encrypted members are not supported")
            yield info.filename, info

    def kind(self, ref: zipfile.ZipInfo) -> str:
        if ref.is_dir():
            return "dir"
        return _kind_of_mode(ref.external_attr >> 16)  # unix mode bits; 0 for zips made on Windows

    def size(self, ref: zipfile.ZipInfo) -> int:
        return ref.file_size

    def open(self, ref: zipfile.ZipInfo) -> IO[bytes]:
        return self._zip.open(ref)

    def finish(self, budget: int, limit: int) -> None:
        """Nothing left to check: zipfile verified each member's CRC while it was copied, and a zip
        decompresses only the members it is asked for."""

    def close(self) -> None:
        self._zip.close()


class _TarReader:
    def __init__(self, archive: Path, dest: Path):
        self._tar = tarfile.open(archive, "r:*")
        self._dest = str(dest)

    def members(self) -> Iterator[tuple[str, tarfile.TarInfo]]:
        for info in self._tar:  # reads headers one by one, so the member bound applies while streaming
            yield info.name, info

    def kind(self, ref: tarfile.TarInfo) -> str:
        if ref.issym():
            return "symlink"
        if ref.islnk():
            return "hard link"
        if ref.isfifo():
            return "FIFO"
        if ref.ischr() or ref.isblk():
            return "device"
        if not (ref.isreg() or ref.isdir()):
            return "special file"
        if hasattr(tarfile, "data_filter"):
            # The stdlib filter is a second opinion; our own checks here and in _safe_path come first.
            try:
                tarfile.data_filter(ref, self._dest)
            except tarfile.FilterError as exc:
                raise InvalidInput(f"archive member {ref.name!r}: {exc}") from exc
        return "dir" if ref.isdir() else "file"

    def size(self, ref: tarfile.TarInfo) -> int:
        return ref.size

    def open(self, ref: tarfile.TarInfo) -> IO[bytes]:
        handle = self._tar.extractfile(ref)
        assert handle is not None  # only called for regular files
        return handle

    def finish(self, budget: int, limit: int) -> None:
        """Make sure the archive ended where tarfile stopped reading.

        tarfile ends its member list quietly at the first unreadable header after the first one, so a
        damaged archive would extract only in part. What follows the last member must be the zero
        padding; reading it to the end also makes gzip/bz2/xz check their CRC. Those bytes are
        decompressed too, so they count against ``budget`` (what the members left of ``limit``).
        """
        stream = self._tar.fileobj
        assert stream is not None
        stream.seek(self._tar.offset)  # forward: extraction read up to the last member's data at most
        while chunk := stream.read(_CHUNK):
            budget -= len(chunk)
            if budget < 0:
                raise _too_large(limit)
            if chunk.count(0) != len(chunk):
                raise InvalidInput("archive is damaged: unreadable data after the last member")

    def close(self) -> None:
        self._tar.close()


def _kind_of_mode(mode: int) -> str:
    fmt = stat.S_IFMT(mode)
    if fmt in (0, stat.S_IFREG):
        return "file"
    if fmt == stat.S_IFDIR:
        return "dir"
    if fmt == stat.S_IFLNK:
        return "symlink"
    if fmt in (stat.S_IFCHR, stat.S_IFBLK):
        return "device"
    return "FIFO" if fmt == stat.S_IFIFO else "special file"


def _safe_path(name: str) -> PurePosixPath | None:
    """The member's path relative to the destination, or None for the archive root ('./')."""
    posix = name.replace("\\", "/")  # some Windows tools write backslash separators
    if "\x00" in posix:
        raise InvalidInput(f"archive member {name!r}: NUL character in path")
    if posix.startswith("/") or _DRIVE.match(posix):
        raise InvalidInput(f"archive member {name!r}: absolute paths are not allowed")
    parts = [p for p in posix.split("/") if p not in ("", ".")]
    if ".." in parts:
        raise InvalidInput(f"archive member {name!r}: '..' in paths is not allowed")
    return PurePosixPath(*parts) if parts else None


def _is_macos_junk(path: PurePosixPath) -> bool:
    return "__MACOSX" in path.parts or path.name == ".DS_Store" or path.name.startswith("._")


def _fmt_bytes(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"


def _too_large(limit: int) -> TooLarge:
    return TooLarge(f"archive unpacks to more than {_fmt_bytes(limit)} (the limit)")


def _collect(reader: _Reader[Any], max_members: int, max_unpacked_bytes: int) -> list[_Member]:
    """Validate every member; return those to extract. Nothing is written yet."""
    kept: list[_Member] = []
    declared = 0
    for count, (name, ref) in enumerate(reader.members(), start=1):
        if count > max_members:
            raise TooLarge(f"archive has more than {max_members} members (the limit)")
        path = _safe_path(name)
        kind = reader.kind(ref)
        if kind not in ("file", "dir"):
            raise InvalidInput(f"archive member {name!r}: {kind}s are not allowed")
        # Skipped members count too: stepping over one in a compressed tar decompresses it.
        declared += reader.size(ref) if kind == "file" else 0
        if declared > max_unpacked_bytes:
            raise _too_large(max_unpacked_bytes)
        if path is None or _is_macos_junk(path):
            continue
        kept.append(_Member(name, path, kind == "dir", ref))
    if not any(not m.is_dir for m in kept):
        raise InvalidInput("archive contains no files")
    return kept


def _copy_bounded(src: IO[bytes], dst: IO[bytes], budget: int, limit: int) -> int:
    """Copy in chunks; refuse once more than ``budget`` bytes came out (whatever the header said)."""
    written = 0
    while chunk := src.read(_CHUNK):
        written += len(chunk)
        if written > budget:
            raise _too_large(limit)
        dst.write(chunk)
    return written


def _write(reader: _Reader[Any], members: list[_Member], dest: Path, limit: int) -> int:
    """Write every member; returns what is left of ``limit``."""
    root = os.path.realpath(dest)
    budget = limit
    for m in members:
        target = dest.joinpath(*m.path.parts)
        # Belt and braces: the path checks above already exclude escapes; dest holds no symlinks.
        if os.path.commonpath([os.path.realpath(target), root]) != root:
            raise InvalidInput(f"archive member {m.name!r}: leaves the destination folder")
        try:
            if m.is_dir:
                target.mkdir(parents=True, exist_ok=True)
                continue
            target.parent.mkdir(parents=True, exist_ok=True)
            with reader.open(m.ref) as src, target.open("wb") as dst:
                budget -= _copy_bounded(src, dst, budget, limit)
        except (FileExistsError, IsADirectoryError, NotADirectoryError) as exc:
            raise InvalidInput(f"archive member {m.name!r}: clashes with another member") from exc
        except OSError as exc:
            if exc.errno == errno.ENAMETOOLONG:
                raise InvalidInput(f"archive member {m.name!r}: name too long") from exc
            raise
    return budget


def _open_reader(archive: Path, dest: Path, max_members: int) -> _ZipReader | _TarReader:
    # By content, not by name. Tar first: a tar whose last member is a zip can look like a zip.
    if tarfile.is_tarfile(archive):
        return _TarReader(archive, dest)
    if zipfile.is_zipfile(archive):
        return _ZipReader(archive, max_members)
    with archive.open("rb") as fp:
        head = fp.read(6)
    if head.startswith(_COMPRESSED_MAGIC):
        raise InvalidInput("archive is damaged or unsupported: compressed data that does not hold a tar")
    raise InvalidInput("upload is not a .zip, .tar or .tar.gz archive")


def _dataset_root(dest: Path) -> Path:
    root = dest
    while True:
        entries = list(root.iterdir())
        if len(entries) != 1 or not entries[0].is_dir():
            return root
        root = entries[0]


def _clear(dest: Path, created: bool) -> None:
    if created:
        shutil.rmtree(dest, ignore_errors=True)
        return
    for child in dest.iterdir():
        if child.is_dir() and not child.is_symlink():
            shutil.rmtree(child, ignore_errors=True)
        else:
            child.unlink(missing_ok=True)


def extract_archive(archive: Path, dest: Path, max_unpacked_bytes: int, max_members: int = 200_000) -> Path:
    """Extract ``archive`` into ``dest`` (missing or empty) and return the dataset root.

    The root is ``dest``, or the folder everything lives in when the archive holds a single top-level
    folder (descending through nested single folders). Raises InvalidInput for anything unsafe or
    damaged, TooLarge past ``max_members`` or ``max_unpacked_bytes``; either way nothing is left in
    ``dest`` (removed if this call created it, emptied otherwise).
    """
    archive, dest = Path(archive), Path(dest)
    created = not dest.exists()
    dest.mkdir(parents=True, exist_ok=True)
    if not created and any(dest.iterdir()):
        raise ValueError(f"extraction folder {dest} is not empty")
    try:
        reader = _open_reader(archive, dest, max_members)
        try:
            members = _collect(reader, max_members, max_unpacked_bytes)
            left = _write(reader, members, dest, max_unpacked_bytes)
            reader.finish(left, max_unpacked_bytes)
        finally:
            reader.close()
        return _dataset_root(dest)
    except _CORRUPT as exc:
        _clear(dest, created)
        raise InvalidInput(f"archive is damaged or unsupported: {exc}") from exc
    except OSError as exc:
        _clear(dest, created)
        if exc.errno is not None:
            raise  # our own disk or file system (full, unreadable...), not the client's archive
        raise InvalidInput(f"archive is damaged or unsupported: {exc}") from exc  # e.g. bad bz2 data
    except BaseException:
        _clear(dest, created)
        raise
