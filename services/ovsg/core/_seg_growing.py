"""Compiled region growing with the semantics of PCL's RegionGrowing in smooth mode."""

from __future__ import annotations

import numba as nb
import numpy as np

# As in _seg_knn: OpenMP is thread-safe and loads without the outdated-TBB warning.
nb.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_JIT = dict(cache=True, nogil=True)


@nb.njit(parallel=True, **_JIT)
def keep_smooth_neighbours(nbr, normals, cos_threshold):
    """Move, in each row of nbr, the neighbours that pass PCL's angle test to the front.

    The test |n_p . n_q| >= cos_threshold (float32, as PCL) is the same for every visit of the edge
    p -> q, so it is done once here, in parallel, leaving region growing only the label checks
    (with 0.05 rad on the redkitchen cloud about 8 of 100 neighbours pass). Returns their counts.
    """
    n, k = nbr.shape
    n_smooth = np.empty(n, dtype=np.int32)
    for p in nb.prange(n):
        px, py, pz = normals[p, 0], normals[p, 1], normals[p, 2]
        m = 0
        for j in range(k):  # branch-free compaction in place (m <= j)
            q = nbr[p, j]
            dot = abs(px * normals[q, 0] + py * normals[q, 1] + pz * normals[q, 2])
            nbr[p, m] = q
            m += 1 if dot >= cos_threshold else 0
        n_smooth[p] = m
    return n_smooth


@nb.njit(**_JIT)
def grow_regions(nbr, n_smooth, curvature, seed_order, curvature_threshold):
    """PCL's smooth-mode region growing. Returns raw labels (creation order) and segment sizes.

    Seeds are visited in seed_order; a region grows breadth-first from its seed over the edges
    p -> q that passed the angle test (nbr[p, :n_smooth[p]]); an unlabelled q joins and is expanded
    further only when its curvature is <= curvature_threshold (PCL: "is a seed"). The region of a
    seed is the set reachable from it through unlabelled points, so the visiting order within a
    region does not change the result.
    """
    n = nbr.shape[0]
    labels = np.full(n, -1, dtype=np.int32)
    sizes = np.empty(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int32)  # every point is queued at most once over all regions
    n_segments = 0
    tail = 0
    for s in range(seed_order.shape[0]):
        seed = seed_order[s]
        if labels[seed] != -1:
            continue
        labels[seed] = n_segments
        head = tail
        queue[tail] = seed
        tail += 1
        size = 1
        while head < tail:
            p = queue[head]
            head += 1
            for j in range(n_smooth[p]):
                q = nbr[p, j]
                if labels[q] != -1:
                    continue
                labels[q] = n_segments
                size += 1
                if curvature[q] <= curvature_threshold:
                    queue[tail] = q
                    tail += 1
        sizes[n_segments] = size
        n_segments += 1
    return labels, sizes[:n_segments].copy()
