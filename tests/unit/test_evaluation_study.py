"""The studies on hand-made per-view features whose answers are worked out in the comments.

Labels red, green, blue have the unit axes as text embeddings and are also the entropy prompts;
logit scale 10, so a view's distribution is softmax(10 * feature) and its entropy and peak
score follow from the feature alone.
"""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from ovsg.common.interfaces import ViewRef
from ovsg.core.strategies import STRATEGIES
from ovsg.evaluation import cli as evaluation_cli
from ovsg.evaluation.replica_gt import GroundTruth
from ovsg.evaluation.study import STRATEGY_TITLES, PromptEmbeddings, classification_study, object_gt_classes
from ovsg.evaluation.study_cli import format_table, run_title
from ovsg.evaluation.views import gt_segments

LABELS = ["red", "green", "blue"]
PROMPTS = PromptEmbeddings(LABELS, np.eye(3), np.eye(3), logit_scale=10.0)

RED_SURE = [1.0, 0.0, 0.0]  # p ~ (1, 0, 0): H 0.001, S 0.9999
GREEN = [0.3, 0.9, 0.3]  # p ~ (.002, .995, .002): H 0.034
GREEN_UNSURE = [0.62, 0.66, -0.42]  # p ~ (.40, .60, 0): H 0.674, S 0.599
BLUE_PEAKED = [0.5214, 0.5214, 0.6754]  # p ~ (.15, .15, .70): H 0.819 (more), S 0.700 (more)

VIEWS = [  # (object, feature)
    # object 0, class red: one sure red view, three green ones. Every fusion of the four is green
    # (the green rows dominate the mean, their entropy the H weights, their votes the mode); the
    # lowest entropy and the highest score are both the red view.
    (0, RED_SURE),
    (0, GREEN),
    (0, GREEN),
    (0, GREEN),
    # object 1, class green: the green view has the lower entropy but the blue one the higher
    # peak score; means and weighted means lean green, the mode is a 1:1 tie that goes to the
    # earlier label, green.
    (1, GREEN_UNSURE),
    (1, BLUE_PEAKED),
    # object 2, class blue: its only view says red.
    (2, RED_SURE),
    # object 3 has no ground-truth class: ignored.
    (3, GREEN),
]
CLASSES = {0: "Red", 1: "green", 2: "blue"}  # compared by normalised name


def _study():
    views = [ViewRef(oid, frame, (0.0, 0.0, 10.0, 10.0)) for frame, (oid, _) in enumerate(VIEWS)]
    features = np.array([f for _, f in VIEWS]) * 3.0  # any length: rows are normalised
    return classification_study(views, features, CLASSES, PROMPTS)


def test_every_selection_strategy_is_studied() -> None:
    assert set(STRATEGY_TITLES) == set(STRATEGIES)


def test_study_accuracies_match_the_worked_answers() -> None:
    scores = _study()
    assert [o.object_id for o in scores.objects] == [0, 1, 2] and scores.n_views == 7
    # Study 1: per object the share of right views (1/4, 1/2, 0), averaged over objects.
    assert scores.view_accuracy == pytest.approx((0.25 + 0.5 + 0.0) / 3)
    assert scores.upper_bound == pytest.approx(2 / 3)  # objects 0 and 1 have a right view
    third, two_thirds = pytest.approx(1 / 3), pytest.approx(2 / 3)
    assert scores.strategies == {
        "mean": third,  # object 1 only
        "mode": third,
        "entropy_weighted_mean": third,
        "score_weighted_mean": third,
        "min_entropy": two_thirds,  # objects 0 and 1
        "max_score": third,  # object 0 only
    }
    labels = {o.object_id: o.labels for o in scores.objects}
    assert labels[0] == {**dict.fromkeys(STRATEGIES, "green"), "min_entropy": "red", "max_score": "red"}
    assert labels[1] == {**dict.fromkeys(STRATEGIES, "green"), "max_score": "blue"}
    assert set(labels[2].values()) == {"red"}
    assert [o.any_view_correct for o in scores.objects] == [True, True, False]


