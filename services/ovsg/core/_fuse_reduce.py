"""Fusion's numba kernels: back-projection, the per-frame voxel reduction (with the frame's
provenance blocks), the running grid, and the cloud read from it.

Both reductions are hash tables (open addressing on the packed voxel key) rather than sorts: numpy's
version argsorted every frame's ~300k packed keys and then re-sorted the whole grid with its
pending frames (argsort + reduceat over 9 float64 columns) every ~2 M rows, ~10 s of the 13 s of
100 redkitchen frames. A hash touches each pixel and each frame voxel once. numpy has no grouped
sum without a sort, and open3d's voxel grid neither keeps running sums nor provenance, hence by hand.

Summation order is what the numpy version did, so the results are bit for bit the same: a frame's
voxel sums add its pixels in row-major order, and the grid adds each frame's sums in frame order.
"""

from __future__ import annotations

import numba as nb
import numpy as np

_EMPTY = -1  # packed keys are non-negative (fusion offsets every axis)
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)  # Fibonacci hashing: spreads neighbouring voxel keys


@nb.njit(cache=True, nogil=True, inline="always")
def _find_slot(table_keys: np.ndarray, key: np.int64, shift: np.uint64, mask: int) -> np.int64:
    """The slot holding ``key``, or the empty one where it belongs (linear probing)."""
    s = np.int64((np.uint64(key) * _GOLDEN) >> shift)
    while table_keys[s] != key and table_keys[s] != _EMPTY:
        s = (s + 1) & mask
    return s


@nb.njit(cache=True, nogil=True)
def grid_table(grid_keys: np.ndarray, log2: int) -> tuple[np.ndarray, np.ndarray]:
    """A hash table of 2**log2 slots over ``grid_keys`` (unique): key and grid row per slot."""
    table_keys = np.full(1 << log2, _EMPTY, np.int64)
    table_row = np.empty(1 << log2, np.int32)  # grid rows: far below 2**31 voxels
    mask = (1 << log2) - 1
    shift = np.uint64(64 - log2)
    for r in range(len(grid_keys)):
        s = _find_slot(table_keys, grid_keys[r], shift, mask)  # keys are unique: an empty slot
        table_keys[s] = grid_keys[r]
        table_row[s] = r
    return table_keys, table_row


