"""`random:ViT-B-32` through the whole `ovsg serve` path: real CLIP architecture, shapes and
normalisation of the stored features, and the REST ranking equal to an offline open_clip run."""

from __future__ import annotations

import numpy as np
import open_clip
import pytest
import torch

from ovsg.common import artifacts
from ovsg.common.store import LocalStore
from ovsg_client import OvsgClient
from tests.conftest import free_port
from tests.procs import ServiceProcess

from .scene_checks import E2E_PARAMS, build_archive

pytestmark = pytest.mark.slow
QUERIES = ["a red chair", "where is a place to sit", "a lamp"]


def _offline_text_embeddings(texts: list[str]) -> np.ndarray:
    """What random:ViT-B-32 must compute, straight from open_clip (seed 0 on the CPU, fp32)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        model = open_clip.create_model("ViT-B-32", device="cpu").eval()
    tokenizer = open_clip.get_tokenizer("ViT-B-32")
    with torch.no_grad():
        t = model.encode_text(tokenizer(texts)).float()
    return torch.nn.functional.normalize(t, dim=-1).numpy()


def test_random_vit_b32_end_to_end(tmp_path) -> None:
    port = free_port()
    data = tmp_path / "data"
    proc = ServiceProcess(
        "serve-random",
        ["serve", "--port", str(port), "--data", str(data), "--model", "random:ViT-B-32"],
        tmp_path,
    ).start()
    try:
        proc.wait_http(f"http://127.0.0.1:{port}/healthz", timeout=180)
        client = OvsgClient(f"http://127.0.0.1:{port}", timeout=120)
        _, archive = build_archive(tmp_path, "replica", "zip")
        created = client.upload(archive, params={**E2E_PARAMS, "max_views": 3})
        record = client.wait(created["id"], timeout=600)
        assert record["status"] == "ready", record
        assert record["stats"]["model"] == "random:ViT-B-32"

        store = LocalStore(data / "store")
        features = artifacts.decode_matrix(store.get_artifact(created["id"], artifacts.FEATURES))
        objects = artifacts.decode_objects(store.get_artifact(created["id"], artifacts.OBJECTS))
        assert features.shape == (len(objects), 512) and features.dtype == np.float32
        norms = np.linalg.norm(features, axis=1)
        with_view = np.array([o.best_view is not None for o in objects])
        np.testing.assert_allclose(norms[with_view], 1.0, atol=1e-4)
        assert np.all(norms[~with_view] == 0)

        text = _offline_text_embeddings(QUERIES)
        for query, t in zip(QUERIES, text, strict=True):
            expected = features @ t
            got = client.query(created["id"], query, top_k=len(objects))["results"]
            assert [r["id"] for r in got] == [objects[i].id for i in np.argsort(-expected, kind="stable")]
            np.testing.assert_allclose([r["score"] for r in got], np.sort(expected)[::-1], atol=1e-4)
    finally:
        proc.stop()
