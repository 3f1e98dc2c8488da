"""mIOU, F-mIOU, mAcc (paper supplement eqs. 1-3) on hand-computed confusion matrices; protocols."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ovsg.common.errors import InvalidInput
from ovsg.evaluation.metrics import confusion_matrix, segmentation_scores
from ovsg.evaluation.protocols import evaluate, normalise_label, vote
from ovsg.evaluation.replica_gt import GroundTruth

# Rows: ground truth a, b, c, d; columns: predicted a, b, c, d, none.
CONFUSION = np.array(
    [
        [3, 1, 1, 0, 0],  # a: 5 points, 3 right, one taken for b, one for c
        [0, 2, 0, 0, 1],  # b: 3 points, 2 right, one without prediction
        [0, 0, 0, 0, 0],  # c: never in the ground truth, predicted once
        [0, 0, 0, 0, 0],  # d: nowhere
    ]
)
NAMES = ["a", "b", "c", "d"]


def test_confusion_matrix_counts_points():
    gt = np.array([0, 0, 0, 0, 0, 1, 1, 1])
    pred = np.array([0, 0, 0, 1, 2, 1, 1, 4])
    assert np.array_equal(confusion_matrix(gt, pred, 4), CONFUSION)
    with pytest.raises(ValueError, match="out of range"):
        confusion_matrix(np.array([4]), np.array([0]), 4)


def test_scores_by_hand():
    # a: IoU 3/5, precision 3/3; b: IoU 2/(2+1+1), precision 2/3; c: IoU 0, precision 0/1; d: not counted.
    s = segmentation_scores(CONFUSION, NAMES)
    assert [c.name for c in s.classes] == ["a", "b", "c"]
    assert s.miou == pytest.approx((0.6 + 0.5 + 0.0) / 3)
    assert s.fmiou == pytest.approx((5 * 0.6 + 3 * 0.5 + 0 * 0.0) / 8)
    assert s.macc == pytest.approx((1.0 + 2 / 3 + 0.0) / 3)
    assert s.n_points == 8
    a = s.classes[0]
    assert (a.tp, a.fp, a.fn, a.n_gt) == (3, 0, 2, 5)


def test_only_ground_truth_classes_counted():
    s = segmentation_scores(CONFUSION, NAMES, counted=CONFUSION.sum(axis=1) > 0)
    assert [c.name for c in s.classes] == ["a", "b"]
    assert s.miou == pytest.approx(0.55)
    assert s.fmiou == pytest.approx(4.5 / 8)
    assert s.macc == pytest.approx((1.0 + 2 / 3) / 2)


def test_never_predicted_class_has_precision_zero():
    confusion = np.array([[2, 0, 0], [0, 0, 3]])  # b is in the ground truth, never predicted
    s = segmentation_scores(confusion, ["a", "b"])
    assert s.macc == pytest.approx(0.5) and s.miou == pytest.approx(0.5) and s.fmiou == pytest.approx(2 / 5)


def test_nothing_counted_is_nan():
    s = segmentation_scores(np.zeros((2, 3), np.int64), ["a", "b"])
    assert math.isnan(s.miou) and math.isnan(s.fmiou) and math.isnan(s.macc)
    assert s.to_dict()["miou"] is None and s.to_dict()["n_classes"] == 0


def test_vote_majority_nearest_first_on_ties():
    labels = np.array([[1, 2, 2, 3, 3], [1, 1, 2, 2, 2], [4, 5, 6, 7, 8], [3, 3, 3, 3, 3]])
    assert vote(labels).tolist() == [2, 2, 4, 3]


def test_normalise_label():
    assert (
        normalise_label("TV-Screen")
        == normalise_label("tv_screen")
        == normalise_label(" tv  screen ")
        == "tv screen"
    )


def line_gt() -> tuple[GroundTruth, np.ndarray, np.ndarray, dict[int, str]]:
    """Four clusters 10 m apart: chair (4 points), wall (2), door (2), table (3) and one undefined point."""
    xs = [0.0, 0.1, 0.2, 0.3, 10.0, 10.1, 20.0, 20.1, 30.0, 30.1, 30.2, 40.0]
    names = ["chair", "wall", "door", "table"]
    classes = np.array([0, 0, 0, 0, 1, 1, 2, 2, 3, 3, 3, -1])
    xyz = np.array([[x, 0.0, 0.0] for x in xs])
    gt = GroundTruth(xyz, np.arange(len(xs)), classes, names)
    # Prediction at the same places: the last chair point belongs to a "sofa" segment, the table's
    # points to a "desk" segment and to no segment.
    segment = np.array([1, 1, 1, 2, 3, 3, 4, 4, 5, 5, -1, 6])
    labels = {1: "chair", 2: "sofa", 3: "wall", 4: "door", 5: "desk", 6: "lamp"}
    return gt, xyz.copy(), segment, labels


def test_paper_protocol_nearest_point_all_classes():
    gt, xyz, segment, labels = line_gt()
    s = evaluate(gt, xyz, segment, labels, "paper")
    per = {c.name: c for c in s.classes}
    # chair 3/4; sofa 0 (FP 1); wall 1; door 1; table 0 (2 desk + 1 none); desk 0 (FP 2). lamp: the
    # undefined point is not evaluated, so lamp never occurs.
    assert sorted(per) == ["chair", "desk", "door", "sofa", "table", "wall"]
    assert per["chair"].iou == pytest.approx(0.75) and per["chair"].precision == 1.0
    assert s.miou == pytest.approx((0.75 + 0 + 1 + 1 + 0 + 0) / 6)
    assert s.macc == pytest.approx((1 + 0 + 1 + 1 + 0 + 0) / 6)
    assert s.fmiou == pytest.approx((4 * 0.75 + 2 * 1 + 2 * 1 + 3 * 0) / 11)
    assert s.n_points == 11


def test_conceptgraphs_protocol_scene_classes_without_background():
    gt, xyz, segment, labels = line_gt()
    s = evaluate(gt, xyz, segment, labels, "conceptgraphs")
    assert [c.name for c in s.classes] == ["chair", "door", "table"]  # wall ignored, sofa/desk not in GT
    assert s.miou == pytest.approx((0.75 + 1 + 0) / 3)
    assert s.macc == pytest.approx((1 + 1 + 0) / 3)
    assert s.n_points == 9


def test_hovsg_protocol_votes_five_neighbours_and_ignores_structure():
    gt, xyz, segment, labels = line_gt()
    s = evaluate(gt, xyz, segment, labels, "hovsg")
    per = {c.name: c for c in s.classes}
    # Door and wall are ignored. The last chair point's 5 nearest: sofa, chair x3, wall: chair wins.
    # Table points: desk, desk, none and two points 10 m away; desk wins for all three.
    assert sorted(per) == ["chair", "desk", "table"]
    assert per["chair"].iou == 1.0
    assert per["table"].fn == 3 and per["desk"].fp == 3
    assert s.miou == pytest.approx(1 / 3) and s.n_points == 7


def test_empty_prediction_misses_everything():
    gt, _, _, _ = line_gt()
    s = evaluate(gt, np.zeros((0, 3)), np.zeros(0, np.int64), {}, "paper")
    assert s.miou == 0.0 and s.macc == 0.0 and s.n_points == 11


def test_unknown_protocol():
    gt, xyz, segment, labels = line_gt()
    with pytest.raises(InvalidInput, match="unknown protocol"):
        evaluate(gt, xyz, segment, labels, "scannet")
