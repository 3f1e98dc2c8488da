"""Scratch folders of scene runs, and the removal of those whose run died.

A run's folder ``<root>/<name>/`` has a lock file ``<root>/<name>.lock`` beside it, created and
locked (``flock``) before the folder and held open for the whole run. The kernel drops the lock
when the process ends however it ends (kill -9 included), so any worker can tell a dead run's
folder from a live one's by trying the lock: that works across the processes and pods sharing one
data volume, with no clock and no registry. Workers sweep at start and on every reclaimed job.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

log = logging.getLogger(__name__)

_LOCK_SUFFIX = ".lock"


class ScratchSpace:
    def __init__(self, root: Path):
        self.root = Path(root)

    @contextlib.contextmanager
    def run_dir(self, scene_id: str) -> Iterator[Path]:
        """A fresh folder for one run of ``scene_id``, removed when the run ends."""
        self.root.mkdir(parents=True, exist_ok=True)
        fd, lock_path = tempfile.mkstemp(prefix=f"{scene_id}-", suffix=_LOCK_SUFFIX, dir=self.root)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)  # ours until this process closes it or dies
            folder = Path(lock_path[: -len(_LOCK_SUFFIX)])
            folder.mkdir()
            try:
                yield folder
            finally:
                shutil.rmtree(folder, ignore_errors=True)
        finally:
            Path(lock_path).unlink(missing_ok=True)
            os.close(fd)

    def remove_dead(self) -> int:
        """Remove the folders of runs whose process is gone; returns how many."""
        if not self.root.is_dir():
            return 0
        removed = 0
        for lock_path in self.root.glob(f"*{_LOCK_SUFFIX}"):
            try:
                fd = os.open(lock_path, os.O_RDWR)
            except FileNotFoundError:  # its run just ended
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:  # a live run holds it
                os.close(fd)
                continue
            try:
                shutil.rmtree(lock_path.with_suffix(""), ignore_errors=True)
                lock_path.unlink(missing_ok=True)
                removed += 1
            finally:
                os.close(fd)
        if removed:
            log.info("removed %d scratch folder(s) of dead runs in %s", removed, self.root)
        return removed
