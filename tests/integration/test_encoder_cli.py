"""`python -m ovsg.encoder` (= `ovsg encoder`) as a real process."""

import os
import subprocess
import sys

ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def run_encoder(*args: str) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "-m", "ovsg.encoder", *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=60, env=ENV)


def test_info_prints_the_model_and_exits() -> None:
    result = run_encoder("--info", "--model", "probe-color")
    assert result.returncode == 0, result.stderr
    lines = dict(line.split(": ", 1) for line in result.stdout.splitlines())
    assert lines == {
        "name": "probe-color",
        "dim": "8",
        "input_size": "64",
        "logit_scale": "100.0",
        "device": "cpu",
        "dtype": "float32",
    }


def test_bad_model_name_exits_with_a_message() -> None:
    result = run_encoder("--info", "--model", "no-such-model")
    assert result.returncode == 2
    assert "ARCH:TAG" in result.stderr and "Traceback" not in result.stderr
