"""Scratch folders: a dead run's folder is removed by the next sweep, a live run's is kept (the
lock dies with its process, whatever kills it)."""

from __future__ import annotations

import multiprocessing
import os
import signal
from pathlib import Path

from ovsg.ingestion.scratch import ScratchSpace


def _hold_a_run(root: str, ready, release) -> None:  # type: ignore[no-untyped-def]
    with ScratchSpace(Path(root)).run_dir("held") as folder:
        (folder / "frame.png").write_bytes(b"x")
        ready.set()
        release.wait(60)


def test_only_dead_runs_are_swept(tmp_path: Path) -> None:
    scratch = ScratchSpace(tmp_path)
    ctx = multiprocessing.get_context("fork")
    ready_live, ready_dead, release = ctx.Event(), ctx.Event(), ctx.Event()
    live = ctx.Process(target=_hold_a_run, args=(str(tmp_path), ready_live, release))
    dead = ctx.Process(target=_hold_a_run, args=(str(tmp_path), ready_dead, release))
    live.start()
    dead.start()
    try:
        assert ready_live.wait(30) and ready_dead.wait(30)
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 2
        assert scratch.remove_dead() == 0  # both alive
        os.kill(dead.pid, signal.SIGKILL)  # no finally block runs: its folder stays behind
        dead.join(10)
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 2
        assert scratch.remove_dead() == 1
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 1  # the live run's
        assert len(list(tmp_path.glob("*.lock"))) == 1
    finally:
        release.set()
        live.join(10)
    assert list(tmp_path.iterdir()) == []  # a run that ends removes its own


def test_a_run_in_this_process_is_never_swept(tmp_path: Path) -> None:
    scratch = ScratchSpace(tmp_path)
    with scratch.run_dir("mine") as folder:
        assert ScratchSpace(tmp_path).remove_dead() == 0 and folder.is_dir()
    assert scratch.remove_dead() == 0 and list(tmp_path.iterdir()) == []
