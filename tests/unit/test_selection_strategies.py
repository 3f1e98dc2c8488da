"""Each selection strategy on hand-made views with known answers; ties and batch boundaries."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.common.errors import InvalidInput
from ovsg.common.interfaces import ViewRef
from ovsg.core.strategies import STRATEGIES, SceneAccumulator, ViewBatch, check_strategy

E = np.eye(4)


def make_batch(rows: list[tuple]) -> ViewBatch:
    """rows: (object_id, frame, entropy, score, feature, label)."""
    views = [ViewRef(obj, frame, (float(frame), 0.0, frame + 10.0, 10.0)) for obj, frame, *_ in rows]
    return ViewBatch(
        views=views,
        features=np.array([r[4] for r in rows], dtype=np.float32),
        entropy=np.array([r[2] for r in rows], dtype=np.float32),
        max_score=np.array([r[3] for r in rows], dtype=np.float32),
        label_index=np.array([r[5] for r in rows], dtype=np.int64),
    )


def select(strategy: str, rows: list[tuple], batch_sizes: list[int] | None = None) -> SceneAccumulator:
    acc = SceneAccumulator(strategy)
    sizes = batch_sizes or [len(rows)]
    start = 0
    for size in sizes:
        acc.add(make_batch(rows[start : start + size]))
        start += size
    assert start == len(rows)
    return acc


# object 1: four views; object 2: one view.
ROWS = [
    (1, 10, 2.0, 0.3, E[0], 0),
    (1, 11, 1.0, 0.4, E[1], 1),
    (2, 12, 0.5, 0.9, E[3], 3),
    (1, 13, 3.0, 0.8, E[2], 1),
    (1, 14, 1.5, 0.2, E[1] + E[2], 2),
]


def test_min_entropy_keeps_the_lowest_entropy_view():
    acc = select("min_entropy", ROWS)
    sel = acc.result(1)
    assert sel.view.frame == 11 and sel.entropy == 1.0 and sel.n_views == 4
    np.testing.assert_array_equal(sel.feature, E[1])
    assert acc.result(2).view.frame == 12
    assert acc.result(99) is None


def test_max_score_keeps_the_highest_peak():
    sel = select("max_score", ROWS).result(1)
    assert sel.view.frame == 13 and sel.entropy == 3.0
    np.testing.assert_array_equal(sel.feature, E[2])
    assert sel.extra["max_score"] == pytest.approx(0.8)


def test_mean_averages_and_keeps_the_lowest_entropy_thumbnail():
    sel = select("mean", ROWS).result(1)
    np.testing.assert_allclose(sel.feature, (E[0] + E[1] + E[2] + E[1] + E[2]) / 4)
    assert sel.view.frame == 11 and sel.entropy == 1.0 and sel.n_views == 4


def test_entropy_weighted_mean_uses_the_entropy_as_weight():
    sel = select("entropy_weighted_mean", ROWS).result(1)
    expected = (2.0 * E[0] + 1.0 * E[1] + 3.0 * E[2] + 1.5 * (E[1] + E[2])) / (2.0 + 1.0 + 3.0 + 1.5)
    np.testing.assert_allclose(sel.feature, expected, rtol=1e-6)
    assert sel.view.frame == 11


def test_entropy_weighted_mean_with_all_zero_entropies_is_the_plain_mean():
    rows = [(1, 1, 0.0, 1.0, E[0], 0), (1, 2, 0.0, 1.0, E[1], 1)]
    np.testing.assert_allclose(select("entropy_weighted_mean", rows).result(1).feature, (E[0] + E[1]) / 2)


def test_score_weighted_mean_uses_the_peak_score_as_weight():
    sel = select("score_weighted_mean", ROWS).result(1)
    expected = (0.3 * E[0] + 0.4 * E[1] + 0.8 * E[2] + 0.2 * (E[1] + E[2])) / (0.3 + 0.4 + 0.8 + 0.2)
    np.testing.assert_allclose(sel.feature, expected, rtol=1e-6)


def test_mode_takes_the_majority_label_and_the_mean_of_its_voters():
    sel = select("mode", ROWS).result(1)
    assert sel.label_index == 1 and sel.extra["mode_votes"] == 2.0 and sel.n_views == 4
    np.testing.assert_allclose(sel.feature, (E[1] + E[2]) / 2)
    assert sel.view.frame == 11  # the lower-entropy of the two voters


def test_mode_tie_goes_to_the_earlier_label():
    rows = [(1, 1, 1.0, 0.5, E[0], 5), (1, 2, 1.0, 0.5, E[1], 2), (1, 3, 0.1, 0.5, E[2], 7)]
    # Three labels with one vote each: label 2 wins whatever the arrival order.
    for order in ([0, 1, 2], [2, 1, 0], [1, 2, 0]):
        sel = select("mode", [rows[i] for i in order]).result(1)
        assert sel.label_index == 2 and sel.view.frame == 2


@pytest.mark.parametrize("strategy", ["min_entropy", "mean"])
def test_entropy_ties_are_broken_by_frame_then_bbox(strategy):
    rows = [(1, 7, 1.0, 0.5, E[0], 0), (1, 3, 1.0, 0.5, E[1], 0), (1, 5, 1.0, 0.5, E[2], 0)]
    for order in ([0, 1, 2], [2, 1, 0], [1, 0, 2]):
        sel = select(strategy, [rows[i] for i in order]).result(1)
        assert sel.view.frame == 3
        if strategy == "min_entropy":
            np.testing.assert_array_equal(sel.feature, E[1])
    # Same frame, same entropy: the smaller bbox wins.
    acc = SceneAccumulator("min_entropy")
    feats = np.array([E[0], E[1]], dtype=np.float32)
    views = [ViewRef(1, 4, (5.0, 0.0, 9.0, 9.0)), ViewRef(1, 4, (2.0, 0.0, 9.0, 9.0))]
    acc.add(ViewBatch(views, feats, np.ones(2, np.float32), np.ones(2, np.float32)))
    assert acc.result(1).view.bbox == (2.0, 0.0, 9.0, 9.0)


def test_a_full_tie_keeps_the_first_view():
    # The same view sent twice (a retried call): the later copy does not replace the kept one.
    rows = [(1, 4, 1.0, 0.5, E[0], 0), (1, 4, 1.0, 0.5, E[1], 0)]
    for strategy in ("min_entropy", "max_score"):
        np.testing.assert_array_equal(select(strategy, rows, [1, 1]).result(1).feature, E[0])


def test_max_score_ties_are_broken_by_frame():
    rows = [(1, 9, 1.0, 0.7, E[0], 0), (1, 4, 2.0, 0.7, E[1], 0)]
    for order in ([0, 1], [1, 0]):
        assert select("max_score", [rows[i] for i in order]).result(1).view.frame == 4


def random_rows(n: int, seed: int) -> list[tuple]:
    rng = np.random.default_rng(seed)
    # A view is one (object, frame) pair: the same pair would be the same crop and feature.
    pairs = rng.permutation(6 * 40)[:n]
    objects, frames, labels = pairs // 40, pairs % 40, rng.integers(0, 3, n)
    # Few distinct entropy and score values so that ties happen often.
    entropies, scores = rng.integers(0, 4, n).astype(float), rng.integers(1, 4, n) / 4
    feats = rng.normal(size=(n, 16))
    return [
        (int(objects[i]), int(frames[i]), entropies[i], scores[i], feats[i], int(labels[i])) for i in range(n)
    ]


@pytest.mark.parametrize("strategy", sorted(STRATEGIES))
def test_result_does_not_depend_on_batch_boundaries_or_order(strategy):
    rows = random_rows(200, seed=3)
    whole = select(strategy, rows)
    split = select(strategy, rows, [1, 17, 50, 3, 129])
    rng = np.random.default_rng(4)
    shuffled = select(strategy, [rows[i] for i in rng.permutation(len(rows))], [64, 64, 72])
    for object_id in whole.objects:
        a, b, c = whole.result(object_id), split.result(object_id), shuffled.result(object_id)
        # Same order, other batches: the same bits.
        assert np.array_equal(a.feature, b.feature)
        assert (a.view, a.entropy, a.n_views, a.label_index, a.extra) == (
            b.view, b.entropy, b.n_views, b.label_index, b.extra
        )  # fmt: skip
        # Another order: the same views; sums differ at most in the last bits.
        np.testing.assert_allclose(a.feature, c.feature, rtol=1e-12, atol=1e-12)
        assert (a.view, a.entropy, a.n_views, a.label_index) == (c.view, c.entropy, c.n_views, c.label_index)


def test_kept_features_are_copies_not_views_of_the_batch():
    # Holding a slice of the caller's batch would keep whole batches alive (and see later writes).
    batch = make_batch([(1, 1, 1.0, 0.5, E[0], 0)])
    acc = SceneAccumulator("min_entropy")
    acc.add(batch)
    batch.features[:] = 7.0
    np.testing.assert_array_equal(acc.result(1).feature, E[0])


def test_strategy_names():
    assert check_strategy("") == "min_entropy"
    assert check_strategy("mode") == "mode"
    with pytest.raises(InvalidInput, match="unknown selection strategy"):
        check_strategy("median")
    assert set(STRATEGIES) == {
        "min_entropy", "max_score", "mean", "entropy_weighted_mean", "score_weighted_mean", "mode"
    }  # fmt: skip


def test_scene_params_accept_exactly_the_implemented_strategies() -> None:
    from typing import get_args

    import pydantic

    from ovsg.common.schemas import SceneParams, SelectionStrategy
    from ovsg.core.strategies import STRATEGIES

    assert set(get_args(SelectionStrategy)) == set(STRATEGIES)
    with pytest.raises(pydantic.ValidationError):
        SceneParams(selection="median")
