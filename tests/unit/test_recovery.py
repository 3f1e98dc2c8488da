"""The sensor model, the cluttered room, the recovery metric (tests/synthetic) and the convex
segmenter measured with them against the paper's region growing."""

from __future__ import annotations

import argparse
import math

import numpy as np
import open3d as o3d
import pytest

from ovsg.cli import segment as segment_cli
from ovsg.common.errors import InvalidInput
from ovsg.common.schemas import SceneParams
from ovsg.core import stages
from ovsg.core.segmentation import _stands_on, segment_convex, segment_points
from ovsg.query.uploads import parse_params
from tests.synthetic.clutter import CLUTTER, make_cluttered_room
from tests.synthetic.recovery import fuse_scene, point_truth, recovery, structure_ids
from tests.synthetic.scene import PROBE_COLORS, with_sensor
from tests.synthetic.sensor import SensorModel

SENSOR = SensorModel()


def test_axial_noise_follows_the_kinect_model_and_is_quantised() -> None:
    depth = np.full((200, 200), 2.0, np.float32)
    noisy = SENSOR.corrupt_depth(depth, np.random.default_rng(0))
    kept = noisy[noisy > 0]
    expected = 0.0012 + 0.0019 * (2.0 - 0.4) ** 2
    assert SENSOR.sigma(np.array(2.0)) == pytest.approx(expected)
    assert kept.std() == pytest.approx(expected, rel=0.05)
    assert np.allclose(kept * 1000, np.rint(kept * 1000), atol=1e-3)  # whole millimetres
    assert (noisy == 0).mean() == pytest.approx(0.02, abs=0.005)  # dropouts


def test_depth_discontinuities_become_holes() -> None:
    depth = np.full((60, 60), 2.0, np.float32)
    depth[:, 30:] = 1.0  # a step of 1 m between columns 29 and 30
    noisy = SensorModel(dropout=0.0).corrupt_depth(depth, np.random.default_rng(0))
    assert (noisy[:, 29:31] == 0).all()
    assert (noisy[:, :28] > 0).all() and (noisy[:, 32:] > 0).all()
    assert (SensorModel(dropout=0.0).corrupt_depth(np.zeros((5, 5)), np.random.default_rng(0)) == 0).all()


def test_pose_error_has_the_stated_size() -> None:
    rng = np.random.default_rng(0)
    errors = [SENSOR.perturb_pose(np.eye(4), rng) for _ in range(2000)]
    translation = np.sqrt(np.mean([np.sum(e[:3, 3] ** 2) for e in errors]))
    angle = np.sqrt(np.mean([math.acos(np.clip((np.trace(e[:3, :3]) - 1) / 2, -1, 1)) ** 2 for e in errors]))
    assert translation == pytest.approx(0.01, rel=0.1)
    assert math.degrees(angle) == pytest.approx(0.5, rel=0.1)


@pytest.fixture(scope="module")
def rooms():
    clean = make_cluttered_room(seed=0)
    return clean, with_sensor(clean, SENSOR, seed=0)


def test_a_noisy_scene_renders_the_same_twice_and_records_poses_with_error(rooms) -> None:
    clean, noisy = rooms
    first, again = noisy.render(3), noisy.render(3)
    assert all(np.array_equal(a, b) for a, b in zip(first, again, strict=True))
    ideal = clean.render(3)
    assert np.array_equal(first[2], ideal[2])  # the same truth
    hit = (first[1] > 0) & (ideal[1] > 0)
    error = np.abs(first[1][hit] - ideal[1][hit]) / SENSOR.sigma(ideal[1][hit])
    assert error.mean() == pytest.approx(math.sqrt(2 / math.pi), rel=0.1)  # E|N(0, 1)|
    offsets = [np.linalg.norm(p[:3, 3] - t[:3, 3]) for p, t in zip(noisy.poses, clean.poses, strict=True)]
    assert 0.003 < np.mean(offsets) < 0.02


def test_the_cluttered_room_shows_every_object_and_colours_six_of_them(rooms) -> None:
    clean, _ = rooms
    names = [o.name for o in clean.objects]
    assert names[6:] == list(CLUTTER)
    assert sorted(o.color_name for o in clean.objects if o.color_name) == sorted(PROBE_COLORS)
    seen = set()
    for i in range(0, len(clean.poses), 4):
        seen |= set(np.unique(clean.render(i)[2]).tolist())
    assert {o.id for o in clean.objects if o.name != "ceiling"} <= seen


