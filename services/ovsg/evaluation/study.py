"""The paper's Studies 1-3 on per-view features: how well single views, the best view and every
multi-view fusion or selection strategy classify objects.

* Study 1, per-object classification accuracy (supplement, "Per-Object Classification Accuracy"):
  1/N Σ_i 1/V_i Σ_j c_ij, with c_ij = 1 when view j of object i alone predicts its class.
* Study 2, upper bound: an object is correct if any of its views predicts its class.
* Studies 2 and 3, strategies: each object's feature is fused or selected from its views by
  ``ovsg.core.strategies`` (the code selection runs) and labelled as selection labels it;
  the accuracy is the fraction of objects whose label is their class.

A view or object predicts the label prompt with the highest cosine (ties: the earlier label);
labels and ground-truth classes are compared by name (``protocols.normalise_label``). Entropy
and peak score of a view are those selection computes (``ovsg.core.entropy``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..common.interfaces import ViewRef
from ..core.entropy import cosine, l2_normalise, view_stats
from ..core.strategies import SceneAccumulator, ViewBatch
from .protocols import normalise_label
from .replica_gt import GroundTruth

# The strategies in the order of the paper's tables (Study 2: mean, mode; Study 3: the rest), with
# the paper's symbols in ASCII (x̄ does not align in a terminal table).
STRATEGY_TITLES: dict[str, str] = {
    "mean": "mean (x)",
    "mode": "mode",
    "entropy_weighted_mean": "entropy-weighted mean (x_H)",
    "score_weighted_mean": "score-weighted mean (x_S)",
    "min_entropy": "min entropy (x_min(H))",
    "max_score": "max score (x_max(S))",
}


@dataclass(frozen=True)
class PromptEmbeddings:
    labels: list[str]
    label_embeddings: np.ndarray  # (L, D)
    entropy_embeddings: np.ndarray  # (P, D)
    logit_scale: float


@dataclass(frozen=True)
class ObjectResult:
    object_id: int
    gt_class: str
    n_views: int
    view_accuracy: float  # fraction of its views that predict gt_class
    any_view_correct: bool
    labels: dict[str, str]  # strategy -> the object's label


@dataclass(frozen=True)
class StudyScores:
    view_accuracy: float  # Study 1
    upper_bound: float  # Study 2
    strategies: dict[str, float]  # object classification accuracy per strategy
    objects: list[ObjectResult]

    @property
    def n_views(self) -> int:
        return sum(o.n_views for o in self.objects)

    def to_dict(self) -> dict:
        def finite(x: float) -> float | None:
            return None if math.isnan(x) else x

        return {
            "n_objects": len(self.objects),
            "n_views": self.n_views,
            "view_accuracy": finite(self.view_accuracy),
            "upper_bound": finite(self.upper_bound),
            "strategies": {name: finite(acc) for name, acc in self.strategies.items()},
            "objects": [asdict(o) for o in self.objects],
        }


@dataclass(frozen=True)
class GtAssignment:
    classes: dict[int, str]  # object id -> ground-truth class
    median_distance: float  # metres from an object point to its nearest vertex: ~0 if aligned


def object_gt_classes(points: np.ndarray, segment: np.ndarray, gt: GroundTruth) -> GtAssignment:
    """Each object's ground-truth class: the majority class of the nearest ground-truth vertices of
    its points (ties: the class listed first). Points whose nearest vertex has no class do not
    vote; an object without a voting point is left out."""
    segment = np.asarray(segment, np.int64)
    inside = segment >= 0
    if not inside.any() or len(gt.xyz) == 0:
        return GtAssignment({}, float("nan"))
    distance, nearest = cKDTree(gt.xyz).query(np.asarray(points, np.float64)[inside])
    cls, seg = gt.class_index[nearest], segment[inside]
    votes, seg = cls[cls >= 0], seg[cls >= 0]
    k = len(gt.class_names)
    counts = np.bincount(seg * k + votes, minlength=(int(segment.max()) + 1) * k).reshape(-1, k)
    classes = {int(s): gt.class_names[int(counts[s].argmax())] for s in np.flatnonzero(counts.sum(axis=1))}
    return GtAssignment(classes, float(np.median(distance)))


def _object_label(selection_label: int | None, feature: np.ndarray, label_embeddings: np.ndarray) -> int:
    """As selection labels an object: the strategy's own label ("mode"), else the argmax cosine."""
    if selection_label is not None:
        return selection_label
    return int(cosine(feature[None], label_embeddings)[0].argmax())


