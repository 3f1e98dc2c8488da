"""Per-object multi-view feature fusion and selection strategies (paper, Fig. "feature fusion").

Every strategy is an incremental accumulator: views arrive in batches, in any number of calls, and
each object keeps O(dim) state (``mode``: O(dim) per label that got a vote), never its views.

Ranking ties are broken by (frame, bbox), so the kept view does not depend on arrival order or
batch boundaries. Sums are accumulated row by row in float64, so a given arrival order gives the
same bits however it is batched (another order differs only in the last float64 bits).
"""

from __future__ import annotations

import abc
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..common.errors import InvalidInput
from ..common.interfaces import ViewRef

DEFAULT_STRATEGY = "min_entropy"


@dataclass(frozen=True)
class ViewBatch:
    """Views with their features and per-view statistics (entropy.py), row i = views[i]."""

    views: Sequence[ViewRef]
    features: np.ndarray  # (N, D)
    entropy: np.ndarray  # (N,)
    max_score: np.ndarray  # (N,)
    label_index: np.ndarray | None = None  # (N,) argmax over the label prompts; only for "mode"


@dataclass
class ObjectSelection:
    feature: np.ndarray  # (D,), not normalised
    view: ViewRef  # the selected view, or the thumbnail view of a fused feature
    entropy: float  # of that view
    n_views: int
    label_index: int | None = None  # a strategy that decides the label itself ("mode")
    extra: dict[str, float] = field(default_factory=dict)


Rank = tuple[float, int, tuple[float, ...]]


def _rank(value: float, view: ViewRef) -> Rank:
    return (float(value), view.frame, tuple(view.bbox))


class _Best:
    """The view with the smallest rank seen so far (strictly smaller replaces)."""

    def __init__(self) -> None:
        self.rank: Rank | None = None
        self.view: ViewRef | None = None
        self.entropy = 0.0
        self.score = 0.0
        self.feature: np.ndarray | None = None

    def offer(
        self, rank: Rank, view: ViewRef, entropy: float, score: float, feature: np.ndarray | None
    ) -> None:
        if self.rank is None or rank < self.rank:
            self.rank, self.view, self.entropy, self.score = rank, view, entropy, score
            self.feature = None if feature is None else np.array(feature, copy=True)


class ObjectAccumulator(abc.ABC):
    def __init__(self) -> None:
        self.n_views = 0

    def add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        self.n_views += 1
        self._add(view, feature, entropy, score, label)

    @abc.abstractmethod
    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None: ...

    @abc.abstractmethod
    def result(self) -> ObjectSelection: ...


class MinEntropy(ObjectAccumulator):
    """x_min(H): the feature of the view with the lowest entropy (the paper's method)."""

    def __init__(self) -> None:
        super().__init__()
        self.best = _Best()

    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        self.best.offer(_rank(entropy, view), view, entropy, score, feature)

    def result(self) -> ObjectSelection:
        b = self.best
        assert b.feature is not None and b.view is not None
        return ObjectSelection(b.feature, b.view, b.entropy, self.n_views)


class MaxScore(ObjectAccumulator):
    """x_max(S): the feature of the view whose inter-concept distribution has the highest peak."""

    def __init__(self) -> None:
        super().__init__()
        self.best = _Best()

    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        self.best.offer(_rank(-score, view), view, entropy, score, feature)

    def result(self) -> ObjectSelection:
        b = self.best
        assert b.feature is not None and b.view is not None
        return ObjectSelection(b.feature, b.view, b.entropy, self.n_views, extra={"max_score": b.score})


class Mean(ObjectAccumulator):
    """x̄: the mean feature; the lowest-entropy view is kept as the thumbnail."""

    def __init__(self) -> None:
        super().__init__()
        self.sum: np.ndarray | None = None
        self.thumbnail = _Best()

    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        row = np.asarray(feature, dtype=np.float64)
        self.sum = row.copy() if self.sum is None else self.sum + row
        self.thumbnail.offer(_rank(entropy, view), view, entropy, score, None)

    def _feature(self) -> np.ndarray:
        assert self.sum is not None
        return self.sum / self.n_views

    def result(self) -> ObjectSelection:
        t = self.thumbnail
        assert t.view is not None
        return ObjectSelection(self._feature(), t.view, t.entropy, self.n_views)


