"""What gets uploaded: an archive as it is, or a dataset folder packed into a temporary .tar.gz."""

from __future__ import annotations

import os
import tarfile
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


def pack_directory(directory: Path, out_path: Path) -> Path:
    """``directory`` as ``out_path`` (.tar.gz) with one top-level folder, like ``tar czf``.

    Level 1 compression: RGB-D frames are JPEG/PNG already, so more effort buys little.
    """
    with tarfile.open(out_path, "w:gz", compresslevel=1) as tar:
        tar.add(directory, arcname=directory.name)
    return out_path


@contextmanager
def upload_file(path: str | os.PathLike[str]) -> Iterator[Path]:
    """The file to send for ``path``; a temporary archive of a directory is removed afterwards."""
    path = Path(path)
    if path.is_file():
        yield path
        return
    if not path.is_dir():
        raise FileNotFoundError(f"{path} is neither a file nor a directory")
    with tempfile.TemporaryDirectory(prefix="ovsg-upload-") as tmp:
        yield pack_directory(path.resolve(), Path(tmp) / f"{path.resolve().name}.tar.gz")
