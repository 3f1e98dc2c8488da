"""Ranking, labelling and the scene cache of the query service, on a real LocalStore and the probe
model (no servers)."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.common import artifacts, limits
from ovsg.common.errors import Conflict, InvalidInput, NotFound, OvsgError
from ovsg.common.schemas import ObjectNode, SceneRecord, SceneStatus
from ovsg.common.store import LocalStore
from ovsg.encoder.probe import ProbeColorModel
from ovsg.query.scene_cache import SceneCache
from ovsg.query.scope import Caller
from ovsg.query.search import best_labels, build_searcher, rank


def unit_rows(*rows: list[float]) -> np.ndarray:
    m = np.array(rows, dtype=np.float32)
    norms = np.linalg.norm(m, axis=1, keepdims=True)
    return np.divide(m, norms, out=np.zeros_like(m), where=norms > 0)


def test_rank_orders_by_cosine_and_keeps_row_order_on_ties() -> None:
    features = unit_rows([1, 0], [0, 1], [1, 1], [0, 0], [0, 1])
    ranked = rank(features, unit_rows([0, 1])[0], top_k=3)
    assert [row for row, _ in ranked] == [1, 4, 2]
    assert [score for _, score in ranked] == pytest.approx([1.0, 1.0, np.sqrt(0.5)])
    assert len(rank(features, unit_rows([1, 0])[0], top_k=100)) == 5
    assert rank(features, np.zeros(2, np.float32), top_k=5) == [(i, 0.0) for i in range(5)]


def test_best_labels_is_the_argmax_cosine() -> None:
    features = unit_rows([1, 0.2], [0.1, 1], [0, 0])
    labels = unit_rows([0, 1], [1, 0])
    best, scores = best_labels(features, labels)
    assert best.tolist() == [1, 0, 0]
    assert scores[:2] == pytest.approx([1 / np.sqrt(1.04), 1 / np.sqrt(1.01)]) and scores[2] == 0


def node(oid: int) -> ObjectNode:
    return ObjectNode(id=oid, label="", label_score=0.0, n_points=1, centroid=[0, 0, 0], aabb_min=[0, 0, 0],
                      aabb_max=[0, 0, 0], best_view=None, entropy=None)  # fmt: skip


def put_ready_scene(
    store: LocalStore, scene_id: str, features: np.ndarray, ids: list[int] | None = None
) -> None:
    ids = list(range(len(features))) if ids is None else ids
    store.put_scene(SceneRecord(id=scene_id, status=SceneStatus.running))
    store.put_artifacts(scene_id, {artifacts.OBJECTS: artifacts.encode_objects([node(i) for i in ids]),
                                   artifacts.FEATURES: artifacts.encode_matrix(features)})  # fmt: skip
    store.update_scene(scene_id, status=SceneStatus.ready)


@pytest.fixture
def store(tmp_path) -> LocalStore:
    return LocalStore(tmp_path)


def test_cache_keeps_a_scene_until_the_store_announces_a_change(store: LocalStore) -> None:
    put_ready_scene(store, "a", unit_rows([1, 0], [0, 1]))
    cache = SceneCache(store)
    first = cache.get("a", None)
    assert cache.get("a", None) is first  # served from memory
    store.put_artifacts("a", {artifacts.FEATURES: artifacts.encode_matrix(unit_rows([0, 1], [1, 0]))})
    again = cache.get("a", None)  # any write of the scene drops it
    assert again is not first and again.features[0].tolist() == [0.0, 1.0]
    assert len(cache) == 1
    store.delete_scene("a")
    assert len(cache) == 0
    with pytest.raises(NotFound):
        cache.get("a", None)


def test_without_a_live_feed_the_cache_checks_the_record_per_lookup(store: LocalStore) -> None:
    put_ready_scene(store, "a", unit_rows([1, 0], [0, 1]))
    cache = SceneCache(store)
    store.changes().live = False  # e.g. Redis reconnecting: no promise that changes arrive
    first = cache.get("a", None)
    cache.invalidate = lambda scene_id: None  # type: ignore[method-assign]  # changes get lost
    store.update_scene("a", stats={"v": 2})
    again = cache.get("a", None)
    assert again is not first and again.record.stats == {"v": 2}
    assert cache.get("a", None) is again  # same record: still served from memory


def test_cache_evicts_the_least_recently_used_scene(store: LocalStore) -> None:
    for scene_id in "abc":
        put_ready_scene(store, scene_id, unit_rows([1, 0]))
    cache = SceneCache(store, max_scenes=2)
    a = cache.get("a", None)
    cache.get("b", None)
    assert cache.get("a", None) is a  # a is now the most recent
    cache.get("c", None)  # evicts b
    assert len(cache) == 2 and cache.get("a", None) is a


def test_cache_refuses_scenes_that_are_not_ready_or_broken(store: LocalStore) -> None:
    cache = SceneCache(store)
    with pytest.raises(NotFound):
        cache.get("missing", None)
    store.put_scene(SceneRecord(id="q"))
    with pytest.raises(Conflict, match="queued"):
        cache.get("q", None)
    store.update_scene("q", status=SceneStatus.ready)  # ready, but no artifacts: a server-side fault
    with pytest.raises(OvsgError, match="artifact objects.json is missing") as err:
        cache.get("q", None)
    assert err.value.http_status == 500
    put_ready_scene(store, "m", unit_rows([1, 0], [0, 1]), ids=[5])
    with pytest.raises(OvsgError, match="does not match 1 objects"):
        cache.get("m", None)


def test_the_edge_limits_refuse_bad_queries() -> None:
    for text, top_k in [("", 5), ("   ", 5), ("red", 0), ("red", 1001), ("x" * 2001, 5)]:
        with pytest.raises(InvalidInput):
            limits.check_top_k(top_k)
            limits.check_text(text)
    assert limits.check_text("x" * limits.MAX_TEXT_CHARS) and limits.check_top_k(limits.MAX_TOP_K)


def test_searcher_ranks_and_labels_with_the_encoder(store: LocalStore) -> None:
    model = ProbeColorModel()
    put_ready_scene(store, "s", model.encode_texts(["green", "red", "blue"]), ids=[10, 20, 30])
    searcher = build_searcher(store, model)
    hits = searcher.search("s", "something red", 2, caller=Caller())
    assert [h.object.id for h in hits] == [20, 10] and hits[0].score == pytest.approx(1.0)
    labels = searcher.label("s", ["@probe"], caller=Caller())
    assert {oid: label for oid, (label, _) in labels.items()} == {10: "green", 20: "red", 30: "blue"}
    assert [score for _, score in labels.values()] == pytest.approx([1.0, 1.0, 1.0])
    with pytest.raises(InvalidInput):
        searcher.label("s", ["  ", ""], caller=Caller())

    put_ready_scene(store, "empty", np.zeros((0, 8), np.float32))
    assert searcher.search("empty", "red", 5, caller=Caller()) == []
    assert searcher.label("empty", ["red"], caller=Caller()) == {}
    put_ready_scene(store, "other-model", unit_rows([1, 0, 0, 0]))
    with pytest.raises(Conflict, match="4-d features but the encoder gives 8-d"):
        searcher.search("other-model", "red", 5, caller=Caller())
