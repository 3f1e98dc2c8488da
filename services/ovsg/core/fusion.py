"""Fusion of RGB-D frames into one voxel-downsampled, coloured point cloud with provenance.

Memory stays bounded for long sequences: frames are folded into running per-voxel sums one by
one, so the working set is O(voxels + one frame of pixels), never O(frames x pixels). Provenance (which
frames saw a point) is kept per *block* of ``provenance_block`` metres rather than per point: the
candidate frames of a segment are the frames that saw any block it touches, a superset that the
depth test of view association then narrows; this keeps provenance O(blocks x frames), ~1000x
smaller than per-point lists at 1 cm voxels (a 2,000-frame sequence fits in a few MB).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from ._fuse_reduce import (
    backproject_pixels,
    frame_blocks,
    grid_insert,
    grid_table,
    reduce_frame,
    voxel_means,
)
from .datasets.base import Frame

ProgressFn = Callable[[float], None]

# Voxel and block coordinates are packed into one int64 key by the kernels: 21 bits per axis
# ((i << 42) | (j << 21) | k), each offset by 2**20 to be non-negative.
_BITS = 21
_OFFSET = 1 << (_BITS - 1)


@dataclass
class FusedCloud:
    points: np.ndarray  # (N, 3) float32, world frame, metres
    colors: np.ndarray  # (N, 3) uint8
    frame_ids: list[int]  # original index of each fused frame; "frame position" p refers to frame_ids[p]
    block_size: float
    block_of_point: np.ndarray  # (N,) int32 index into the block table
    block_frames_indptr: np.ndarray  # (B+1,) int64: CSR block -> frame positions
    block_frames: np.ndarray  # (M,) int32 frame positions
    # (N, 3) float32, unit: from the point towards the mean position of the cameras that saw it (the
    # side its surface was seen from, which orients normals for segmentation)
    view_dirs: np.ndarray

    def frames_seeing(self, point_mask_or_index: np.ndarray) -> np.ndarray:
        """Sorted frame positions whose observations touched the blocks of these points."""
        blocks = np.unique(self.block_of_point[point_mask_or_index])
        starts, ends = self.block_frames_indptr[blocks], self.block_frames_indptr[blocks + 1]
        if len(blocks) == 0:
            return np.zeros(0, dtype=np.int32)
        parts = [self.block_frames[s:e] for s, e in zip(starts, ends, strict=True)]
        return np.unique(np.concatenate(parts))


def backproject(frame: Frame, depth_trunc: float) -> tuple[np.ndarray, np.ndarray]:
    """Valid depth pixels (row-major order) -> world points (float64) and their colours (uint8),
    the colour sampled through its own intrinsics (ScanNet's colour has another resolution)."""
    return backproject_pixels(
        np.ascontiguousarray(frame.depth),
        float(np.float32(depth_trunc)),  # compared as the float32 depth is, as numpy did
        np.ascontiguousarray(frame.K_depth, dtype=np.float64),
        np.ascontiguousarray(frame.world_T_camera, dtype=np.float64),
        np.ascontiguousarray(frame.color),
        np.ascontiguousarray(frame.K_color, dtype=np.float64),
    )


@dataclass(frozen=True)
class ReducedFrame:
    """One frame's pixels summed per voxel (keys sorted), and the provenance blocks it touched."""

    keys: np.ndarray
    sums: np.ndarray
    counts: np.ndarray
    block_keys: np.ndarray


class VoxelAccumulator:
    """Running per-voxel sums of position, colour and camera position.

    Each frame is first reduced to its own voxels (a frame has ~10x more pixels than voxels at
    typical resolutions), then its voxel sums are added to the grid, a hash table over the voxel
    keys (``_fuse_reduce``): the cost of a frame does not grow with the map, and the grid only
    sorts when it is read (``snapshot``, ``finish``).
    """

    def __init__(self, voxel_size: float, block_size: float):
        self.voxel_size = voxel_size
        self.block_size = block_size
        self._rows = 0  # grid rows in use, in order of first observation
        self._grid_keys = np.zeros(0, dtype=np.int64)
        self._grid_sums = np.zeros((0, 9), dtype=np.float64)  # x y z r g b, camera x y z
        self._grid_counts = np.zeros(0, dtype=np.int64)
        self._log2 = 10
        self._table_keys, self._table_row = grid_table(self._grid_keys, self._log2)
        self._block_pairs: list[np.ndarray] = []  # unique (block key, frame position) pairs
        # The grid in key order as last read, until the next frame comes.
        self._in_order: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def keys(self) -> np.ndarray:
        """The grid's voxel keys, sorted."""
        return self._sorted()[0]

    def add(self, position: int, world: np.ndarray, rgb: np.ndarray, camera_position: np.ndarray) -> None:
        self.add_reduced(position, self.reduce(world, rgb, camera_position))

    def reduce(self, world: np.ndarray, rgb: np.ndarray, camera_position: np.ndarray) -> ReducedFrame:
        """The costly part of ``add``, independent of the grid (threads may run it ahead)."""
        keys, sums, counts = reduce_frame(
            np.ascontiguousarray(world),
            np.ascontiguousarray(rgb),
            np.ascontiguousarray(camera_position, dtype=np.float64),
            float(self.voxel_size),
            _BITS,
            _OFFSET,
        )
        blocks = frame_blocks(sums, counts, float(self.block_size), _BITS, _OFFSET)
        return ReducedFrame(keys, sums, counts, blocks)

    def add_reduced(self, position: int, frame: ReducedFrame) -> None:
        bkeys = frame.block_keys
        self._block_pairs.append(np.stack([bkeys, np.full(len(bkeys), position, dtype=np.int64)], axis=1))
        if len(self._block_pairs) > 64:  # keep the pair list compact
            self._block_pairs = [np.unique(np.concatenate(self._block_pairs), axis=0)]
        self._reserve(self._rows + len(frame.keys))
        self._rows = grid_insert(
            self._table_keys,
            self._table_row,
            self._grid_keys,
            self._grid_sums,
            self._grid_counts,
            self._log2,
            self._rows,
            frame.keys,
            frame.sums,
            frame.counts,
        )
        self._in_order = None

    def _reserve(self, rows: int) -> None:
        """Room for ``rows`` grid rows: arrays grown by doubling, the hash table kept half empty."""
        if rows > len(self._grid_keys):
            size = max(rows, 2 * len(self._grid_keys))
            used = self._rows
            keys, sums, counts = self._grid_keys, self._grid_sums, self._grid_counts
            self._grid_keys = np.zeros(size, dtype=np.int64)
            self._grid_sums = np.zeros((size, 9), dtype=np.float64)
            self._grid_counts = np.zeros(size, dtype=np.int64)
            self._grid_keys[:used], self._grid_sums[:used], self._grid_counts[:used] = (
                keys[:used],
                sums[:used],
                counts[:used],
            )
        if 2 * rows > 1 << self._log2:
            while 2 * rows > 1 << self._log2:
                self._log2 += 1
            self._table_keys, self._table_row = grid_table(self._grid_keys[: self._rows], self._log2)

    def _sorted(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid's keys, sums and counts in key order (what segmentation and live ids expect)."""
        if self._in_order is None:
            order = np.argsort(self._grid_keys[: self._rows])
            self._in_order = (self._grid_keys[order], self._grid_sums[order], self._grid_counts[order])
        return self._in_order

    def finish(self, frame_ids: list[int]) -> FusedCloud:
        _, sums, counts = self._sorted()
        return self._cloud(sums, counts, frame_ids)

    def snapshot(self, frame_ids: list[int]) -> tuple[FusedCloud, np.ndarray]:
        """The cloud of the frames added so far and each point's voxel key, leaving the
        accumulator as it was: a live scene looks at its map many times, and its last ``finish``
        must be the very computation an upload of the same frames does (reading the grid does not
        change it: every frame's sums are added once, in frame order)."""
        keys, sums, counts = self._sorted()
        return self._cloud(sums, counts, frame_ids), keys

    def _cloud(self, sums: np.ndarray, counts: np.ndarray, frame_ids: list[int]) -> FusedCloud:
        points, colors, view_dirs, point_blocks = voxel_means(
            sums, counts, float(self.block_size), _BITS, _OFFSET
        )

        pairs = (
            np.unique(np.concatenate(self._block_pairs), axis=0)
            if self._block_pairs
            else np.zeros((0, 2), dtype=np.int64)
        )
        block_keys, pair_block = np.unique(pairs[:, 0], return_inverse=True)
        order = np.argsort(pair_block, kind="stable")
        indptr = np.zeros(len(block_keys) + 1, dtype=np.int64)
        np.cumsum(np.bincount(pair_block, minlength=len(block_keys)), out=indptr[1:])
        block_of_point = np.searchsorted(block_keys, point_blocks)
        # A voxel mean can sit across a block border from all its observations only by rounding;
        # clamp so the lookup stays valid (the depth test decides visibility anyway).
        block_of_point = np.clip(block_of_point, 0, max(len(block_keys) - 1, 0)).astype(np.int32)
        return FusedCloud(
            points=points,
            colors=colors,
            frame_ids=frame_ids,
            block_size=self.block_size,
            block_of_point=block_of_point,
            block_frames_indptr=indptr,
            block_frames=pairs[order, 1].astype(np.int32),
            view_dirs=view_dirs,
        )


def _read_ahead(frames: Iterable[Frame], depth: int = 2) -> Iterator[Frame]:
    """``frames``, the next ``depth`` of them decoded on a thread while this one is fused: the
    image decoders and fusion's kernels release the GIL, so decoding (~7-10 ms of a 640x480 frame)
    overlaps fusing. Errors of the source come out where its frame would have."""
    source = iter(frames)
    with ThreadPoolExecutor(1, thread_name_prefix="fusion-read-ahead") as pool:
        ahead = deque(pool.submit(next, source, None) for _ in range(depth))
        try:
            while (frame := ahead.popleft().result()) is not None:
                ahead.append(pool.submit(next, source, None))
                yield frame
        finally:
            for future in ahead:
                future.cancel()


def fuse_frames(
    frames: Iterable[Frame],
    voxel_size: float,
    depth_trunc: float,
    n_frames: int | None = None,
    provenance_block: float = 0.1,
    progress: ProgressFn | None = None,
) -> FusedCloud:
    """Back-project every frame, fold it into a voxel grid, return voxel means with provenance."""
    acc = VoxelAccumulator(voxel_size, max(provenance_block, voxel_size))
    frame_ids: list[int] = []
    for position, frame in enumerate(_read_ahead(frames)):
        world, rgb = backproject(frame, depth_trunc)
        acc.add(position, world, rgb, frame.world_T_camera[:3, 3])
        frame_ids.append(frame.index)
        if progress and n_frames:
            progress((position + 1) / n_frames)
    return acc.finish(frame_ids)
