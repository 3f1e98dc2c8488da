"""The view budget: near-duplicate views are dropped, at most max_views per object are kept by
visibility and viewpoint diversity, and on a synthetic colour room it leaves selection's choices
as they are with every view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ovsg.common.prompts import default_entropy_prompts, default_label_prompts, prompt_text
from ovsg.common.schemas import SceneParams
from ovsg.core import stages
from ovsg.core.datasets import open_dataset
from ovsg.core.entropy import l2_normalise
from ovsg.core.views import ViewParams, ViewTable, budget_views
from ovsg.encoder.probe import ProbeColorModel
from ovsg.evaluation.study import PromptEmbeddings, object_choices
from ovsg.evaluation.views import build_objects
from tests.e2e.scene_checks import E2E_PARAMS
from tests.synthetic import look_at, make_room_scene, write_replica

BOX = [10.0, 10.0, 50.0, 40.0]


def _camera(azimuth_deg: float, distance: float = 2.0) -> np.ndarray:
    """A camera on a circle round the origin (where the object is), looking at it."""
    a = math.radians(azimuth_deg)
    return look_at(np.array([distance * math.cos(a), distance * math.sin(a), 0.5]), np.zeros(3))


def _table(rows: list[tuple[int, int, list[float], int]]) -> ViewTable:
    """(segment, frame position, box, visible pixels) per view."""
    seg, pos, box, vis = zip(*rows, strict=True)
    return ViewTable(
        np.array(seg, np.int32), np.array(pos, np.int32), np.array(box, np.float32), np.array(vis, np.int32)
    )


def test_near_duplicates_of_a_chosen_view_are_dropped() -> None:
    near = _camera(0.0)
    near[0, 3] += 0.02  # 2 cm beside camera 0, same orientation: the same crop again
    cameras = {0: _camera(0.0), 1: near, 2: _camera(90.0), 3: _camera(0.0)}
    shifted = [30.0, 25.0, 70.0, 55.0]  # camera 3 is camera 0's pose, but sees the object elsewhere
    table = _table([(0, 0, BOX, 100), (0, 1, BOX, 90), (0, 2, BOX, 80), (0, 3, shifted, 70)])
    kept = budget_views(table, cameras, np.zeros((1, 3)), ViewParams(max_views=10))
    assert kept.frame_pos.tolist() == [0, 2, 3] and kept.n_considered == 4


def test_the_cap_prefers_a_new_viewpoint_to_a_slightly_more_visible_one() -> None:
    # Frame 1 is 10 degrees from frame 0 round the object (35 cm away: not a duplicate) and almost
    # as visible; frame 2 looks from the other side and shows less.
    cameras = {0: _camera(0.0), 1: _camera(10.0), 2: _camera(180.0)}
    table = _table([(0, 0, BOX, 100), (0, 1, BOX, 95), (0, 2, BOX, 60)])
    kept = budget_views(table, cameras, np.zeros((1, 3)), ViewParams(max_views=2))
    assert kept.frame_pos.tolist() == [0, 2]
    first = budget_views(table, cameras, np.zeros((1, 3)), ViewParams(max_views=1))
    assert first.frame_pos.tolist() == [0]  # the most visible


def test_the_budget_is_per_segment_and_keeps_the_table_order() -> None:
    cameras = {p: _camera(45.0 * p) for p in range(4)}
    centroids = np.zeros((3, 3))
    rows = [(s, p, BOX, 10 + 10 * p + s) for p in range(4) for s in (2, 0)]  # segment 1 has no views
    kept = budget_views(_table(rows), cameras, centroids, ViewParams(max_views=3))
    assert np.bincount(kept.segment).tolist() == [3, 0, 3]
    original = [(s, p) for s, p, _, _ in rows]
    at = [original.index((int(s), int(p))) for s, p in zip(kept.segment, kept.frame_pos, strict=True)]
    assert at == sorted(at)  # the table's order, so crop batches stay grouped by frame
    # ties in visibility go to the earlier frame
    tie = budget_views(
        _table([(0, 0, BOX, 50), (0, 1, BOX, 50)]), cameras, centroids, ViewParams(max_views=1)
    )
    assert tie.frame_pos.tolist() == [0]


@pytest.mark.parametrize("bad", [0, -1])
def test_max_views_must_be_positive_or_null(bad) -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="max_views"):
        SceneParams(max_views=bad)
    assert SceneParams(max_views=None).max_views is None


@pytest.mark.slow
def test_probe_color_choices_with_the_default_budget_equal_every_views(tmp_path) -> None:
    """On the e2e colour room, through the pipeline's stages: the default budget encodes fewer
    views and >= 98% of objects keep their min-entropy view, every object its label."""
    model = ProbeColorModel()
    params = SceneParams(**E2E_PARAMS)
    assert params.max_views is not None  # the default budget is on
    dataset = open_dataset(write_replica(make_room_scene(n_frames=24, seed=0), tmp_path / "room"))
    objects = build_objects(dataset, params, "region-growing")

    def embed(texts: list[str]) -> np.ndarray:
        return l2_normalise(model.encode_texts([prompt_text(t) for t in texts]))

    labels, entropy = default_label_prompts(model.info().name), default_entropy_prompts(model.info().name)
    prompts = PromptEmbeddings(labels, embed(labels), embed(entropy), model.info().logit_scale)

    def choices(p: SceneParams):
        table = stages.find_views(dataset, objects.plan, objects.cloud, objects.segment, p)
        views, features = [], []
        for crops, batch in stages.crop_batches(dataset, objects.plan, table, model.info().input_size, 256):
            views.extend(batch)
            features.append(model.encode_images(crops))
        return table, object_choices(views, np.concatenate(features), prompts, "min_entropy")

    every_table, every = choices(params.model_copy(update={"max_views": None}))
    budget_table, budget = choices(params)
    assert len(budget_table) < len(every_table) == budget_table.n_considered
    assert budget.keys() == every.keys()
    same_view = sum(budget[o].view == every[o].view for o in every) / len(every)
    assert same_view >= 0.98, same_view
    assert all(budget[o].label == every[o].label for o in every)