def test_study_without_objects_is_nan_and_serialises_as_null() -> None:
    views = [ViewRef(3, 0, (0.0, 0.0, 1.0, 1.0))]
    scores = classification_study(views, np.array([GREEN]), {}, PROMPTS)
    assert math.isnan(scores.view_accuracy) and scores.objects == []
    data = scores.to_dict()
    assert data["upper_bound"] is None and data["strategies"]["mean"] is None and data["n_views"] == 0


def _ground_truth() -> GroundTruth:
    # Vertices on the x axis at 0, 1, 2, 3: chair, table, table, no class (no face).
    xyz = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    return GroundTruth(xyz, np.array([10, 11, 12, -1]), np.array([0, 1, 1, -1]), ["chair", "table"])


def test_object_class_is_the_majority_of_the_nearest_vertices() -> None:
    points = np.array([[0.1, 0, 0], [-0.1, 0, 0], [0.9, 0, 0], [1.1, 0, 0], [2.2, 0, 0], [0.2, 0, 0],
                       [1.2, 0, 0], [2.9, 0, 0], [1.0, 0.1, 0]])  # fmt: skip
    segment = np.array([0, 0, 0, 1, 1, 2, 2, 3, -1])
    # 0: chair 2 : table 1; 1: table; 2: a 1:1 tie goes to the class listed first (chair);
    # 3: its only point is nearest the classless vertex, so it has no class; -1 is no object.
    assigned = object_gt_classes(points, segment, _ground_truth())
    assert assigned.classes == {0: "chair", 1: "table", 2: "chair"}
    assert assigned.median_distance == pytest.approx(0.1)  # of the 8 object points: .1 .1 .1 .1 .2 .2 .2 .1


def test_ground_truth_segments_are_the_nearest_vertex_objects() -> None:
    points = np.array([[2.1, 0, 0], [0.1, 0, 0], [3.1, 0, 0], [1.9, 0, 0], [0.9, 0, 0]])
    # objects 10, 11, 12 become segments 0, 1, 2; the vertex of no face gives no segment.
    np.testing.assert_array_equal(gt_segments(points, _ground_truth()), [2, 0, -1, 2, 1])


def test_table_has_a_row_per_strategy_and_a_column_per_run() -> None:
    scores = _study()
    assert run_title(1.0, 16, several_budgets=False) == "crop 1"
    assert run_title(1.5, None, several_budgets=True) == "crop 1.5 views all"
    table = format_table([(run_title(1.0, 8, True), scores), (run_title(1.5, None, True), scores)])
    lines = table.splitlines()
    assert lines[0].split() == ["accuracy", "%", "crop", "1", "views", "8", "crop", "1.5", "views", "all"]
    assert len(lines) == 1 + 4 + len(STRATEGIES)
    row = {line.rsplit(None, 2)[0].strip(): line.split()[-2:] for line in lines[1:]}
    assert row["upper bound (any view)"] == ["66.7", "66.7"]
    assert row[STRATEGY_TITLES["min_entropy"]] == ["66.7", "66.7"]
    assert row["views"] == ["7", "7"]


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--params", "{"], "--params"),
        (["--params", '{"stride": 0}'], "stride"),
        (["--crop-scales", "1.0,big"], "--crop-scales"),
        (["--crop-scales", "0.05"], "--crop-scales"),
        (["--view-budgets", "all,0"], "--view-budgets"),
        (["--view-budgets", "many"], "--view-budgets"),
        (["--labels", "@nope"], "unknown prompt list @nope"),
        ([], "habitat"),  # the ground-truth folder does not exist
    ],
)
def test_study_command_refuses_bad_arguments(tmp_path, capsys, extra, message) -> None:
    parser = argparse.ArgumentParser()
    evaluation_cli.register(parser.add_subparsers())
    gt = tmp_path / "habitat"
    args = parser.parse_args(["study", str(tmp_path), "--gt", str(gt), "--model", "probe-color", *extra])
    assert args.func(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("ovsg study: ") and message in err, err
