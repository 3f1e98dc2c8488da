"""The per-frame voxel reduction of fusion as one pass (numba): numpy's version built a (pixels, 6)
matrix, gathered it in key order and reduced it (~70 ms of a 640x480 frame), this sums in place
(~4x faster), which is what lets a live scene keep up with a sensor."""

from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, nogil=True)
def sum_runs(
    order: np.ndarray, sorted_keys: np.ndarray, world: np.ndarray, rgb: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per run of equal ``sorted_keys`` (``sorted_keys = keys[order]``): the key, the sums of
    x y z r g b of its pixels ``order[i]`` (added in that order) and their count."""
    n = len(order)
    runs = 0
    for i in range(n):
        if i == 0 or sorted_keys[i] != sorted_keys[i - 1]:
            runs += 1
    keys = np.empty(runs, np.int64)
    sums = np.zeros((runs, 6), np.float64)
    counts = np.zeros(runs, np.int64)
    r = -1
    for i in range(n):
        if i == 0 or sorted_keys[i] != sorted_keys[i - 1]:
            r += 1
            keys[r] = sorted_keys[i]
        p = order[i]
        for c in range(3):
            sums[r, c] += world[p, c]
            sums[r, 3 + c] += np.float64(rgb[p, c])
        counts[r] += 1
    return keys, sums, counts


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
