"""SelectionService with the real probe-color encoder, writing through both store kinds."""

from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from ovsg.common import artifacts
from ovsg.common.errors import Conflict, InvalidInput, NotFound
from ovsg.common.interfaces import ObjectGeometry, ViewRef
from ovsg.common.prompts import PROBE_LABEL_PROMPTS
from ovsg.common.schemas import SceneRecord, SceneStatus
from ovsg.common.store import LocalStore, RedisStore, Store
from ovsg.encoder.service import EncoderService
from ovsg.selection.service import SelectionService

COLOURS = {"red": (255, 0, 0), "green": (0, 255, 0), "blue": (0, 0, 255), "gray": (128, 128, 128)}


def crop(*colours: str) -> np.ndarray:
    """A 64x64 crop of equally wide vertical stripes (the probe looks at the middle 2/3)."""
    out = np.zeros((64, 64, 3), np.uint8)
    for i, name in enumerate(colours):
        out[:, i * 64 // len(colours) : (i + 1) * 64 // len(colours)] = COLOURS[name]
    return out


def geometry(object_id: int) -> ObjectGeometry:
    return ObjectGeometry(object_id, 100 + object_id, (1.0, 2.0, 3.0), (0.0, 1.0, 2.0), (2.0, 3.0, 4.0))


def view(object_id: int, frame: int) -> ViewRef:
    return ViewRef(object_id, frame, (10.0, 20.0, 30.0, 40.0), visible_pixels=50)


class RecordingEncoder:
    """The real encoder, with a log of the texts it was asked to encode."""

    def __init__(self, encoder: EncoderService):
        self.encoder = encoder
        self.text_calls: list[list[str]] = []

    def info(self):
        return self.encoder.info()

    def encode_images(self, crops):
        return self.encoder.encode_images(crops)

    def encode_texts(self, texts):
        self.text_calls.append(list(texts))
        return self.encoder.encode_texts(texts)


@pytest.fixture(scope="module")
def probe():
    with EncoderService("probe-color") as encoder:
        yield encoder


@pytest.fixture(params=["local", pytest.param("redis", marks=pytest.mark.redis)])
def store(request, tmp_path, scene_id):
    """Both store kinds; the Redis one is cleaned of this test's scene keys only."""
    s: Store = (
        LocalStore(tmp_path) if request.param == "local" else RedisStore(request.getfixturevalue("redis_url"))
    )
    s.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))  # as its ingestion job leaves it
    yield s
    s.delete_scene(scene_id)
    s.close()


@pytest.fixture
def service(store, probe):
    return SelectionService(store, probe)


