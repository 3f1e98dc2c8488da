"""Evaluation protocols: how predicted labels reach the ground-truth points and which classes count.

* ``paper``: each ground-truth point takes the label of its nearest predicted point; every class
  that occurs (in the ground truth or the prediction) counts; nothing is ignored.
* ``conceptgraphs``: per scene, nearest predicted point; only classes present in the scene's
  ground truth count; the background classes wall, floor, ceiling are ignored.
* ``hovsg``: all classes count; each ground-truth point takes the majority label of its k = 5
  nearest predicted points; wall, floor, ceiling, door, window and background are ignored.

"Ignored" classes: their ground-truth points are not evaluated and they are never counted.
Labels are compared by name after lower-casing and reading '-' and '_' as spaces ("tv-screen" is
"tv screen"). Predicted points of no segment, or of a segment without a label, are "no
prediction": a miss for the ground-truth class, a false positive for no class.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..common.errors import InvalidInput
from .metrics import SegmentationScores, confusion_matrix, segmentation_scores
from .replica_gt import GroundTruth


@dataclass(frozen=True)
class Protocol:
    name: str
    k: int  # nearest predicted points that vote for a ground-truth point's label
    ignored: frozenset[str]
    gt_classes_only: bool  # average only over classes present in the scene's ground truth


PROTOCOLS: dict[str, Protocol] = {
    "paper": Protocol("paper", 1, frozenset(), gt_classes_only=False),
    "conceptgraphs": Protocol(
        "conceptgraphs", 1, frozenset({"wall", "floor", "ceiling"}), gt_classes_only=True
    ),
    "hovsg": Protocol(
        "hovsg",
        5,
        frozenset({"wall", "floor", "ceiling", "door", "window", "background"}),
        gt_classes_only=False,
    ),
}


def normalise_label(name: str) -> str:
    return " ".join(re.sub(r"[-_]", " ", name.lower()).split())


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise InvalidInput(f"unknown protocol {name!r}; known: {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


def vote(neighbour_labels: np.ndarray) -> np.ndarray:
    """(N, k) label indices, nearest first -> (N,) majority; ties go to the nearer label."""
    votes = (neighbour_labels[:, :, None] == neighbour_labels[:, None, :]).sum(axis=2)
    return neighbour_labels[np.arange(len(neighbour_labels)), votes.argmax(axis=1)]


def evaluate(
    gt: GroundTruth,
    pred_xyz: np.ndarray,
    pred_segment: np.ndarray,
    segment_labels: Mapping[int, str],
    protocol: str | Protocol = "paper",
) -> SegmentationScores:
    """Scores of a labelled segmentation (points with segment ids, a label per segment)."""
    proto = get_protocol(protocol) if isinstance(protocol, str) else protocol
    # Work per class and per segment, then index per point: Replica meshes have ~10^6 vertices.
    gt_class_names = [normalise_label(n) for n in gt.class_names] + [""]  # index -1: no class
    evaluated = np.array([n != "" and n not in proto.ignored for n in gt_class_names])
    keep = evaluated[gt.class_index]
    gt_xyz, gt_class = gt.xyz[keep], gt.class_index[keep]

    segments, segment_of_point = np.unique(np.asarray(pred_segment, np.int64), return_inverse=True)
    labels = {int(seg): normalise_label(name) for seg, name in segment_labels.items()}
    segment_names = [labels.get(int(s), "") for s in segments]

    present_gt = {gt_class_names[i] for i in np.unique(gt_class)}
    names = sorted((present_gt | set(segment_names)) - {""})
    index = {name: i for i, name in enumerate(names)}
    none = len(names)
    gt_index = np.array([index.get(n, none) for n in gt_class_names], np.int64)[gt_class]
    segment_index = np.array([index.get(n, none) for n in segment_names] + [none], np.int64)
    pred_index = segment_index[segment_of_point.reshape(-1)]

    if len(pred_xyz) and len(gt_xyz):
        k = min(proto.k, len(pred_xyz))
        _, nearest = cKDTree(np.asarray(pred_xyz, np.float64)).query(gt_xyz, k=k)
        transferred = vote(pred_index[nearest.reshape(len(gt_xyz), k)])
    else:
        transferred = np.full(len(gt_index), none, np.int64)

    confusion = confusion_matrix(gt_index, transferred, len(names))
    counted = np.array([n not in proto.ignored for n in names], bool)
    if proto.gt_classes_only:
        counted &= confusion.sum(axis=1) > 0
    return segmentation_scores(confusion, names, counted)