def test_recovery_metric_counts_iou_pieces_unassigned_and_merges() -> None:
    truth = np.repeat([1, 7, 8], [100, 60, 40])  # floor, two objects
    names = {1: "floor", 7: "a", 8: "b"}
    perfect = recovery(truth, np.repeat([0, 1, 2], [100, 60, 40]), names, {1})
    assert (perfect.recovered, perfect.pieces, perfect.unassigned, perfect.merged_into_structure) == (
        1,
        1,
        0,
        0,
    )
    labels = np.repeat([0, 1, 3, 2, -1], [100, 30, 30, 20, 20])  # a in halves, half of b unassigned
    split = recovery(truth, labels, names, {1})
    assert [o.best_iou for o in split.objects] == [0.5, 0.5] and split.recovered == 1.0
    assert [o.pieces for o in split.objects] == [2, 1] and split.unassigned == pytest.approx(0.2)
    merged = recovery(truth, np.repeat([0, 0, 1], [100, 60, 40]), names, {1})
    assert merged.merged_into_structure == 1 and merged.recovered == 0.5


@pytest.fixture(scope="module")
def fused(rooms):
    out = {}
    for name, scene in zip(("clean", "noisy"), rooms, strict=True):
        cloud = fuse_scene(scene, SceneParams().voxel_size)
        out[name] = (scene, cloud, point_truth(scene, cloud.points))
    return out


@pytest.mark.parametrize("room", ["clean", "noisy"])
def test_the_convex_segmenter_keeps_objects_whole_where_region_growing_splits_them(fused, room) -> None:
    scene, cloud, truth = fused[room]
    names = {o.id: o.name for o in scene.objects}
    convex = recovery(truth, stages.segment(cloud, SceneParams()).labels, names, structure_ids(scene))
    paper = recovery(
        truth, stages.segment(cloud, SceneParams(segmenter="paper")).labels, names, structure_ids(scene)
    )
    # Seed 0 measured: all 11 objects recovered, 1.00 (clean) and 1.45 (noisy) pieces per object.
    assert convex.recovered >= 0.9, convex.summary()
    assert convex.pieces <= {"clean": 1.1, "noisy": 1.5}[room], convex.summary()
    assert convex.unassigned <= 0.05 and convex.merged_into_structure == 0, convex.summary()
    assert paper.recovered <= 0.3 and paper.unassigned >= 0.3, paper.summary()  # the finding


def test_objects_in_their_supports_colour_are_not_glued_onto_it() -> None:
    """A room with every object in the table's colour (a white mug on a white counter): step 7
    must not join the bowl, vase, ball or small box to the table or side table they stand on."""
    scene = with_sensor(make_cluttered_room(seed=0, same_colour=True), SENSOR, seed=0)
    cloud = fuse_scene(scene, SceneParams().voxel_size)
    truth, names = point_truth(scene, cloud.points), {o.id: o.name for o in scene.objects}
    args = (cloud.points, cloud.view_dirs, cloud.colors)
    score = recovery(truth, segment_convex(*args).labels, names, structure_ids(scene))
    glued = recovery(truth, segment_convex(*args, part_standoff=None).labels, names, structure_ids(scene))
    # Seed 0 noisy measured: 11 of 11 recovered (1.64 pieces); without the support test 9 of 11
    # (bowl and vase inside the table's segment).
    assert score.recovered >= 0.9 and score.pieces <= 1.7, score.summary()
    assert score.unassigned <= 0.05 and score.merged_into_structure == 0, score.summary()
    on_supports = {"ball", "bowl", "vase", "small_box"}
    assert all(o.best_iou >= 0.5 for o in score.objects if o.name in on_supports), score.summary()
    assert glued.recovered < score.recovered, glued.summary()