def test_finalize_selects_labels_and_writes_objects_and_features(service, store, probe, scene_id):
    service.begin_scene(scene_id, [], [])  # probe defaults: colour words
    crops = [crop("red"), crop("red", "green"), crop("red"), crop("red", "green"), crop("blue")]
    views = [view(1, 5), view(1, 1), view(1, 2), view(2, 3), view(3, 4)]
    assert service.add_views(scene_id, views[:2], probe.encode_images(np.stack(crops[:2]))) == 2
    assert service.add_views(scene_id, views[2:], probe.encode_images(np.stack(crops[2:]))) == 3
    objects = [geometry(1), geometry(2), geometry(3), geometry(4)]
    selected = service.finalize_scene(scene_id, objects)

    assert [s.object_id for s in selected] == [1, 2, 3, 4]
    one, two, three, four = selected
    # Object 1: two pure-red views tie on entropy; the earlier frame wins.
    assert one.view == view(1, 2) and one.label == "red" and one.label_score == pytest.approx(1.0)
    assert one.n_views == 3 and one.entropy < 1e-30
    # Object 2: half red, half green: p = [1/2, 1/2, 0...] -> H = ln 2; red and green tie, red is first.
    assert two.entropy == pytest.approx(math.log(2.0), rel=1e-6)
    assert two.label == "red" and two.label_score == pytest.approx(1 / math.sqrt(2), rel=1e-6)
    assert three.label == "blue" and three.view.frame == 4
    assert (four.view, four.entropy, four.label, four.label_score, four.n_views) == (None, None, "", 0.0, 0)

    nodes = artifacts.decode_objects(store.get_artifact(scene_id, artifacts.OBJECTS))
    features = artifacts.decode_matrix(store.get_artifact(scene_id, artifacts.FEATURES))
    assert [n.id for n in nodes] == [1, 2, 3, 4]
    assert nodes[0].label == "red" and nodes[0].best_view.frame == 2 and nodes[0].n_points == 101
    assert nodes[0].best_view.bbox == [10.0, 20.0, 30.0, 40.0] and nodes[0].centroid == [1.0, 2.0, 3.0]
    assert nodes[0].n_views == 3 and nodes[1].entropy == pytest.approx(math.log(2.0), rel=1e-6)
    assert nodes[3].best_view is None and nodes[3].entropy is None and nodes[3].label == ""
    assert features.dtype == np.float32 and features.shape == (4, 8)
    np.testing.assert_allclose(features[0], probe.encode_texts(["red"])[0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(features, axis=1), [1, 1, 1, 0], atol=1e-6)
    assert service.active_scenes() == []


def test_unknown_or_finished_scene_is_a_conflict(service, probe, scene_id):
    feature = probe.encode_images(crop("red")[None])
    with pytest.raises(Conflict, match=f"scene {scene_id} was not begun"):
        service.add_views(scene_id, [view(1, 0)], feature)
    with pytest.raises(Conflict, match="was not begun"):
        service.finalize_scene(scene_id, [geometry(1)])
    service.begin_scene(scene_id, ["@probe"], PROBE_LABEL_PROMPTS)
    service.finalize_scene(scene_id, [geometry(1)])
    with pytest.raises(Conflict):
        service.add_views(scene_id, [view(1, 0)], feature)
    service.begin_scene(scene_id, [], [])
    assert service.drop_scene(scene_id) and not service.drop_scene(scene_id)
    with pytest.raises(Conflict):
        service.finalize_scene(scene_id, [])


@pytest.mark.parametrize("status", [SceneStatus.ready, SceneStatus.failed, SceneStatus.queued])
def test_finalize_writes_only_a_running_scene(service, store, probe, scene_id, status):
    """A finalize for a scene its job is not running (ready, failed, queued) or for an unknown one
    is refused, and what the scene had stays."""
    original = artifacts.encode_objects([])
    store.put_artifacts(scene_id, {artifacts.OBJECTS: original})
    store.update_scene(scene_id, status=status)
    version = store.require_scene(scene_id).updated_at
    service.begin_scene(scene_id, [], [])
    service.add_views(scene_id, [view(1, 0)], probe.encode_images(crop("red")[None]))
    with pytest.raises(Conflict, match=f"is {status.value}, not running"):
        service.finalize_scene(scene_id, [geometry(1)])
    assert store.get_artifact(scene_id, artifacts.OBJECTS) == original
    assert store.get_artifact(scene_id, artifacts.FEATURES) is None
    assert store.require_scene(scene_id).updated_at == version
    unknown = scene_id + "-unknown"
    service.begin_scene(unknown, [], [])
    with pytest.raises(NotFound, match="does not exist"):
        service.finalize_scene(unknown, [geometry(1)])
    assert store.list_artifacts(unknown) == []


def test_every_artifact_write_moves_the_version_caches_key_on(store, scene_id):
    versions = [store.require_scene(scene_id).updated_at]
    for _ in range(3):
        store.put_artifacts(scene_id, {artifacts.OBJECTS: b"[]"})
        versions.append(store.require_scene(scene_id).updated_at)
    assert versions == sorted(set(versions))  # strictly increasing, even within one clock tick


def test_begin_scene_again_forgets_earlier_views(service, probe, scene_id):
    service.begin_scene(scene_id, [], [])
    service.add_views(scene_id, [view(1, 0)], probe.encode_images(crop("red")[None]))
    service.begin_scene(scene_id, [], [])
    service.add_views(scene_id, [view(1, 0)], probe.encode_images(crop("blue")[None]))
    (sel,) = service.finalize_scene(scene_id, [geometry(1)])
    assert sel.label == "blue" and sel.n_views == 1


def test_invalid_requests_are_refused(service, probe, scene_id):
    with pytest.raises(InvalidInput, match="unknown selection strategy"):
        service.begin_scene(scene_id, [], [], strategy="median")
    with pytest.raises(InvalidInput, match="unknown prompt list"):
        service.begin_scene(scene_id, ["@nope"], [])
    with pytest.raises(InvalidInput, match="no non-empty prompt"):
        service.begin_scene(scene_id, ["  "], [])
    with pytest.raises(InvalidInput, match="invalid scene id"):
        service.begin_scene("Bad/Id", [], [])
    service.begin_scene(scene_id, [], [])
    with pytest.raises(InvalidInput, match="dimension 4"):
        service.add_views(scene_id, [view(1, 0)], np.ones((1, 4), np.float32))
    with pytest.raises(InvalidInput, match=r"\(2, 8\)"):
        service.add_views(scene_id, [view(1, 0), view(1, 1)], np.ones((1, 8), np.float32))
    with pytest.raises(InvalidInput, match="NaN"):
        service.add_views(scene_id, [view(1, 0)], np.full((1, 8), np.nan, np.float32))
    with pytest.raises(InvalidInput, match="duplicate"):
        service.finalize_scene(scene_id, [geometry(1), geometry(1)])
    assert service.add_views(scene_id, [], np.zeros((0, 8), np.float32)) == 0


def test_mode_labels_objects_by_majority(service, probe, scene_id):
    service.begin_scene(scene_id, [], [], strategy="mode")
    crops = np.stack([crop("red"), crop("green"), crop("green", "gray"), crop("blue")])
    service.add_views(scene_id, [view(1, 0), view(1, 1), view(1, 2), view(2, 3)], probe.encode_images(crops))
    one, two = service.finalize_scene(scene_id, [geometry(1), geometry(2)])
    assert one.label == "green" and one.extra == {"mode_votes": 2.0} and one.n_views == 3
    assert one.view.frame == 1  # pure green: the lower-entropy voter
    assert two.label == "blue"


def select_mean(store, probe, scene_id, views, features, chunk: int | None):
    """Add the views in one call, or in chunks of ``chunk`` from 4 threads at once, and finalize."""
    service = SelectionService(store, probe)
    service.begin_scene(scene_id, [], [], strategy="mean")
    if chunk is None:
        service.add_views(scene_id, views, features)
    else:

        def add(start: int) -> int:
            return service.add_views(scene_id, views[start : start + chunk], features[start : start + chunk])

        with ThreadPoolExecutor(4) as pool:
            assert sum(pool.map(add, range(0, len(views), chunk))) == len(views)
    selected = service.finalize_scene(scene_id, [geometry(i) for i in range(25)])
    return selected, artifacts.decode_matrix(store.get_artifact(scene_id, artifacts.FEATURES))


def test_concurrent_add_views_equal_sequential(store, probe, scene_id):
    rng = np.random.default_rng(0)
    n = 400
    views = [ViewRef(int(i % 25), int(i), (float(i), 0.0, i + 5.0, 5.0)) for i in range(n)]
    # Features as the probe makes them: non-negative histograms, L2-normalised.
    features = rng.random((n, 8)).astype(np.float32) ** 4
    features /= np.linalg.norm(features, axis=1, keepdims=True)
    sequential, sequential_features = select_mean(store, probe, scene_id, views, features, None)
    threaded, threaded_features = select_mean(store, probe, scene_id, views, features, 13)
    for a, b in zip(sequential, threaded, strict=True):
        assert (a.view, a.entropy, a.n_views, a.label) == (b.view, b.entropy, b.n_views, b.label)
        assert a.n_views == 16
    np.testing.assert_allclose(sequential_features, threaded_features, atol=1e-6)


def test_text_embeddings_are_cached_and_templated(store, probe, scene_id):
    encoder = RecordingEncoder(probe)
    service = SelectionService(store, encoder, prompt_template="a photo of a {}")
    service.begin_scene(scene_id, ["chair", "tissue-paper"], ["blue"])
    service.begin_scene(scene_id, ["chair", "tissue-paper"], ["blue"])
    assert encoder.text_calls == [["a photo of a chair", "a photo of a tissue paper"], ["a photo of a blue"]]
    # Neither entropy prompt has a colour word: both probe embeddings are zero, cosines [0, 0], H = ln 2.
    service.add_views(scene_id, [view(1, 0)], probe.encode_images(crop("red")[None]))
    (sel,) = service.finalize_scene(scene_id, [geometry(1)])
    assert sel.entropy == pytest.approx(math.log(2.0), rel=1e-6)
    assert sel.label == "blue" and sel.label_score == 0.0
    with pytest.raises(ValueError, match="exactly one"):
        SelectionService(store, probe, prompt_template="a photo")


def test_abandoned_scenes_are_dropped_when_another_begins(store, probe, scene_id):
    service = SelectionService(store, probe, idle_scene_ttl_s=0.05)
    service.begin_scene(scene_id, [], [])
    time.sleep(0.1)
    service.begin_scene(scene_id + "-next", [], [])
    assert service.active_scenes() == [scene_id + "-next"]
    with pytest.raises(Conflict):
        service.add_views(scene_id, [view(1, 0)], probe.encode_images(crop("red")[None]))
