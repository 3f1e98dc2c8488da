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
