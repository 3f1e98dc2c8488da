"""The pieces of a live map: snapshots of the voxel grid that leave it as an upload would build
it, and stable object ids across re-segmentations."""

from __future__ import annotations

import numpy as np

from ovsg.core.fusion import VoxelAccumulator
from ovsg.ingestion.live import _MapState, chunk_keys, merge_region, stable_ids, with_neighbours

CAMERA = np.array([0.5, -0.25, 1.5])  # where the frames were seen from (fusion keeps it per voxel)


def _frames(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [(rng.uniform(-1, 1, (5000, 3)), rng.integers(0, 255, (5000, 3))) for _ in range(n)]


def test_snapshots_leave_the_grid_as_an_upload_builds_it() -> None:
    frames = _frames(6)
    upload, live = VoxelAccumulator(0.05, 0.1), VoxelAccumulator(0.05, 0.1)
    for p, (world, rgb) in enumerate(frames):
        upload.add(p, world, rgb, CAMERA)
        live.add(p, world, rgb, CAMERA)
        cloud, keys = live.snapshot(list(range(p + 1)))
        reference = VoxelAccumulator(0.05, 0.1)
        for q, (w, c) in enumerate(frames[: p + 1]):
            reference.add(q, w, c, CAMERA)
        expected = reference.finish(list(range(p + 1)))
        assert np.array_equal(cloud.points, expected.points) and np.array_equal(keys, reference.keys)
        assert np.array_equal(cloud.block_frames, expected.block_frames)
    a, b = upload.finish(list(range(6))), live.finish(list(range(6)))
    assert np.array_equal(a.points, b.points) and np.array_equal(a.colors, b.colors)
    assert np.array_equal(a.block_of_point, b.block_of_point)


def test_ids_follow_the_voxels_objects_share() -> None:
    keys = np.arange(100, dtype=np.int64)
    state = _MapState(keys=keys, ids=np.where(keys < 40, 7, np.where(keys < 80, 9, -1)), next_id=10)
    # New map: more voxels; 0..39 still one segment (was 7); 40..79 split into 40..69 and 70..79
    # (was 9); 100..119 new.
    new_keys = np.arange(120, dtype=np.int64)
    labels = np.full(120, -1)
    labels[:40], labels[40:70], labels[70:80], labels[100:] = 2, 0, 1, 3
    ids, next_id = stable_ids(state, new_keys, labels, 4)
    assert ids[2] == 7 and ids[0] == 9, ids  # the same object, and the bigger part of the split
    assert sorted(ids[[1, 3]]) == [10, 11] and next_id == 12  # the smaller part and the new one


def test_a_first_map_numbers_its_objects_from_zero() -> None:
    ids, next_id = stable_ids(_MapState(), np.arange(10), np.array([0, 0, 1, 1, -1, 2, 2, 2, 1, 0]), 3)
    assert ids.tolist() == [0, 1, 2] and next_id == 3


def test_an_update_resegments_the_touched_chunks_and_keeps_the_rest() -> None:
    keys = np.arange(100, dtype=np.int64)
    state = _MapState(keys=keys, ids=np.where(keys < 50, 5, 8), next_id=9)
    new_keys = np.arange(120, dtype=np.int64)  # 100..119: new voxels
    core, region = new_keys >= 80, new_keys >= 60  # touched chunks; with the ring around them
    region_labels = np.full(60, -1)  # per point of the region (keys 60..119)
    region_labels[:30] = 0  # 60..89: most of object 8, reaching into the core
    region_labels[30:] = 1  # 90..119: the rest of 8 and the new voxels, one segment
    region_labels[:5] = 2  # 60..64: a segment wholly in the ring (context only)
    ids, next_id, settled = merge_region(state, new_keys, core, region, region_labels, min_points=1)
    assert (ids[:50] == 5).all() and (ids[50:80] == 8).all()  # outside the core: as published
    assert (ids[80:90] == 8).all()  # the segment that shares most with 8 keeps its id
    assert (ids[90:] == 9).all() and next_id == 10  # the other part gets a fresh one
    assert settled.all()


def test_an_object_left_with_a_few_points_outside_the_core_is_dropped() -> None:
    keys = np.arange(100, dtype=np.int64)
    state = _MapState(keys=keys, ids=np.where(keys < 60, 1, 2), next_id=3)
    core = keys >= 58  # all of object 2 and two points of object 1, re-segmented as one
    ids, next_id, _ = merge_region(state, keys, core, core, np.zeros(42, dtype=np.int64), min_points=5)
    assert (ids[:58] == 1).all() and (ids[58:] == 2).all() and next_id == 3  # 2 keeps its id
    core = keys >= 2  # now all but two points of object 1 go to a segment that matches 1
    ids, _, _ = merge_region(state, keys, core, core, np.where(keys[2:] < 60, 0, 1), min_points=5)
    assert (ids[2:60] == 1).all() and (ids[60:] == 2).all() and (ids[:2] == 1).all()
    state = _MapState(keys=keys, ids=np.where(keys < 20, 1, 2), next_id=3)
    core = keys >= 3  # object 1's core part joins object 2's segment: 1 keeps only 3 points
    ids, _, _ = merge_region(state, keys, core, core, np.zeros(97, dtype=np.int64), min_points=5)
    assert (ids[:3] == -1).all() and (ids[3:] == 2).all()


def test_chunk_neighbours_are_the_26_around() -> None:
    chunk = chunk_keys(np.array([[0.1, 0.2, 0.3]]), 0.5)
    around = with_neighbours(chunk)
    near = chunk_keys(np.array([[-0.4, 0.7, 0.9], [0.6, -0.4, -0.1]]), 0.5)
    far = chunk_keys(np.array([[1.1, 0.2, 0.3], [0.1, 0.2, -0.6]]), 0.5)
    assert len(around) == 27 and np.isin(near, around).all() and not np.isin(far, around).any()


def _pack(ijk: np.ndarray) -> np.ndarray:
    """The voxel key as fusion's kernels pack it, in numpy: 21 bits per axis, offset by 2**20."""
    ijk = ijk.astype(np.int64) + (1 << 20)
    return (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]


def _reduce_by_key(keys: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, ...]:
    """The plain numpy reference: rows sharing a key summed in their order (``np.add.at`` is
    unbuffered, in index order); keys come back sorted and unique."""
    unique, inverse = np.unique(keys, return_inverse=True)
    total, n = np.zeros((len(unique), sums.shape[1])), np.zeros(len(unique), np.int64)
    np.add.at(total, inverse, sums)
    np.add.at(n, inverse, counts)
    return unique, total, n


def test_the_frame_kernel_sums_as_the_numpy_reduction_does() -> None:
    """Bit for bit: both add a voxel's pixels in pixel order."""
    rng = np.random.default_rng(5)
    world, rgb = rng.uniform(-1, 1, (50000, 3)), rng.integers(0, 255, (50000, 3)).astype(np.uint8)
    got = VoxelAccumulator(0.05, 0.1).reduce(world, rgb, CAMERA)
    keys, sums, counts = _reduce_by_key(
        _pack(np.floor(world / 0.05)),
        np.concatenate([world, rgb.astype(np.float64)], axis=1),
        np.ones(50000, np.int64),
    )
    assert np.array_equal(got.keys, keys) and np.array_equal(got.counts, counts)
    assert np.array_equal(got.sums[:, :6], sums)
    np.testing.assert_array_equal(got.sums[:, 6:], counts[:, None] * CAMERA)  # camera per voxel
    centres = sums[:, :3] / counts[:, None]
    assert np.array_equal(got.block_keys, np.unique(_pack(np.floor(centres / 0.1))))
    empty = VoxelAccumulator(0.05, 0.1).reduce(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), CAMERA)
    assert len(empty.keys) == len(empty.block_keys) == 0 and empty.sums.shape == (0, 9)


