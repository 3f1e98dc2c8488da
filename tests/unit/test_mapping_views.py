"""Fusion and view association on frames with known geometry (a wall with a box in front)."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.core.crops import crop_and_resize, integer_boxes
from ovsg.core.datasets.base import Frame
from ovsg.core.fusion import VoxelAccumulator, backproject, fuse_frames
from ovsg.core.views import ViewParams, associate_views, scale_box

W, H = 64, 48
K = np.array([[50.0, 0, 32], [0, 50.0, 24], [0, 0, 1]])


def _frame(index: int, depth: np.ndarray, tx: float = 0.0, colour=(200, 30, 30)) -> Frame:
    pose = np.eye(4)
    pose[0, 3] = tx
    color = np.zeros((H, W, 3), np.uint8)
    color[:] = colour
    return Frame(
        index=index, color=color, depth=depth.astype(np.float32), world_T_camera=pose, K_color=K, K_depth=K
    )


def test_backproject_puts_a_flat_depth_on_the_plane() -> None:
    depth = np.full((H, W), 2.0)
    depth[0, 0] = 0  # invalid
    depth[1, 1] = 9.0  # beyond truncation
    world, rgb = backproject(_frame(0, depth, tx=1.0), depth_trunc=4.0)
    assert len(world) == H * W - 2
    np.testing.assert_allclose(world[:, 2], 2.0)
    # pixel (u=32, v=24) is the principal point: straight ahead of the camera at x = 1 (its position)
    assert np.isclose(world[:, 0], 1.0).any() and np.isclose(world[:, 1], 0.0).any()
    assert (rgb == [200, 30, 30]).all()


def test_fusion_averages_per_voxel_and_records_provenance() -> None:
    depth = np.full((H, W), 2.0)
    frames = [_frame(i, depth, tx=0.1 * i) for i in range(3)]
    cloud = fuse_frames(iter(frames), voxel_size=0.05, depth_trunc=4.0, n_frames=3)
    assert cloud.frame_ids == [0, 1, 2]
    np.testing.assert_allclose(cloud.points[:, 2], 2.0, atol=1e-5)
    # Seen from cameras at z = 0 only: every direction towards the cameras is unit and points down.
    view_dirs = cloud.view_dirs
    np.testing.assert_allclose(np.linalg.norm(view_dirs, axis=1), 1.0, atol=1e-5)
    assert (view_dirs[:, 2] < -0.5).all()
    # Voxel means: at most one point per 5 cm cell.
    cells = np.floor(cloud.points[:, :2] / 0.05).astype(int)
    assert len(np.unique(cells, axis=0)) == len(cells)
    # The left edge was only seen by frame 0 (the camera moves right), the middle by all three.
    left = np.argmin(cloud.points[:, 0])
    middle = np.argmin(np.abs(cloud.points[:, 0] - 0.1) + np.abs(cloud.points[:, 1]))
    assert list(cloud.frames_seeing(np.array([left]))) == [0]
    assert list(cloud.frames_seeing(np.array([middle]))) == [0, 1, 2]


def test_fusion_memory_is_bounded_by_voxels_not_frames() -> None:
    depth = np.full((H, W), 0.5)  # 1 cm pixel footprint: several pixels per 2 cm voxel
    cloud = fuse_frames((_frame(i, depth) for i in range(200)), voxel_size=0.02, depth_trunc=4.0)
    single = fuse_frames(iter([_frame(0, depth)]), voxel_size=0.02, depth_trunc=4.0)
    assert len(cloud.points) == len(single.points)  # 200 identical frames, same voxels
    # Provenance is kept per 10 cm block: ~20x fewer (block, frame) pairs than (point, frame) pairs.
    assert len(cloud.block_frames) < len(cloud.points) * 200 / 10


def _box_scene():
    """A wall at 3 m and a box (points 0.4 m wide at 2 m) in front of its centre."""
    wall_depth = np.full((H, W), 3.0)
    with_box = wall_depth.copy()
    with_box[14:34, 22:42] = 2.0
    return wall_depth, with_box


def test_views_respect_occlusion_and_bbox_scale() -> None:
    _, with_box = _box_scene()
    frame = _frame(0, with_box)
    cloud = fuse_frames(iter([frame]), voxel_size=0.01, depth_trunc=4.0)
    labels = np.where(cloud.points[:, 2] < 2.5, 1, 0).astype(np.int32)  # 1 = box, 0 = wall
    # Hide the box in a second view: the same camera, but its depth image sees a closer surface.
    occluder = np.full((H, W), 1.0)
    views = associate_views(cloud, labels, [(0, frame), (0, _frame(0, occluder))], ViewParams(crop_scale=1.5))
    box_views = views.take(np.flatnonzero(views.segment == 1))
    assert len(box_views) == 1  # the occluded frame does not count
    x0, y0, x1, y1 = box_views.bbox[0]
    # The box spans pixels 22..41 x 14..33 (20 px); scaled 1.5x about the centre -> 30 px.
    assert np.isclose(x1 - x0, 30, atol=1.5) and np.isclose(y1 - y0, 30, atol=1.5)
    assert np.isclose((x0 + x1) / 2, 32, atol=1) and np.isclose((y0 + y1) / 2, 24, atol=1)
    assert 150 <= box_views.visible[0] <= 20 * 20  # distinct pixels hit by visible voxel centres


def test_max_views_keeps_the_most_visible() -> None:
    wall_depth, with_box = _box_scene()
    partial = wall_depth.copy()
    partial[14:34, 22:30] = 2.0  # the box, partly hidden
    f_full, f_part = _frame(0, with_box), _frame(1, partial)
    cloud = fuse_frames(iter([f_full, f_part]), voxel_size=0.01, depth_trunc=4.0)
    labels = np.where(cloud.points[:, 2] < 2.5, 1, 0).astype(np.int32)
    all_views = associate_views(cloud, labels, [(0, f_full), (1, f_part)], ViewParams(min_visible_pixels=1))
    assert sorted(all_views.frame_pos[all_views.segment == 1]) == [0, 1]
    best = associate_views(
        cloud, labels, [(0, f_full), (1, f_part)], ViewParams(min_visible_pixels=1, max_views=1)
    )
    assert list(best.frame_pos[best.segment == 1]) == [0]


def test_scale_box_clips_to_the_image() -> None:
    box = scale_box(np.array([0.0]), np.array([0.0]), np.array([10.0]), np.array([10.0]), 3.0, 20, 20)
    np.testing.assert_allclose(box[0], [0, 0, 20, 20])


@pytest.mark.parametrize("size", [32, 64])
def test_crops_resize_the_box_content(size: int) -> None:
    img = np.zeros((H, W, 3), np.uint8)
    img[:, : W // 2] = (255, 0, 0)
    img[:, W // 2 :] = (0, 0, 255)
    crops = crop_and_resize(img, np.array([[0, 0, W // 2, H], [W // 2, 0, W, H], [0.4, 0.2, 7.6, 9.9]]), size)
    assert crops.shape == (3, size, size, 3) and crops.dtype == np.uint8
    assert (crops[0] == (255, 0, 0)).all() and (crops[1] == (0, 0, 255)).all()
    np.testing.assert_array_equal(integer_boxes(np.array([[0.4, 0.2, 7.6, 9.9]]), W, H), [[0, 0, 8, 10]])


def test_fusion_reads_frames_ahead_in_order_and_passes_their_errors_on() -> None:
    """Frames decoded a thread ahead: same cloud as one by one, and a decode error comes out of
    fuse_frames after the frames before it were taken, not swallowed by the reader thread."""
    depth = np.full((H, W), 2.0)
    frames = [_frame(i, depth, tx=0.1 * i) for i in range(5)]
    ahead = fuse_frames(iter(frames), voxel_size=0.05, depth_trunc=4.0)
    one_by_one = VoxelAccumulator(0.05, 0.1)
    for p, f in enumerate(frames):
        one_by_one.add(p, *backproject(f, 4.0), f.world_T_camera[:3, 3])
    expected = one_by_one.finish([0, 1, 2, 3, 4])
    assert ahead.frame_ids == [0, 1, 2, 3, 4]
    assert np.array_equal(ahead.points, expected.points)
    assert np.array_equal(ahead.view_dirs, expected.view_dirs)
    taken: list[int] = []

    def failing():
        for f in frames[:3]:
            taken.append(f.index)
            yield f
        raise ValueError("frame 3: broken depth PNG")

    with pytest.raises(ValueError, match="broken depth PNG"):
        fuse_frames(failing(), voxel_size=0.05, depth_trunc=4.0)
    assert taken == [0, 1, 2]
