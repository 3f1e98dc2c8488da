"""Scratch folders: a dead run's folder is removed by the next sweep, a live run's is kept (the
lock dies with its process, whatever kills it)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ovsg.ingestion.scratch import ScratchSpace

# A run in a process of its own: says "ready" once its folder holds a file, then waits for stdin.
_HOLD = """
import sys
from pathlib import Path
from ovsg.ingestion.scratch import ScratchSpace
with ScratchSpace(Path(sys.argv[1])).run_dir("held") as folder:
    (folder / "frame.png").write_bytes(b"x")
    print("ready", flush=True)
    sys.stdin.readline()
"""


def hold_a_run(root: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLD, str(root)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    return proc


def test_only_dead_runs_are_swept(tmp_path: Path) -> None:
    scratch = ScratchSpace(tmp_path)
    live, dead = hold_a_run(tmp_path), hold_a_run(tmp_path)
    try:
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 2
        assert scratch.remove_dead() == 0  # both alive
        dead.kill()  # SIGKILL: no finally block runs, its folder stays behind
        dead.wait(10)
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 2
        assert scratch.remove_dead() == 1
        assert len(list(tmp_path.glob("held-*/frame.png"))) == 1  # the live run's
        assert len(list(tmp_path.glob("*.lock"))) == 1
    finally:
        live.communicate("done\n", timeout=30)  # the live run ends normally
    assert list(tmp_path.iterdir()) == []  # a run that ends removes its own


def test_a_run_in_this_process_is_never_swept(tmp_path: Path) -> None:
    scratch = ScratchSpace(tmp_path)
    with scratch.run_dir("mine") as folder:
        assert ScratchSpace(tmp_path).remove_dead() == 0 and folder.is_dir()
    assert scratch.remove_dead() == 0 and list(tmp_path.iterdir()) == []