def test_the_frame_kernel_regrows_its_table_when_voxels_are_as_many_as_pixels() -> None:
    """Voxels far finer than the pixel spacing: each pixel its own voxel but a few, so the
    per-frame table (one slot per pixel) fills past 3/4 and is rebuilt mid-frame."""
    rng = np.random.default_rng(9)
    world = rng.uniform(-1, 1, (30000, 3))
    world[::50] = world[1::50]  # a few pixels share a voxel
    rgb = rng.integers(0, 255, (30000, 3)).astype(np.uint8)
    got = VoxelAccumulator(1e-4, 0.1).reduce(world, rgb, CAMERA)
    keys, sums, counts = _reduce_by_key(
        _pack(np.floor(world / 1e-4)),
        np.concatenate([world, rgb.astype(np.float64)], axis=1),
        np.ones(30000, np.int64),
    )
    assert len(keys) > 0.75 * 32768  # past the table's 3/4 mark
    assert np.array_equal(got.keys, keys) and np.array_equal(got.counts, counts)
    assert np.array_equal(got.sums[:, :6], sums)


def test_the_grid_adds_frames_as_the_numpy_reduction_does() -> None:
    """The hash grid against sorting every frame's voxel rows together (frames in order), bit for
    bit, through several growths of the table and across frames that share voxels."""
    rng = np.random.default_rng(11)
    acc = VoxelAccumulator(0.02, 0.1)
    frames = [
        acc.reduce(rng.normal(s * 0.1, 0.3, (20000, 3)), rng.integers(0, 255, (20000, 3)), CAMERA)
        for s in range(8)
    ]
    for p, frame in enumerate(frames):
        acc.add_reduced(p, frame)
    keys, sums, counts = _reduce_by_key(
        np.concatenate([f.keys for f in frames]),
        np.concatenate([f.sums for f in frames]),
        np.concatenate([f.counts for f in frames]),
    )
    cloud = acc.finish(list(range(8)))
    assert np.array_equal(acc.keys, keys)
    assert np.array_equal(cloud.points, (sums[:, :3] / counts[:, None]).astype(np.float32))
    assert int(counts.sum()) == 8 * 20000 and len(keys) > 1 << 10  # shared voxels, and growth


