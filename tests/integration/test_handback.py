"""A scene handed back mid-encoding and resumed by another pipeline ends exactly like an
uninterrupted run, and encodes only what selection did not hold yet (real store, probe-color
encoder, in-process selection)."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from ovsg.common import artifacts
from ovsg.common.schemas import SceneParams, SceneRecord, SceneStatus
from ovsg.common.store import LocalStore
from ovsg.encoder.service import EncoderService
from ovsg.ingestion.pipeline import PipelineConfig, SceneCancelled, ScenePipeline
from ovsg.selection.service import SelectionService
from tests.e2e.scene_checks import E2E_PARAMS, build_archive

pytestmark = pytest.mark.slow


class CancelAfter:
    """The real encoder, and a worker shutting down once it has answered ``calls`` requests."""

    def __init__(self, encoder: EncoderService, calls: int, cancel: threading.Event):
        self.encoder, self.calls, self.cancel = encoder, calls, cancel
        self.crops = 0

    def info(self):  # type: ignore[no-untyped-def]
        return self.encoder.info()

    def encode_texts(self, texts):  # type: ignore[no-untyped-def]
        return self.encoder.encode_texts(texts)

    def encode_images(self, crops: np.ndarray) -> np.ndarray:
        self.crops += len(crops)
        self.calls -= 1
        if self.calls == 0:
            self.cancel.set()
        return self.encoder.encode_images(crops)


def test_resumed_scene_equals_an_uninterrupted_one(tmp_path: Path) -> None:
    _, archive = build_archive(tmp_path, "replica", "zip")
    params = SceneParams.model_validate(E2E_PARAMS)
    config = PipelineConfig(encode_batch=8, max_in_flight=2)
    store = LocalStore(tmp_path / "store")
    with EncoderService("probe-color") as probe:
        selection = SelectionService(store, probe)

        def run(scene_id: str, encoder, cancel=None, resume=None):  # type: ignore[no-untyped-def]
            store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))  # as the worker does
            pipeline = ScenePipeline(store, encoder, selection, tmp_path / "scratch", 1 << 30, config)
            return pipeline.run(scene_id, archive, None, params, cancel=cancel, resume=resume)

        clean = run("clean", probe)
        cancel = threading.Event()
        first = CancelAfter(probe, calls=3, cancel=cancel)
        with pytest.raises(SceneCancelled) as stopped:
            run("moved", first, cancel=cancel)
        resume = stopped.value.resume
        assert resume is not None and resume.n_views == clean["n_views"]
        assert 3 <= len(resume.batches_done) < resume.n_batches  # the batches in flight finished too
        second = CancelAfter(probe, calls=-1, cancel=threading.Event())
        moved = run("moved", second, resume=resume)

    assert moved["n_views"] == clean["n_views"] and moved["n_views_resumed"] == resume.views_done
    assert first.crops + second.crops == clean["n_views"]  # no view encoded twice, none skipped
    nodes = {
        s: artifacts.decode_objects(store.get_artifact(s, artifacts.OBJECTS)) for s in ("clean", "moved")
    }
    assert [o.model_dump() for o in nodes["moved"]] == [o.model_dump() for o in nodes["clean"]]
