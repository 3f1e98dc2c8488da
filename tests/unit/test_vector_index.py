"""The cross-scene vector index (FAISS IVF-Flat) on its own: exact while small, an inverted file
once trained, scene filters, replacement and removal of a scene's features."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.query.vector_index import VectorIndex


def scene_features(seed: int, n: int, dim: int = 16) -> np.ndarray:
    m = np.random.default_rng(seed).standard_normal((n, dim)).astype(np.float32)
    return m / np.linalg.norm(m, axis=1, keepdims=True)


def exact(scenes: dict[str, np.ndarray], query: np.ndarray, k: int) -> list[tuple[str, int, float]]:
    rows = [(s, r, float(f[r] @ query)) for s, f in scenes.items() for r in range(len(f))]
    return sorted(rows, key=lambda hit: -hit[2])[:k]


def test_small_index_is_exact_and_scores_are_the_cosines() -> None:
    scenes = {f"s{i}": scene_features(i, 30) for i in range(5)}
    index = VectorIndex(16)
    for scene_id, features in scenes.items():
        index.put_scene(scene_id, features, version=1.0)
    assert len(index) == 150 and index.lists == 1
    query = scene_features(99, 1)[0]
    hits = index.search(query, 7)
    assert [(h.scene_id, h.row) for h in hits] == [(s, r) for s, r, _ in exact(scenes, query, 7)]
    assert [h.score for h in hits] == pytest.approx([s for _, _, s in exact(scenes, query, 7)], abs=1e-6)
    assert {h.version for h in hits} == {1.0}


def test_a_filter_ranks_only_the_chosen_scenes() -> None:
    scenes = {f"s{i}": scene_features(i, 30) for i in range(5)}
    index = VectorIndex(16)
    for scene_id, features in scenes.items():
        index.put_scene(scene_id, features)
    query = scene_features(7, 1)[0]
    chosen = {"s1": scenes["s1"], "s3": scenes["s3"]}
    hits = index.search(query, 5, scenes=["s1", "s3", "unknown"])
    assert [(h.scene_id, h.row) for h in hits] == [(s, r) for s, r, _ in exact(chosen, query, 5)]
    assert index.search(query, 5, scenes=["unknown"]) == []
    assert len(index.search(query, 100, scenes=["s2"])) == 30  # no more than the scene has


def test_replacing_and_removing_a_scene() -> None:
    index = VectorIndex(16)
    index.put_scene("a", scene_features(1, 10), version=1.0)
    index.put_scene("b", scene_features(2, 10), version=1.0)
    new = scene_features(3, 4)
    index.put_scene("a", new, version=2.0)  # re-ingested: the old rows are gone
    assert len(index) == 14 and index.versions() == {"a": 2.0, "b": 1.0}
    top = index.search(new[2], 1)[0]
    assert (top.scene_id, top.row, top.version) == ("a", 2, 2.0)
    assert index.remove_scene("a") and not index.remove_scene("a")
    assert len(index) == 10 and {h.scene_id for h in index.search(new[2], 20)} == {"b"}
    index.put_scene("empty", np.zeros((0, 16), np.float32))
    assert "empty" in index.versions() and len(index) == 10
    with pytest.raises(ValueError, match="not \\(n, 16\\)"):
        index.put_scene("bad", np.zeros((3, 8), np.float32))


def test_trained_index_keeps_every_vector_and_finds_the_neighbours() -> None:
    """Past min_train the index trains an inverted file (and retrains as it doubles); vectors
    added before and after training are all still there, removals included."""
    rng = np.random.default_rng(0)
    centres = scene_features(100, 40, dim=32)
    scenes = {}
    index = VectorIndex(32, min_train=500)
    for i in range(30):  # 30 scenes x 100 objects around 40 centres
        cats = rng.integers(0, 40, 100)
        noisy = centres[cats] + 0.3 * rng.standard_normal((100, 32)).astype(np.float32) / np.sqrt(32)
        scenes[f"s{i}"] = (noisy / np.linalg.norm(noisy, axis=1, keepdims=True)).astype(np.float32)
        index.put_scene(f"s{i}", scenes[f"s{i}"])
    assert len(index) == 3000 and index.lists > 1
    index.remove_scene("s4")
    del scenes["s4"]
    assert len(index) == 2900
    recalls = []
    for q in range(20):
        query = scenes[f"s{q + 5}"][q]
        want = {(s, r) for s, r, _ in exact(scenes, query, 10)}
        got = index.search(query, 10)
        recalls.append(len(want & {(h.scene_id, h.row) for h in got}) / 10)
        assert got[0].score == pytest.approx(1.0, abs=1e-5)  # the object itself
    assert np.mean(recalls) >= 0.95
    # A filter to one scene is exact within it, however few of its rows each list holds.
    query = scenes["s7"][0]
    hits = index.search(query, 10, scenes=["s7"])
    assert [(h.scene_id, h.row) for h in hits] == [
        (s, r) for s, r, _ in exact({"s7": scenes["s7"]}, query, 10)
    ]

    # A rebuild from the store adds every scene in one call and trains once, on all of them.
    rebuilt = VectorIndex(32, min_train=500)
    rebuilt.put_scenes([(scene_id, features, 1.0) for scene_id, features in scenes.items()])
    assert len(rebuilt) == 2900 and rebuilt.lists == round(2 * np.sqrt(2900))
    query = scenes["s9"][3]
    want = {(s, r) for s, r, _ in exact(scenes, query, 10)}
    assert len(want & {(h.scene_id, h.row) for h in rebuilt.search(query, 10)}) >= 9