class WeightedMean(Mean):
    """Σ w_i x_i / Σ w_i with w from the view's entropy or score. When every weight is 0 the
    weighted mean is 0/0; it is then the plain mean (all views weigh the same)."""

    def __init__(self, weight: Callable[[float, float], float]) -> None:
        super().__init__()
        self.weight = weight
        self.weighted_sum: np.ndarray | None = None
        self.weight_total = 0.0

    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        super()._add(view, feature, entropy, score, label)
        w = self.weight(entropy, score)
        row = w * np.asarray(feature, dtype=np.float64)
        self.weighted_sum = row if self.weighted_sum is None else self.weighted_sum + row
        self.weight_total += w

    def _feature(self) -> np.ndarray:
        if self.weight_total > 0:
            assert self.weighted_sum is not None
            return self.weighted_sum / self.weight_total
        return super()._feature()


class Mode(ObjectAccumulator):
    """Mode of the per-view argmax labels; the feature is the mean of the views voting for it.

    Ties between labels with equally many votes go to the one earlier in the label list.
    """

    def __init__(self) -> None:
        super().__init__()
        self.votes: dict[int, Mean] = {}

    def _add(self, view: ViewRef, feature: np.ndarray, entropy: float, score: float, label: int) -> None:
        self.votes.setdefault(label, Mean()).add(view, feature, entropy, score, label)

    def result(self) -> ObjectSelection:
        label, voters = min(self.votes.items(), key=lambda kv: (-kv[1].n_views, kv[0]))
        fused = voters.result()
        votes = {"mode_votes": float(voters.n_views)}
        return ObjectSelection(fused.feature, fused.view, fused.entropy, self.n_views, label, votes)


# The paper: "x̄_H is a weighted average where the weights are the entropy values". That is
# unambiguous, so w = H literally (it gives uncertain views more weight; the paper found this
# strategy no better than the plain mean, which w = H, nearly constant for long lists, explains).
STRATEGIES: dict[str, Callable[[], ObjectAccumulator]] = {
    "min_entropy": MinEntropy,
    "max_score": MaxScore,
    "mean": Mean,
    "entropy_weighted_mean": lambda: WeightedMean(lambda entropy, score: entropy),
    "score_weighted_mean": lambda: WeightedMean(lambda entropy, score: score),
    "mode": Mode,
}
NEEDS_LABELS = frozenset({"mode"})


def check_strategy(name: str) -> str:
    """The strategy's canonical name ('' is the default); InvalidInput for an unknown one."""
    name = name or DEFAULT_STRATEGY
    if name not in STRATEGIES:
        raise InvalidInput(f"unknown selection strategy {name!r}; known: {', '.join(STRATEGIES)}")
    return name


class SceneAccumulator:
    """The accumulators of every object of one scene (not thread-safe: the service locks)."""

    def __init__(self, strategy: str) -> None:
        self.strategy = check_strategy(strategy)
        self._make = STRATEGIES[self.strategy]
        self.objects: dict[int, ObjectAccumulator] = {}

    @property
    def needs_labels(self) -> bool:
        return self.strategy in NEEDS_LABELS

    def add(self, batch: ViewBatch) -> None:
        labels = batch.label_index
        if self.needs_labels and labels is None:
            raise ValueError(f"strategy {self.strategy!r} needs per-view label indices")
        for i, view in enumerate(batch.views):
            acc = self.objects.get(view.object_id)
            if acc is None:
                acc = self.objects[view.object_id] = self._make()
            label = int(labels[i]) if labels is not None else -1
            acc.add(view, batch.features[i], float(batch.entropy[i]), float(batch.max_score[i]), label)

    def result(self, object_id: int) -> ObjectSelection | None:
        acc = self.objects.get(object_id)
        return None if acc is None else acc.result()
