"""The weights download path for real: a local HTTP server speaks the Hugging Face Hub's file
protocol (HEAD + GET on /{repo}/resolve/{revision}/{file}) for a checkpoint this test writes;
`ovsg encoder --fetch-weights` (through HF_ENDPOINT) puts it in the cache, the encoder then loads it
offline and embeds like the weights that were served; the demo fetches or falls back, saying why."""

from __future__ import annotations

import hashlib
import importlib.util
import os
import subprocess
import sys
import threading
from collections.abc import Iterator
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import REPO, free_port

pytestmark = pytest.mark.slow

MODEL = "ViT-B-32:laion2b_s34b_b79k"
FILE_URL = "/laion/CLIP-ViT-B-32-laion2B-s34B-b79K/resolve/main/open_clip_model.safetensors"
COMMIT = "0123456789abcdef0123456789abcdef01234567"


class FakeHub(ThreadingHTTPServer):
    def __init__(self, files: dict[str, bytes]):
        self.files = files
        self.requests: list[str] = []
        super().__init__(("127.0.0.1", 0), _HubHandler)


class _HubHandler(BaseHTTPRequestHandler):
    server: FakeHub

    def _answer(self, body: bool) -> None:
        self.server.requests.append(f"{self.command} {self.path}")
        data = self.server.files.get(self.path.split("?")[0])
        if data is None:
            self.send_response(404)
            self.send_header("X-Error-Code", "EntryNotFound")
            self.send_header("Content-Length", "0")
            self.end_headers()
            return
        self.send_response(200)
        self.send_header("X-Repo-Commit", COMMIT)
        self.send_header("ETag", f'"{hashlib.sha256(data).hexdigest()}"')
        self.send_header("Content-Length", str(len(data)))
        self.end_headers()
        if body:
            self.wfile.write(data)

    def do_HEAD(self) -> None:  # noqa: N802 - http.server's name
        self._answer(body=False)

    def do_GET(self) -> None:  # noqa: N802
        self._answer(body=True)

    def log_message(self, format: str, *args: object) -> None:
        pass


@pytest.fixture(scope="module")
def hub(tmp_path_factory: pytest.TempPathFactory) -> Iterator[FakeHub]:
    """Serves the random:ViT-B-32 weights (fp16, 300 MB) as laion2b_s34b_b79k's checkpoint."""
    import open_clip
    import torch
    from safetensors.torch import save_file

    from ovsg.encoder.models import RANDOM_WEIGHTS_SEED

    torch.manual_seed(RANDOM_WEIGHTS_SEED)
    model = open_clip.create_model("ViT-B-32", device="cpu", pretrained_text=False)
    path = tmp_path_factory.mktemp("weights") / "open_clip_model.safetensors"
    save_file({k: v.half().contiguous() for k, v in model.state_dict().items()}, str(path))
    del model
    server = FakeHub({FILE_URL: path.read_bytes()})
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield server
    server.shutdown()


def _demo():  # scripts/ is not a package
    spec = importlib.util.spec_from_file_location("ovsg_demo", REPO / "scripts" / "demo.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_fetch_then_load_offline_embeds_like_the_served_weights(
    hub: FakeHub, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ovsg.encoder.service import EncoderService

    endpoint = f"http://127.0.0.1:{hub.server_address[1]}"
    env = {**os.environ, "HF_ENDPOINT": endpoint, "HF_HOME": str(tmp_path / "hf"), "OMP_NUM_THREADS": "1"}
    fetched = subprocess.run(
        [sys.executable, "-m", "ovsg", "encoder", "--fetch-weights", "--model", MODEL],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert fetched.returncode == 0, fetched.stderr
    cached = Path(fetched.stdout.strip())
    assert cached.is_file() and str(cached).startswith(str(tmp_path / "hf"))
    assert f"GET {FILE_URL}" in hub.requests

    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    texts = ["a red chair", "a lamp"]
    with EncoderService(MODEL, device="cpu") as real, EncoderService("random:ViT-B-32", device="cpu") as ref:
        assert real.info().name == MODEL
        cosines = np.sum(real.encode_texts(texts) * ref.encode_texts(texts), axis=1)
    np.testing.assert_allclose(cosines, 1.0, atol=1e-3)  # the same weights, via fp16

    # The demo takes the fetch path when the hub answers (a cache hit now) ...
    demo = _demo()
    assert demo.fetch_or_fall_back(MODEL, env=env) == (MODEL, None)


def test_demo_falls_back_and_says_why_without_a_hub(tmp_path: Path) -> None:
    dead = f"http://127.0.0.1:{free_port()}"
    model, why = _demo().fetch_or_fall_back(MODEL, env={"HF_ENDPOINT": dead, "HF_HOME": str(tmp_path)})
    assert model == "random:ViT-B-32" and why is not None and dead in why
