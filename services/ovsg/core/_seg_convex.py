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


@nb.njit(**_JIT)
def colour_apart(chroma, p, q, tol):
    """Whether points p and q differ in chromaticity (see segmentation._chromaticity) by more than
    tol (L1): a yellow ball and the grey table under it, however smoothly their normals join."""
    d = abs(chroma[p, 0] - chroma[q, 0]) + abs(chroma[p, 1] - chroma[q, 1]) + abs(chroma[p, 2] - chroma[q, 2])
    return d > tol


@nb.njit(**_JIT)
def boundary_edges(nbr, m, labels, n_labels, mergeable, xyz, normals):
    """Every kNN edge p -> q (q among p's first m) between two mergeable patches: (pair key,
    convexity, p, q).

    Key a * n_labels + b with a < b. Convexity (n_p - n_q) . (x_p - x_q) / |x_p - x_q|: > 0 where the
    surface bends away from the viewer (convex), < 0 into a concave crease (LCCP's criterion, Stein
    et al. 2014, on the two points of the edge); on a sphere of radius r it is |x_p - x_q| / r.
    """
    n = nbr.shape[0]
    keys = np.empty(n * m, dtype=np.int64)
    convexity = np.empty(n * m, dtype=np.float32)
    tails = np.empty(n * m, dtype=np.int32)
    heads = np.empty(n * m, dtype=np.int32)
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
            tails[e], heads[e] = p, q
            e += 1
    return keys[:e], convexity[:e], tails[:e], heads[:e]


@nb.njit(**_JIT)
def absorb(
    nbr,
    m,
    labels,
    xyz,
    normals,
    chroma,
    max_gap,
    concave_tolerance,
    colour_tol,
    planes,
    plane_tol,
    planes_only,
    rounds,
):
    """Give each unlabelled point (-1) the most common label among its first m neighbours within
    max_gap over an edge that is not concave (convexity >= -concave_tolerance, see boundary_edges)
    and joins points of like colour (see colour_apart),
    repeatedly (a round reads the labels of the one before), so that fragments and stray points join
    the segment they lie against. A segment with a plane (planes[s] = unit normal,
    offset; NaN for none: the floor and walls) takes only points within plane_tol of it, so that it
    cannot eat the legs standing on it; with planes_only, only those segments absorb. Returns how
    many points stay unlabelled."""
    current = labels.copy()
    todo = np.flatnonzero(current < 0).astype(np.int32)
    gained = np.empty(todo.shape[0], dtype=np.int32)  # the labels a round hands out, set after it
    gap2 = max_gap * max_gap
    seen = np.empty(m, dtype=np.int32)
    votes = np.empty(m, dtype=np.int32)
    # Round in which each point got its label (0: before); a point none of whose neighbours was
    # labelled in the last round cannot vote differently from then, and is skipped.
    stamp = np.zeros(current.shape[0], dtype=np.int32)
    for r in range(1, rounds + 1):
        changed = 0
        for t in range(todo.shape[0]):
            p = todo[t]
            gained[t] = -1
            if r > 1:
                fresh = False
                for j in range(1, m):
                    if stamp[nbr[p, j]] == r - 1:
                        fresh = True
                        break
                if not fresh:
                    continue
            distinct = 0
            for j in range(1, m):
                q = nbr[p, j]
                label = current[q]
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
                if bend < -concave_tolerance * np.sqrt(d2) or colour_apart(chroma, p, q, colour_tol):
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
                gained[t] = seen[best]
                changed += 1
        if changed == 0:
            break
        kept = 0
        for t in range(todo.shape[0]):
            if gained[t] >= 0:
                current[todo[t]] = gained[t]
                stamp[todo[t]] = r
            else:
                todo[kept] = todo[t]
                kept += 1
        todo = todo[:kept]
    labels[:] = current
    return todo.shape[0]


@nb.njit(**_JIT)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]  # path halving
        i = parent[i]
    return i


@nb.njit(**_JIT)
def unlabelled_parts(nbr, m, labels, xyz, normals, chroma, max_gap, concave_tolerance, colour_tol):
    """Connected parts of the unlabelled points (-1) over their first m neighbours within max_gap,
    along edges that are not concave and join points of like colour (union-find). Returns a part
    root per point (-1 if labelled)."""
    n = nbr.shape[0]
    parent = np.arange(n, dtype=np.int32)
    gap2 = max_gap * max_gap
    for p in range(n):
        if labels[p] >= 0:
            continue
        for j in range(1, m):
            q = nbr[p, j]
            if labels[q] >= 0:
                continue
            dx, dy, dz = xyz[p, 0] - xyz[q, 0], xyz[p, 1] - xyz[q, 1], xyz[p, 2] - xyz[q, 2]
            d2 = dx * dx + dy * dy + dz * dz
            if d2 > gap2:
                break
            bend = (
                (normals[p, 0] - normals[q, 0]) * dx
                + (normals[p, 1] - normals[q, 1]) * dy
                + (normals[p, 2] - normals[q, 2]) * dz
            )
            if bend < -concave_tolerance * np.sqrt(d2) or colour_apart(chroma, p, q, colour_tol):
                continue
            a, b = _root(parent, p), _root(parent, q)
            if a != b:
                parent[max(a, b)] = min(a, b)
    out = np.full(n, -1, dtype=np.int32)
    for p in range(n):
        if labels[p] < 0:
            out[p] = _root(parent, p)
    return out


@nb.njit(**_JIT)
def grow_patches(
    nbr, normals, curvature, seed_order, cos_step, curvature_threshold, cos_seed, chroma, colour_tol
):
    """Region growing as _seg_growing.grow_regions, on oriented normals: q joins p's patch when
    n_p . n_q >= cos_step (signed, unlike the paper's |n_p . n_q|: the two faces of a thin board
    differ) and n_seed . n_q >= cos_seed, so that a patch can follow a gently curved surface but not
    turn round the fillet that k-NN normals make of a crease; q expands further only when its
    curvature is <= curvature_threshold. Returns labels (creation order) and sizes."""
    n, k = nbr.shape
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
            px, py, pz = normals[p, 0], normals[p, 1], normals[p, 2]
            for j in range(k):
                q = nbr[p, j]
                if labels[q] != -1:
                    continue
                qx, qy, qz = normals[q, 0], normals[q, 1], normals[q, 2]
                if px * qx + py * qy + pz * qz < cos_step or sx * qx + sy * qy + sz * qz < cos_seed:
                    continue
                if colour_apart(chroma, p, q, colour_tol):
                    continue
                labels[q] = n_patches
                size += 1
                if curvature[q] <= curvature_threshold:
                    queue[tail] = q
                    tail += 1
        sizes[n_patches] = size
        n_patches += 1
    return labels, sizes[:n_patches].copy()