@dataclass(frozen=True)
class ObjectChoice:
    view: ViewRef  # the view the strategy selected (a fused feature's thumbnail view)
    label: str


def object_choices(
    views: Sequence[ViewRef], features: np.ndarray, prompts: PromptEmbeddings, strategy: str
) -> dict[int, ObjectChoice]:
    """Each object's selected view and label under ``strategy``, as selection computes them (row i
    of ``features`` belongs to ``views[i]``): what the view budget must leave unchanged."""
    features = l2_normalise(np.asarray(features)).astype(np.float32)
    stats = view_stats(features, prompts.entropy_embeddings, prompts.logit_scale)
    view_label = cosine(features, prompts.label_embeddings).argmax(axis=1)
    accumulator = SceneAccumulator(strategy)
    accumulator.add(ViewBatch(views, features, stats.entropy, stats.max_score, view_label))
    out = {}
    for oid in sorted(accumulator.objects):
        sel = accumulator.result(oid)
        assert sel is not None
        index = _object_label(sel.label_index, sel.feature, prompts.label_embeddings)
        out[oid] = ObjectChoice(sel.view, prompts.labels[index])
    return out


def classification_study(
    views: Sequence[ViewRef],
    features: np.ndarray,
    object_classes: Mapping[int, str],
    prompts: PromptEmbeddings,
) -> StudyScores:
    """Scores of the views (row i of ``features`` belongs to ``views[i]``) of the objects that have
    a ground-truth class; views of other objects are ignored. NaN accuracies when no object is left."""
    keep = [i for i, v in enumerate(views) if v.object_id in object_classes]
    views = [views[i] for i in keep]
    # Unit rows as selection keeps them, so that means are means of directions.
    features = l2_normalise(np.asarray(features)[keep]).astype(np.float32)
    stats = view_stats(features, prompts.entropy_embeddings, prompts.logit_scale)
    view_label = cosine(features, prompts.label_embeddings).argmax(axis=1)
    names = [normalise_label(label) for label in prompts.labels]
    object_ids = np.array([v.object_id for v in views], np.int64)
    truth = np.array([normalise_label(object_classes[int(o)]) for o in object_ids], object)
    correct = np.array([names[int(p)] for p in view_label], object) == truth

    batch = ViewBatch(views, features, stats.entropy, stats.max_score, view_label)
    accumulators = {name: SceneAccumulator(name) for name in STRATEGY_TITLES}
    for acc in accumulators.values():
        acc.add(batch)

    objects = []
    for oid in sorted(set(object_ids.tolist())):
        mine = correct[object_ids == oid]
        labels = {}
        for name, acc in accumulators.items():
            sel = acc.result(oid)
            assert sel is not None  # every object here has a view
            index = _object_label(sel.label_index, sel.feature, prompts.label_embeddings)
            labels[name] = prompts.labels[index]
        gt_class = object_classes[oid]
        objects.append(ObjectResult(oid, gt_class, len(mine), float(mine.mean()), bool(mine.any()), labels))

    def share(values: Sequence[float]) -> float:
        return float(np.mean(values)) if len(values) else float("nan")

    def right(obj: ObjectResult, strategy: str) -> bool:
        return normalise_label(obj.labels[strategy]) == normalise_label(obj.gt_class)

    return StudyScores(
        view_accuracy=share([o.view_accuracy for o in objects]),
        upper_bound=share([o.any_view_correct for o in objects]),
        strategies={name: share([right(o, name) for o in objects]) for name in STRATEGY_TITLES},
        objects=objects,
    )