def test_stands_on_tells_an_object_on_a_top_from_a_leg_under_it() -> None:
    """The support test on its own: a plate at z = 0 seen from above (normals up), a blob above
    it and a leg below it, each adjacent to the plate by edges to the plate's points nearest it."""
    u, v = np.meshgrid(np.arange(20) * 0.01, np.arange(20) * 0.01)
    plate = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1)
    blob = np.array([0.1, 0.1, 0.05]) + 0.02 * np.random.default_rng(0).standard_normal((50, 3))
    leg = np.column_stack([np.full(30, 0.05), np.full(30, 0.05), -np.arange(30) * 0.01 - 0.01])
    xyz = np.concatenate([plate, blob, leg]).astype(np.float32)
    normals = np.zeros_like(xyz)
    normals[: len(plate), 2] = 1.0
    normals[len(plate) :, 0] = 1.0  # the blob's and the leg's sides
    labels = np.repeat([0, 1, 2], [len(plate), len(blob), len(leg)]).astype(np.int32)
    n_labels = 4
    tails, heads, keys = [], [], []
    for label, first in ((1, len(plate)), (2, len(plate) + len(blob))):
        for p in range(first, first + 5):
            for q in np.argsort(np.linalg.norm(plate - xyz[p], axis=1))[:3]:
                tails.append(p), heads.append(int(q)), keys.append(label)  # key 0 * n_labels + label
    pairs, inverse, n_edges = np.unique(keys, return_inverse=True, return_counts=True)
    edges = (inverse, np.array(tails), np.array(heads), n_edges)
    stands = _stands_on(pairs, n_labels, labels, edges, xyz, normals, 0.02)
    assert stands.tolist() == [True, False]  # the blob stands on the plate, the leg does not
    normals[: len(plate)] *= -1  # the plate seen from below: now the leg is on its seen side
    assert _stands_on(pairs, n_labels, labels, edges, xyz, normals, 0.02).tolist() == [False, True]
    assert not _stands_on(pairs, n_labels, labels, edges, xyz, normals, 1.0).any()  # standoff 1 m


def test_convex_segmenter_parts_stop_where_the_colour_changes() -> None:
    """With no patch large enough to vote (patch_points above the cloud), the surface is cut into
    parts (step 5), as a ball too small for a patch is: over smooth edges only between points of
    like colour, so a yellow half and a grey half stay two segments."""
    u, v = np.meshgrid(np.arange(40) * 0.01, np.arange(40) * 0.01)
    plane = np.stack([u.ravel(), v.ravel(), np.zeros(u.size)], 1).astype(np.float32)
    up = np.tile(np.float32([0.0, 0.0, 1.0]), (len(plane), 1))  # seen from above
    yellow = plane[:, 0] >= 0.2
    colors = np.where(yellow[:, None], np.uint8([220, 220, 30]), np.uint8([120, 120, 120]))
    alike = segment_convex(plane, up, patch_points=10**6)
    assert alike.n_segments == 1 and alike.n_unassigned == 0
    split = segment_convex(plane, up, colors, patch_points=10**6)
    assert split.n_segments == 2 and split.n_unassigned == 0
    yellow_label, grey_label = (np.bincount(split.labels[half]).argmax() for half in (yellow, ~yellow))
    assert yellow_label != grey_label
    assert (split.labels[yellow] == yellow_label).mean() >= 0.97  # the seam's crumbs may go either way
    assert (split.labels[~yellow] == grey_label).mean() >= 0.97
    with pytest.raises(InvalidInput, match="colors"):
        segment_convex(plane, up, colors[:10])


def test_segmenter_param_is_validated_and_paper_stays_pcl_region_growing(fused) -> None:
    assert SceneParams().segmenter == "convex"
    with pytest.raises(InvalidInput, match=r"params\.segmenter"):
        parse_params('{"segmenter": "lccp"}')
    _, cloud, _ = fused["clean"]
    paper = stages.segment(cloud, SceneParams(segmenter="paper", knn=30))
    direct = segment_points(cloud.points, knn=30, smoothness_rad=0.05, curvature_threshold=1.0, min_size=50)
    assert np.array_equal(paper.labels, direct.labels)


def test_convex_segmenter_results_do_not_depend_on_threads(fused) -> None:
    _, cloud, _ = fused["noisy"]
    one = segment_convex(cloud.points, cloud.view_dirs, cloud.colors, threads=1)
    two = segment_convex(cloud.points, cloud.view_dirs, cloud.colors, threads=2)
    assert np.array_equal(one.labels, two.labels) and one.n_segments == two.n_segments
    with pytest.raises(InvalidInput):
        segment_convex(np.zeros((10, 2), np.float32))


def test_segment_command_takes_the_convex_method(tmp_path, capsys) -> None:
    u, v = np.meshgrid(np.arange(30) * 0.01, np.arange(30) * 0.01)
    plane = np.stack([u.ravel(), v.ravel(), np.zeros(900)], 1)
    cloud_path, out = tmp_path / "plane.ply", tmp_path / "labels.npy"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(plane))
    cloud.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, 1.0], (900, 1)))  # seen from above
    o3d.io.write_point_cloud(str(cloud_path), cloud)
    parser = argparse.ArgumentParser()
    segment_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["segment", str(cloud_path), "--out", str(out), "--method", "convex"])
    assert args.func(args) == 0
    assert "points=900 segments=1 unassigned=0 " in capsys.readouterr().out
    assert (np.load(out) == 0).all()