def test_the_backprojection_kernel_is_the_numpy_formula() -> None:
    from ovsg.core.datasets.base import Frame, pinhole
    from ovsg.core.fusion import backproject

    rng = np.random.default_rng(7)
    depth = rng.uniform(0.0, 5.0, (48, 64)).astype(np.float32)
    depth[::7, ::5] = 0.0
    depth[3, 4] = np.nan
    color = rng.integers(0, 255, (96, 128, 3)).astype(np.uint8)  # another resolution, as ScanNet's
    angle = 0.3
    pose = np.eye(4)
    pose[:3, :3] = [[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]]
    pose[:3, 3] = [0.5, -1.0, 2.0]
    frame = Frame(0, color, depth, pose, pinhole(120, 118, 64, 48), pinhole(60, 59, 32, 24))
    world, rgb = backproject(frame, 3.3)

    v, u = np.nonzero((depth > 0) & (depth <= 3.3) & np.isfinite(depth))
    z = depth[v, u].astype(np.float64)
    x, y = (u - 32) * z / 60, (v - 24) * z / 59
    expected = np.stack([x, y, z], axis=1) @ pose[:3, :3].T + pose[:3, 3]
    uc = np.clip(np.rint(x / z * 120 + 64).astype(np.int64), 0, 127)
    vc = np.clip(np.rint(y / z * 118 + 48).astype(np.int64), 0, 95)
    np.testing.assert_allclose(world, expected, rtol=0, atol=1e-12)
    assert np.array_equal(rgb, color[vc, uc])


def test_the_cloud_kernel_is_the_numpy_formula() -> None:
    """Voxel means, rounded colours, view directions and point blocks, bit for bit as numpy has
    them; a camera at the point itself (zero direction) and colours on .5 and out of range too."""
    from ovsg.core._fuse_reduce import voxel_means
    from ovsg.core.fusion import _BITS, _OFFSET

    rng = np.random.default_rng(13)
    counts = rng.integers(1, 40, 5000)
    sums = rng.uniform(-3, 3, (5000, 9)) * counts[:, None]
    sums[:, 3:6] = rng.uniform(-20, 280, (5000, 3)) * counts[:, None]
    sums[0, 3:6] = [2.5, 3.5, 254.5]
    sums[0, :3], sums[0, 6:], counts[0] = [1.0, 2.0, 3.0], [1.0, 2.0, 3.0], 1
    points, colors, view_dirs, blocks = voxel_means(sums, counts, 0.1, _BITS, _OFFSET)

    mean = sums / counts[:, None]
    towards = mean[:, 6:] - mean[:, :3]
    expected_dirs = towards / np.maximum(np.linalg.norm(towards, axis=1, keepdims=True), 1e-12)
    assert np.array_equal(points, mean[:, :3].astype(np.float32))
    assert np.array_equal(colors, np.clip(np.rint(mean[:, 3:6]), 0, 255).astype(np.uint8))
    assert colors[0].tolist() == [2, 4, 254]
    assert np.array_equal(view_dirs, expected_dirs.astype(np.float32)) and not view_dirs[0].any()
    assert np.array_equal(blocks, _pack(np.floor(points.astype(np.float64) / 0.1)))
