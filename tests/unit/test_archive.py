"""extract_archive: round trips, root detection, and every refusal leaving nothing behind."""

from __future__ import annotations

import io
import stat
import struct
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pytest

from ovsg.common.errors import InvalidInput, TooLarge
from ovsg.core.archive import _copy_bounded, extract_archive

LIMIT = 10 * 2**20
SCENE = {
    "frame-000000.color.png": b"colour",
    "frame-000000.depth.png": b"depth",
    "sub/notes.txt": b"x" * 5000,
}


def make_zip(path: Path, members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> Path:
    with zipfile.ZipFile(path, "w", compression) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return path


def make_tar(path: Path, members: dict[str, bytes], mode: str = "w") -> Path:
    with tarfile.open(path, mode) as tf:
        for name, data in members.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return path


def add_special_tar(path: Path, info: tarfile.TarInfo) -> Path:
    """A tar with one good file, then ``info`` (a link, device...)."""
    with tarfile.open(path, "w") as tf:
        good = tarfile.TarInfo("good.txt")
        good.size = 4
        tf.addfile(good, io.BytesIO(b"good"))
        tf.addfile(info)
    return path


def tree(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def assert_nothing_left(dest: Path) -> None:
    assert not dest.exists() or not any(dest.iterdir())


@pytest.mark.parametrize(
    "maker",
    [
        lambda p: make_zip(p / "a.zip", SCENE),
        lambda p: make_zip(p / "a.zip", SCENE, zipfile.ZIP_STORED),
        lambda p: make_tar(p / "a.tar", SCENE),
        lambda p: make_tar(p / "a.tar.gz", SCENE, "w:gz"),
        lambda p: make_tar(p / "a.tgz", SCENE, "w:bz2"),
        lambda p: make_tar(p / "a.tar.xz", SCENE, "w:xz"),
    ],
    ids=["zip-deflate", "zip-stored", "tar", "tar.gz", "tar.bz2", "tar.xz"],
)
def test_round_trip(tmp_path: Path, maker) -> None:
    archive = maker(tmp_path)
    root = extract_archive(archive, tmp_path / "out", LIMIT)
    assert root == tmp_path / "out"
    assert tree(root) == SCENE


def test_detects_by_content_not_name(tmp_path: Path) -> None:
    archive = make_zip(tmp_path / "looks-like.tar.gz", SCENE)
    assert tree(extract_archive(archive, tmp_path / "out", LIMIT)) == SCENE


def test_descends_into_single_top_level_folder_and_skips_macos_junk(tmp_path: Path) -> None:
    members = {f"scene/inner/{k}": v for k, v in SCENE.items()}
    members |= {"__MACOSX/scene/._x": b"junk", "scene/.DS_Store": b"junk", "scene/inner/._y": b"junk"}
    root = extract_archive(make_zip(tmp_path / "a.zip", members), tmp_path / "out", LIMIT)
    assert root == tmp_path / "out" / "scene" / "inner"
    assert tree(root) == SCENE
    assert not (tmp_path / "out" / "__MACOSX").exists()


def test_existing_empty_dest_is_used_and_kept_on_refusal(tmp_path: Path) -> None:
    dest = tmp_path / "out"
    dest.mkdir()
    assert tree(extract_archive(make_tar(tmp_path / "a.tar", SCENE), dest, LIMIT)) == SCENE
    other = tmp_path / "other"
    other.mkdir()
    with pytest.raises(InvalidInput):
        extract_archive(make_tar(tmp_path / "b.tar", {"ok": b"1", "../x": b"2"}), other, LIMIT)
    assert other.is_dir() and not any(other.iterdir())


def test_not_an_archive(tmp_path: Path) -> None:
    fake = tmp_path / "scene.zip"
    fake.write_bytes(b"this is not an archive at all" * 100)
    with pytest.raises(InvalidInput, match=r"upload is not a \.zip, \.tar or \.tar\.gz archive"):
        extract_archive(fake, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


@pytest.mark.parametrize(
    ("name", "reason"),
    [
        ("../x", r"'\.\.' in paths"),
        ("scene/../../x", r"'\.\.' in paths"),
        ("..\\x", r"'\.\.' in paths"),
        ("/etc/x", "absolute paths"),
        ("C:/x", "absolute paths"),
    ],
)
@pytest.mark.parametrize("kind", ["zip", "tar"])
def test_path_traversal_refused(tmp_path: Path, kind: str, name: str, reason: str) -> None:
    members = {"ok.txt": b"fine", name: b"evil"}
    archive = (
        make_zip(tmp_path / "a.zip", members) if kind == "zip" else make_tar(tmp_path / "a.tar", members)
    )
    with pytest.raises(InvalidInput, match=reason):
        extract_archive(archive, tmp_path / "out" / "dest", LIMIT)
    assert_nothing_left(tmp_path / "out" / "dest")
    assert not (tmp_path / "out" / "x").exists() and not (tmp_path / "x").exists()


def _tar_link(kind: bytes, linkname: str = "good.txt") -> tarfile.TarInfo:
    info = tarfile.TarInfo("link")
    info.type = kind
    info.linkname = linkname
    return info


@pytest.mark.parametrize(
    ("info", "what"),
    [
        (_tar_link(tarfile.SYMTYPE, "/etc/passwd"), "symlinks"),
        (_tar_link(tarfile.SYMTYPE, "good.txt"), "symlinks"),
        (_tar_link(tarfile.LNKTYPE), "hard links"),
        (_tar_link(tarfile.CHRTYPE), "devices"),
        (_tar_link(tarfile.BLKTYPE), "devices"),
        (_tar_link(tarfile.FIFOTYPE), "FIFOs"),
    ],
    ids=["symlink-abs", "symlink-rel", "hardlink", "chardev", "blockdev", "fifo"],
)
def test_tar_special_members_refused(tmp_path: Path, info: tarfile.TarInfo, what: str) -> None:
    with pytest.raises(InvalidInput, match=f"{what} are not allowed"):
        extract_archive(add_special_tar(tmp_path / "a.tar", info), tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


def test_zip_symlink_refused(tmp_path: Path) -> None:
    archive = tmp_path / "a.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.writestr("good.txt", b"good")
        link = zipfile.ZipInfo("link")
        link.create_system = 3  # unix, so external_attr carries the mode
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(link, b"/etc/passwd")
    with pytest.raises(InvalidInput, match="symlinks are not allowed"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


@pytest.mark.parametrize("kind", ["zip", "tar.gz"])
def test_declared_size_over_limit(tmp_path: Path, kind: str) -> None:
    members = {"a.bin": b"\0" * (3 * 2**20), "b.bin": b"\0" * (3 * 2**20)}  # compresses to a few KiB
    if kind == "zip":
        archive = make_zip(tmp_path / "bomb.zip", members)
    else:
        archive = make_tar(tmp_path / "bomb.tar.gz", members, "w:gz")
    assert archive.stat().st_size < 100_000
    with pytest.raises(TooLarge, match=r"more than 5\.0 MiB \(the limit\)"):
        extract_archive(archive, tmp_path / "out", 5 * 2**20)
    assert_nothing_left(tmp_path / "out")


def _patch_uncompressed_size(archive: Path, name: str, size: int) -> None:
    """Make the local and central headers of ``name`` claim ``size`` uncompressed bytes (a lie)."""
    data = bytearray(archive.read_bytes())
    with zipfile.ZipFile(archive) as zf:
        info = zf.getinfo(name)
    struct.pack_into("<I", data, info.header_offset + 22, size)  # local header: uncompressed size
    central = data.find(b"PK\x01\x02" + bytes(data[info.header_offset + 4 : info.header_offset + 6]))
    while data[central + 46 : central + 46 + len(name)] != name.encode():
        central = data.find(b"PK\x01\x02", central + 4)
    struct.pack_into("<I", data, central + 24, size)  # central directory: uncompressed size
    archive.write_bytes(bytes(data))


def test_zip_with_lying_header_refused(tmp_path: Path) -> None:
    archive = make_zip(tmp_path / "liar.zip", {"first.txt": b"written first", "big.bin": b"\0" * (4 * 2**20)})
    _patch_uncompressed_size(archive, "big.bin", 1000)
    with zipfile.ZipFile(archive) as zf:
        assert zf.getinfo("big.bin").file_size == 1000  # the lie is what a reader sees
    dest = tmp_path / "out"
    dest.mkdir()
    # zipfile stops at the declared size, so the lie surfaces as a CRC mismatch, not as extra bytes
    with pytest.raises(InvalidInput, match="damaged.*CRC"):
        extract_archive(archive, dest, 100_000)
    assert_nothing_left(dest)  # first.txt was written before the lie surfaced, then removed


def test_actual_bytes_are_bounded_whatever_the_header_says() -> None:
    sink = io.BytesIO()
    with pytest.raises(TooLarge, match="the limit"):
        _copy_bounded(io.BytesIO(b"\0" * 3_000_000), sink, budget=2_000_000, limit=2_000_000)
    assert sink.tell() <= 2_000_000
    assert _copy_bounded(io.BytesIO(b"abc"), io.BytesIO(), budget=3, limit=3) == 3


@pytest.mark.parametrize("kind", ["zip", "tar", "tar.gz"])
def test_too_many_members(tmp_path: Path, kind: str) -> None:
    members = {f"f{i}.txt": b"x" for i in range(11)}
    if kind == "zip":
        archive = make_zip(tmp_path / "many.zip", members)
    else:
        archive = make_tar(tmp_path / f"many.{kind}", members, "w:gz" if kind == "tar.gz" else "w")
    with pytest.raises(TooLarge, match="more than 10 members"):
        extract_archive(archive, tmp_path / "out", LIMIT, max_members=10)
    assert_nothing_left(tmp_path / "out")
    assert len(tree(extract_archive(archive, tmp_path / "ok", LIMIT, max_members=11))) == 11


def test_member_clash_after_writes_cleans_up(tmp_path: Path) -> None:
    archive = make_tar(tmp_path / "clash.tar", {"a": b"file", "a/b": b"under a file"})
    with pytest.raises(InvalidInput, match="clashes with another member"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


def test_truncated_archive_is_invalid_input(tmp_path: Path) -> None:
    archive = make_tar(tmp_path / "a.tar.gz", {"big.bin": bytes(range(256)) * 4000}, "w:gz")
    archive.write_bytes(archive.read_bytes()[: archive.stat().st_size // 2])
    with pytest.raises(InvalidInput, match="damaged"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


def test_tar_with_unreadable_later_header_is_refused(tmp_path: Path) -> None:
    """tarfile alone would stop quietly at the broken header and extract only the first member."""
    archive = make_tar(tmp_path / "a.tar", {"first.bin": b"1" * 1000, "second.bin": b"2" * 1000})
    data = bytearray(archive.read_bytes())
    data[512 + 1024 + 148 : 512 + 1024 + 156] = b"garbage!"  # the second header's checksum field
    archive.write_bytes(bytes(data))
    with tarfile.open(archive) as tf:
        assert tf.getnames() == ["first.bin"]  # what tarfile makes of it
    with pytest.raises(InvalidInput, match="damaged"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


@pytest.mark.parametrize("mode", ["w:gz", "w:bz2", "w:xz"])
def test_damaged_compressed_stream_is_refused(tmp_path: Path, mode: str) -> None:
    rng = np.random.default_rng(0)
    members = {f"x{i}.bin": rng.bytes(200_000) for i in range(3)}
    archive = make_tar(tmp_path / "a.tar.x", members, mode)
    data = bytearray(archive.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    archive.write_bytes(bytes(data))
    with pytest.raises(InvalidInput, match="damaged"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


def test_archive_without_files(tmp_path: Path) -> None:
    with pytest.raises(InvalidInput, match="no files"):
        extract_archive(make_zip(tmp_path / "a.zip", {"empty/": b""}), tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")


def test_non_empty_dest_is_a_caller_error(tmp_path: Path) -> None:
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "mine").write_text("keep")
    with pytest.raises(ValueError, match="not empty"):
        extract_archive(make_zip(tmp_path / "a.zip", SCENE), dest, LIMIT)
    assert (dest / "mine").read_text() == "keep"


def compressed_tar_with_tail(path: Path, codec: str, members: dict[str, bytes], tail: int) -> Path:
    """A valid tar followed, inside the same compressed stream, by ``tail`` zero bytes (the bomb of
    issue 10: a scene and GiBs of zeros behind it, in a few MB)."""
    import bz2
    import gzip
    import lzma

    raw = make_tar(path.with_suffix(".raw"), members).read_bytes()
    opener = {"gz": gzip.open, "bz2": bz2.open, "xz": lzma.open}[codec]
    with opener(path, "wb") as out:
        out.write(raw)
        zeros = bytes(_MIB)
        for _ in range(tail // _MIB):
            out.write(zeros)
    return path


_MIB = 2**20


@pytest.mark.parametrize("codec", ["gz", "bz2", "xz"])
def test_zeros_after_the_last_member_count_against_the_limit(tmp_path: Path, codec: str) -> None:
    archive = compressed_tar_with_tail(tmp_path / f"a.tar.{codec}", codec, SCENE, tail=64 * _MIB)
    assert archive.stat().st_size < _MIB  # 64 MiB of zeros compress to almost nothing
    with pytest.raises(TooLarge, match="unpacks to more than 10.0 MiB"):
        extract_archive(archive, tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")
    # A short tail (a tape blocking factor's padding) within the limit is still fine.
    short = compressed_tar_with_tail(tmp_path / f"b.tar.{codec}", codec, SCENE, tail=2 * _MIB)
    assert tree(extract_archive(short, tmp_path / "ok", LIMIT)) == SCENE


def test_skipped_members_count_against_the_limit(tmp_path: Path) -> None:
    """macOS metadata is not extracted, but a compressed tar decompresses it to step over it."""
    members = {**SCENE, "__MACOSX/._big": bytes(LIMIT)}
    with pytest.raises(TooLarge):
        extract_archive(make_tar(tmp_path / "a.tar.gz", members, "w:gz"), tmp_path / "out", LIMIT)
    assert_nothing_left(tmp_path / "out")
