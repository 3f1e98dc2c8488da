"""Compiled kernels of the convex segmenter (see segmentation.segment_convex).

Everything works in the grid order of _seg_knn: nbr[p] are the k nearest neighbours of sorted point
p (itself first), in increasing distance.
"""

from __future__ import annotations

import numba as nb
import numpy as np

# As in _seg_knn: OpenMP is thread-safe and loads without the outdated-TBB warning.
nb.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_JIT = dict(cache=True, nogil=True)


@nb.njit(parallel=True, **_JIT)
def orient(normals, view_dirs):
    """Flip, in place, the normals that face away from the direction their point was seen from."""
    for p in nb.prange(normals.shape[0]):
        dot = (
            normals[p, 0] * view_dirs[p, 0]
            + normals[p, 1] * view_dirs[p, 1]
            + normals[p, 2] * view_dirs[p, 2]
        )
        if dot < 0.0:
            normals[p, 0], normals[p, 1], normals[p, 2] = -normals[p, 0], -normals[p, 1], -normals[p, 2]


@nb.njit(parallel=True, **_JIT)
def smooth_neighbours(nbr, m, normals, cos_threshold, out):
    """out[p, :count[p]]: those of the first m neighbours of p whose oriented normal is within the
    angle of p's (signed, unlike the paper's |n_p . n_q|: the two faces of a thin board differ)."""
    n = nbr.shape[0]
    count = np.empty(n, dtype=np.int32)
    for p in nb.prange(n):
        c = 0
        for j in range(m):
            q = nbr[p, j]
            dot = (
                normals[p, 0] * normals[q, 0] + normals[p, 1] * normals[q, 1] + normals[p, 2] * normals[q, 2]
            )
            out[p, c] = q
            c += 1 if dot >= cos_threshold else 0
        count[p] = c
    return count


@nb.njit(**_JIT)
def boundary_edges(nbr, m, labels, n_labels, mergeable, xyz, normals):
    """Every kNN edge p -> q (q among p's first m) between two mergeable patches: (pair key,
    convexity).

    Key a * n_labels + b with a < b. Convexity (n_p - n_q) . (x_p - x_q) / |x_p - x_q|: > 0 where the
    surface bends away from the viewer (convex), < 0 into a concave crease (LCCP's criterion, Stein
    et al. 2014, on the two points of the edge); on a sphere of radius r it is |x_p - x_q| / r.
    """
    n = nbr.shape[0]
    keys = np.empty(n * m, dtype=np.int64)
    convexity = np.empty(n * m, dtype=np.float32)
    e = 0
    for p in range(n):
        a = labels[p]
        if not mergeable[a]:
            continue
        for j in range(1, m):
            q = nbr[p, j]
            b = labels[q]
            if a == b or not mergeable[b]:
                continue
            dx, dy, dz = xyz[p, 0] - xyz[q, 0], xyz[p, 1] - xyz[q, 1], xyz[p, 2] - xyz[q, 2]
            length = np.sqrt(dx * dx + dy * dy + dz * dz)
            s = (
                (normals[p, 0] - normals[q, 0]) * dx
                + (normals[p, 1] - normals[q, 1]) * dy
                + (normals[p, 2] - normals[q, 2]) * dz
            )
            keys[e] = min(a, b) * n_labels + max(a, b)
            convexity[e] = s / max(length, 1e-12)
            e += 1
    return keys[:e], convexity[:e]


@nb.njit(**_JIT)
def absorb(nbr, m, labels, xyz, normals, max_gap, concave_tolerance, planes, plane_tol, planes_only, rounds):
    """Give each unlabelled point (-1) the most common label among its first m neighbours within
    max_gap over an edge that is not concave (convexity >= -concave_tolerance, see boundary_edges),
    repeatedly (a round reads the labels of the one before), so that fragments and stray points join
    the segment they lie against. A segment with a plane (planes[s] = unit normal,
    offset; NaN for none: the floor and walls) takes only points within plane_tol of it, so that it
    cannot eat the legs standing on it; with planes_only, only those segments absorb. Returns how
    many points stay unlabelled."""
    n = nbr.shape[0]
    current = labels.copy()
    gap2 = max_gap * max_gap
    seen = np.empty(m, dtype=np.int32)
    votes = np.empty(m, dtype=np.int32)
    for _ in range(rounds):
        previous = current.copy()
        changed = 0
        for p in range(n):
            if previous[p] >= 0:
                continue
            distinct = 0
            for j in range(1, m):
                q = nbr[p, j]
                label = previous[q]
                if label < 0:
                    continue
                dx, dy, dz = xyz[p, 0] - xyz[q, 0], xyz[p, 1] - xyz[q, 1], xyz[p, 2] - xyz[q, 2]
                d2 = dx * dx + dy * dy + dz * dz
                if d2 > gap2:
                    break  # neighbours come in increasing distance
                bend = (
                    (normals[p, 0] - normals[q, 0]) * dx
                    + (normals[p, 1] - normals[q, 1]) * dy
                    + (normals[p, 2] - normals[q, 2]) * dz
                )
                if bend < -concave_tolerance * np.sqrt(d2):
                    continue
                plane = planes[label]
                if np.isnan(plane[0]):
                    if planes_only:
                        continue
                else:
                    off = plane[0] * xyz[p, 0] + plane[1] * xyz[p, 1] + plane[2] * xyz[p, 2] + plane[3]
                    if abs(off) > plane_tol:
                        continue
                for i in range(distinct):
                    if seen[i] == label:
                        votes[i] += 1
                        break
                else:
                    seen[distinct] = label
                    votes[distinct] = 1
                    distinct += 1
            if distinct:
                best = 0
                for i in range(1, distinct):
                    if votes[i] > votes[best]:
                        best = i
                current[p] = seen[best]
                changed += 1
        if changed == 0:
            break
    labels[:] = current
    return np.count_nonzero(current < 0)


@nb.njit(**_JIT)
def grow_patches(smooth, n_smooth, normals, curvature, seed_order, curvature_threshold, cos_seed):
    """Region growing as _seg_growing.grow_regions, but a point joins only while its normal also
    stays within an angle of the seed's: a patch can follow a gently curved surface, not turn round
    the fillet that k-NN normals make of a crease. Returns labels (creation order) and sizes."""
    n = smooth.shape[0]
    labels = np.full(n, -1, dtype=np.int32)
    sizes = np.empty(n, dtype=np.int64)
    queue = np.empty(n, dtype=np.int32)
    n_patches = 0
    for s in range(seed_order.shape[0]):
        seed = seed_order[s]
        if labels[seed] != -1:
            continue
        sx, sy, sz = normals[seed, 0], normals[seed, 1], normals[seed, 2]
        labels[seed] = n_patches
        head, tail = 0, 1
        queue[0] = seed
        size = 1
        while head < tail:
            p = queue[head]
            head += 1
            for j in range(n_smooth[p]):
                q = smooth[p, j]
                if labels[q] != -1:
                    continue
                if sx * normals[q, 0] + sy * normals[q, 1] + sz * normals[q, 2] < cos_seed:
                    continue
                labels[q] = n_patches
                size += 1
                if curvature[q] <= curvature_threshold:
                    queue[tail] = q
                    tail += 1
        sizes[n_patches] = size
        n_patches += 1
    return labels, sizes[:n_patches].copy()