@nb.njit(cache=True, nogil=True)
def reduce_frame(
    world: np.ndarray, rgb: np.ndarray, camera: np.ndarray, voxel_size: float, bits: int, offset: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame's voxels: sorted unique packed keys of ``floor(world / voxel_size)``, the sums of
    x y z r g b of their pixels (added in pixel order) and ``camera`` times their pixel count, and
    their pixel counts."""
    n = world.shape[0]
    # As many slots as pixels: a frame has ~4x fewer voxels, so the table stays ~1/4 full (2n
    # slots were 1.7x slower: page faults of the fresh allocation, cache misses). A frame of
    # mostly distinct voxels regrows it at 3/4 full.
    log2 = 4
    while (1 << log2) < n:
        log2 += 1
    voxel_keys = np.empty(n, np.int64)
    sums = np.empty((n, 6), np.float64)  # rows zeroed as their voxel appears
    counts = np.empty(n, np.int64)
    table_keys, table_voxel = grid_table(voxel_keys[:0], log2)
    p, m = 0, 0
    while True:
        p, m = _reduce_pixels(
            world,
            rgb,
            voxel_size,
            bits,
            offset,
            table_keys,
            table_voxel,
            log2,
            p,
            m,
            voxel_keys,
            sums,
            counts,
        )
        if p == n:
            break
        log2 += 1
        table_keys, table_voxel = grid_table(voxel_keys[:m], log2)
    order = np.argsort(voxel_keys[:m])
    out = np.empty((m, 9), np.float64)
    for j in range(m):
        v = order[j]
        out[j, :6] = sums[v]
        for c in range(3):  # the camera once per voxel (weighted by its pixels), not per pixel
            out[j, 6 + c] = np.float64(counts[v]) * camera[c]
    return voxel_keys[:m][order], out, counts[:m][order]


@nb.njit(cache=True, nogil=True)
def frame_blocks(
    sums: np.ndarray, counts: np.ndarray, block_size: float, bits: int, offset: int
) -> np.ndarray:
    """Sorted unique packed keys of the blocks the frame's voxel centres fall in (cheaper than
    from every pixel). Voxels come in key order, so neighbours mostly repeat the last block."""
    candidates = np.empty(len(counts), np.int64)
    n, last = 0, np.int64(_EMPTY)
    for j in range(len(counts)):
        key = np.int64(0)
        for c in range(3):
            centre = sums[j, c] / np.float64(counts[j])
            key = (key << bits) | (np.int64(np.floor(centre / block_size)) + offset)
        if key != last:
            candidates[n] = key
            n += 1
            last = key
    return np.unique(candidates[:n])


@nb.njit(cache=True, nogil=True)
def _reduce_pixels(
    world: np.ndarray,
    rgb: np.ndarray,
    voxel_size: float,
    bits: int,
    offset: int,
    table_keys: np.ndarray,
    table_voxel: np.ndarray,
    log2: int,
    p: int,
    m: int,
    voxel_keys: np.ndarray,
    sums: np.ndarray,
    counts: np.ndarray,
) -> tuple[int, int]:
    """``reduce_frame``'s loop from pixel p with m voxels so far, until the last pixel or the table
    is 3/4 full; returns (next pixel, voxels). Its own function: numba keeps the arrays in
    registers only where the loop never rebinds them."""
    shift = np.uint64(64 - log2)
    mask = (1 << log2) - 1
    full = 3 * (1 << log2) // 4
    last_key, last_voxel = np.int64(_EMPTY), np.int64(-1)
    while p < len(world) and m < full:
        key = np.int64(0)
        for c in range(3):
            key = (key << bits) | (np.int64(np.floor(world[p, c] / voxel_size)) + offset)
        if key == last_key:  # image neighbours mostly share a voxel: skip the probe
            v = last_voxel
        else:
            s = _find_slot(table_keys, key, shift, mask)
            if table_keys[s] == _EMPTY:
                table_keys[s] = key
                table_voxel[s] = m
                voxel_keys[m] = key
                sums[m, :] = 0.0
                counts[m] = 0
                m += 1
            v = table_voxel[s]
            last_key, last_voxel = key, v
        for c in range(3):
            sums[v, c] += world[p, c]
            sums[v, 3 + c] += np.float64(rgb[p, c])
        counts[v] += 1
        p += 1
    return p, m


@nb.njit(cache=True, nogil=True)
def grid_insert(
    table_keys: np.ndarray,
    table_row: np.ndarray,
    grid_keys: np.ndarray,
    grid_sums: np.ndarray,
    grid_counts: np.ndarray,
    log2: int,
    n_rows: int,
    keys: np.ndarray,
    sums: np.ndarray,
    counts: np.ndarray,
) -> int:
    """Add a frame's voxel rows to the running grid; returns the grid's new row count. The caller
    keeps the table (2**log2 slots) at most half full and the grid arrays long enough for every
    new key."""
    mask = (1 << log2) - 1
    shift = np.uint64(64 - log2)
    for j in range(len(keys)):
        key = keys[j]
        s = _find_slot(table_keys, key, shift, mask)
        if table_keys[s] == _EMPTY:
            table_keys[s] = key
            table_row[s] = n_rows
            grid_keys[n_rows] = key
            n_rows += 1
        r = table_row[s]
        for c in range(sums.shape[1]):
            grid_sums[r, c] += sums[j, c]
        grid_counts[r] += counts[j]
    return n_rows


@nb.njit(cache=True, nogil=True)
def voxel_means(
    sums: np.ndarray, counts: np.ndarray, block_size: float, bits: int, offset: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per voxel row: the mean point (float32), the mean colour rounded (uint8), the unit direction
    from the point towards the mean camera (float32) and the packed key of the block the float32
    point falls in; numpy's formulas in one pass (no (N, 9) temporaries), the same bits."""
    n = len(counts)
    points = np.empty((n, 3), np.float32)
    colors = np.empty((n, 3), np.uint8)
    view_dirs = np.empty((n, 3), np.float32)
    blocks = np.empty(n, np.int64)
    towards = np.empty(3, np.float64)
    for r in range(n):
        count = np.float64(max(counts[r], 1))
        norm2 = 0.0
        key = np.int64(0)
        for c in range(3):
            point = sums[r, c] / count
            points[r, c] = np.float32(point)
            colors[r, c] = np.uint8(min(max(np.rint(sums[r, 3 + c] / count), 0.0), 255.0))
            towards[c] = sums[r, 6 + c] / count - point
            norm2 += towards[c] * towards[c]
            key = (key << bits) | (np.int64(np.floor(np.float64(points[r, c]) / block_size)) + offset)
        norm = max(np.sqrt(norm2), 1e-12)
        for c in range(3):
            view_dirs[r, c] = np.float32(towards[c] / norm)
        blocks[r] = key
    return points, colors, view_dirs, blocks


@nb.njit(cache=True, nogil=True)
def backproject_pixels(
    depth: np.ndarray, depth_trunc: float, K: np.ndarray, pose: np.ndarray, color: np.ndarray, Kc: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``fusion.backproject`` in one pass: the valid pixels in row-major order, their world points
    and their colours sampled through the colour intrinsics."""
    h, w = depth.shape
    hc, wc = color.shape[0], color.shape[1]
    n = 0
    for v in range(h):
        for u in range(w):
            d = depth[v, u]
            if d > 0 and d <= depth_trunc and np.isfinite(d):
                n += 1
    world = np.empty((n, 3), np.float64)
    rgb = np.empty((n, 3), np.uint8)
    i = 0
    for v in range(h):
        for u in range(w):
            d = depth[v, u]
            if not (d > 0 and d <= depth_trunc and np.isfinite(d)):
                continue
            z = np.float64(d)
            x = (u - K[0, 2]) * z / K[0, 0]
            y = (v - K[1, 2]) * z / K[1, 1]
            for r in range(3):
                world[i, r] = x * pose[r, 0] + y * pose[r, 1] + z * pose[r, 2] + pose[r, 3]
            uc = min(max(np.int64(np.rint(x / z * Kc[0, 0] + Kc[0, 2])), 0), wc - 1)
            vc = min(max(np.int64(np.rint(y / z * Kc[1, 1] + Kc[1, 2])), 0), hc - 1)
            for c in range(3):
                rgb[i, c] = color[vc, uc, c]
            i += 1
    return world, rgb
