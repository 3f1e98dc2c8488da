"""Compiled exact k-NN on a uniform grid, fused with normal and curvature estimation.

Hand-written (numba) because no library in the stack is fast enough at k = 100 on a million points:
scipy's cKDTree takes 16 s with 2 workers on the benchmark cloud, open3d's KD-tree answers one
query per call, and library eigen solvers would need an (N, 3, 3) covariance array first. The
search exploits the bounded density of a voxel-downsampled cloud; covariance and eigen step run
while the neighbours are still in cache.

Grid layout: points are sorted by cell key (x * ny + y) * nz + z (a counting sort), so the cells of
one (x, y) column that a search region spans are one contiguous run of the sorted arrays. Each
occupied cell is a block of queries sharing one buffer of candidates: the points within a radius
of the block's bounding box.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from ._seg_compress import compact

# OpenMP first: thread-safe (the worker may segment from several threads) and, unlike an outdated
# TBB, it loads without a warning.
nb.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_JIT = dict(cache=True, nogil=True)
RADIUS_MARGIN = 1.15  # search radius of a block = this x the previous block's widest k-th distance


@nb.njit(**_JIT)
def _cell_key(x, y, z, origin, h, dims):
    """Key (cx * ny + cy) * nz + cz of the cell holding (x, y, z), clamped to the grid."""
    cx = min(max(int(math.floor((x - origin[0]) / h)), 0), dims[0] - 1)
    cy = min(max(int(math.floor((y - origin[1]) / h)), 0), dims[1] - 1)
    cz = min(max(int(math.floor((z - origin[2]) / h)), 0), dims[2] - 1)
    return (cx * dims[1] + cy) * dims[2] + cz


@nb.njit(**_JIT)
def occupied_cells(points: np.ndarray, origin: np.ndarray, h: float, dims: np.ndarray) -> int:
    """Number of distinct cells of size h (grid from origin, dims cells per axis) holding points."""
    seen = np.zeros((dims[0] * dims[1] * dims[2] + 7) // 8, dtype=np.uint8)
    count = 0
    for i in range(points.shape[0]):
        key = _cell_key(points[i, 0], points[i, 1], points[i, 2], origin, h, dims)
        byte, bit = key >> 3, np.uint8(1 << (key & 7))
        if seen[byte] & bit == 0:
            seen[byte] |= bit
            count += 1
    return count


@nb.njit(**_JIT)
def sort_by_cell(points: np.ndarray, origin: np.ndarray, h: float, dims: np.ndarray):
    """Counting sort of the points by cell key. Returns (order, cell_start, xs, ys, zs).

    order: sorted position -> input index; the points of cell c are sorted positions
    cell_start[c] to cell_start[c + 1]; xs, ys, zs: the coordinates in sorted order.
    """
    n = points.shape[0]
    keys = np.empty(n, dtype=np.int64)
    cell_start = np.zeros(dims[0] * dims[1] * dims[2] + 1, dtype=np.int32)
    for i in range(n):
        keys[i] = _cell_key(points[i, 0], points[i, 1], points[i, 2], origin, h, dims)
        cell_start[keys[i] + 1] += 1
    for c in range(cell_start.shape[0] - 1):
        cell_start[c + 1] += cell_start[c]
    fill = cell_start[:-1].copy()
    order = np.empty(n, dtype=np.int32)
    xs = np.empty(n, dtype=np.float32)
    ys = np.empty(n, dtype=np.float32)
    zs = np.empty(n, dtype=np.float32)
    for i in range(n):
        at = fill[keys[i]]
        fill[keys[i]] += 1
        order[at] = i
        xs[at], ys[at], zs[at] = points[i, 0], points[i, 1], points[i, 2]
    return order, cell_start, xs, ys, zs


@nb.njit(**_JIT)
def _new_buffers(cap):
    """Candidate buffers: x, y, z, sorted index, squared distance; the nearest (d2, buffer position);
    sort keys for the tie fallback."""
    f32, i32 = np.float32, np.int32
    return (
        np.empty(cap, f32), np.empty(cap, f32), np.empty(cap, f32), np.empty(cap, i32), np.empty(cap, f32),
        np.empty(cap, f32), np.empty(cap, i32), np.empty(cap, np.uint64),
    )  # fmt: skip


@nb.njit(**_JIT)
def _cell_span(lo, hi, origin, h, n_cells):
    """First and last cell along an axis meeting [lo, hi], border cells reaching to infinity."""
    first = min(max(int(math.floor((lo - origin) / h)), 0), n_cells - 1)
    last = min(max(int(math.floor((hi - origin) / h)), 0), n_cells - 1)
    return first, last


@nb.njit(**_JIT)
def _gap(cell, n_cells, lo, hi, origin, h):
    """Distance along an axis between [lo, hi] and a cell, border cells reaching to infinity."""
    below = origin + cell * h - hi if cell > 0 else -np.inf
    above = lo - (origin + (cell + 1) * h) if cell < n_cells - 1 else -np.inf
    return max(below, above, 0.0)


@nb.njit(**_JIT)
def _fill(lo_x, lo_y, lo_z, hi_x, hi_y, hi_z, radius, xs, ys, zs, iota, grid, buffers):
    """Buffer the points within distance radius of the box [lo, hi]; returns (count, buffers).

    They lie in the cells within radius of the box; per (x, y) column those form one run of the
    sorted arrays, whose points are then filtered (whole cells would add a cell's width all round).
    Points beyond the grid were clamped into its border cells, so border cells count as reaching
    to infinity. Buffers that could overflow are replaced by larger ones first.
    """
    cell_start, dims, origin, h = grid
    nx, ny, nz = dims[0], dims[1], dims[2]
    ox, oy, oz = origin[0], origin[1], origin[2]
    r = radius * (1.0 + 1e-6)  # margin for rounding (cell bounds, float32 distances)
    r2 = np.float32(r * r)
    x0, x1 = _cell_span(lo_x - r, hi_x + r, ox, h, nx)
    y0, y1 = _cell_span(lo_y - r, hi_y + r, oy, h, ny)
    bx, by, bz, bid = buffers[0], buffers[1], buffers[2], buffers[3]
    count = 0
    for x in range(x0, x1 + 1):
        gx = _gap(x, nx, lo_x, hi_x, ox, h)
        for y in range(y0, y1 + 1):
            gy = _gap(y, ny, lo_y, hi_y, oy, h)
            left = r * r - gx * gx - gy * gy
            if left < 0.0:
                continue
            dz = math.sqrt(left)
            z0, z1 = _cell_span(lo_z - dz, hi_z + dz, oz, h, nz)
            base = (x * ny + y) * nz
            start, end = cell_start[base + z0], cell_start[base + z1 + 1]
            m = end - start
            if count + m > bid.shape[0]:
                grown = _new_buffers(2 * (count + m))
                for j in range(count):
                    grown[0][j], grown[1][j], grown[2][j], grown[3][j] = bx[j], by[j], bz[j], bid[j]
                buffers = grown
                bx, by, bz, bid = buffers[0], buffers[1], buffers[2], buffers[3]
            gap2 = buffers[4]  # free until the search: squared distances to the box
            for j in range(m):
                ex = max(lo_x - xs[start + j], xs[start + j] - hi_x, 0.0)
                ey = max(lo_y - ys[start + j], ys[start + j] - hi_y, 0.0)
                ez = max(lo_z - zs[start + j], zs[start + j] - hi_z, 0.0)
                gap2[j] = ex * ex + ey * ey + ez * ez
            compact(gap2, m, r2, xs, start, bx, count)
            compact(gap2, m, r2, ys, start, by, count)
            compact(gap2, m, r2, zs, start, bz, count)
            count += compact(gap2, m, r2, iota, start, bid, count)
    return count, buffers


@nb.njit(**_JIT)
def _select_smallest(keys: np.ndarray, n: int, k: int) -> None:
    """Partially reorder keys[:n] so that keys[:k] holds the k smallest (Hoare's select)."""
    lo, hi, kth = 0, n - 1, k - 1
    while lo < hi:
        a, b, c = keys[lo], keys[(lo + hi) >> 1], keys[hi]
        pivot = max(min(a, b), min(max(a, b), c))  # median of three
        i, j = lo, hi
        while i <= j:
            while keys[i] < pivot:
                i += 1
            while keys[j] > pivot:
                j -= 1
            if i <= j:
                keys[i], keys[j] = keys[j], keys[i]
                i += 1
                j -= 1
        if kth <= j:
            hi = j
        elif kth >= i:
            lo = i
        else:
            break


@nb.njit(**_JIT)
def _count_within(values, n, limit):
    c = 0
    for j in range(n):  # branch-free: vectorises
        c += 1 if values[j] <= limit else 0
    return c


@nb.njit(**_JIT)
def _knn_in_buffer(bx, by, bz, n, qx, qy, qz, k, radius2, d2, near_d2, near_pos, keys, iota):
    """The k nearest of the n buffered points to q, if all of them lie within radius2 (squared).

    Leaves their buffer positions in near_pos[:k] and returns the squared k-th distance, or -1 when
    fewer than k points lie within radius2. A comparison-based selection (quickselect) mispredicts
    about every other branch on such data, so the k-th distance is located by counting instead:
    the points within the radius are compacted, then vectorised counts of those under a threshold
    steer the threshold (Illinois variant of regula falsi) until exactly k lie under it. Exact ties
    at the k-th distance (regular synthetic grids) stall the search; those fall back to quickselect.
    """
    for j in range(n):
        dx = bx[j] - qx
        dy = by[j] - qy
        dz = bz[j] - qz
        d2[j] = dx * dx + dy * dy + dz * dz
    limit = np.float32(min(radius2, 3.0e38))
    if limit >= 3.0e38:  # unbounded: start the search from the farthest candidate
        limit = np.float32(0.0)
        for j in range(n):
            limit = max(limit, d2[j])
    m = compact(d2, n, limit, iota, 0, near_pos, 0)  # the points within the radius
    compact(d2, n, limit, d2, 0, near_d2, 0)
    if m < k:
        return -1.0
    lo, f_lo = np.float32(-1.0), -(k + 0.5)  # f = count under the threshold - (k + 0.5)
    hi, f_hi, count_hi = limit, m - (k + 0.5), m
    retained = 0
    # First guess: counts grow about like d2^1.25 in these clouds (surfaces blurred by depth noise).
    t = np.float32(limit * ((k + 0.5) / m) ** 0.8)
    while count_hi != k:
        if not lo < t < hi:
            t = np.float32(0.5 * (lo + hi))
            if not lo < t < hi:
                break  # ties: no threshold separates the k-th from the (k+1)-th
        c = _count_within(near_d2, m, t)
        if c < k:
            lo, f_lo = t, c - (k + 0.5)
            if retained == -1:
                f_hi *= 0.5
            retained = -1
        else:
            hi, f_hi, count_hi = t, c - (k + 0.5), c
            if retained == 1:
                f_lo *= 0.5
            retained = 1
        t = np.float32((lo * f_hi - hi * f_lo) / (f_hi - f_lo))
    compact(near_d2, m, hi, near_pos, 0, near_pos, 0)  # in place: each chunk is read before written
    kept = compact(near_d2, m, hi, near_d2, 0, near_d2, 0)
    if kept > k:  # tie fallback: order by (distance, position) and keep the first k
        for j in range(kept):
            distance_bits = np.uint64(near_d2[j : j + 1].view(np.uint32)[0])
            keys[j] = (distance_bits << np.uint64(32)) | np.uint64(near_pos[j])
        _select_smallest(keys, kept, k)
        for j in range(k):
            near_pos[j] = np.int32(keys[j] & np.uint64(0xFFFFFFFF))
            near_d2[j] = d2[near_pos[j]]
    kth = np.float32(0.0)
    for j in range(k):
        kth = max(kth, near_d2[j])
    return kth


@nb.njit(**_JIT)
def _smallest_eigenpair(a00, a01, a02, a11, a12, a22):
    """Smallest eigenvalue and its unit eigenvector of a symmetric 3x3 matrix (float64).

    Closed-form roots of the characteristic cubic on the max-scaled matrix, then the eigenvector as
    the largest cross product of two rows of (A - lambda I): the method of PCL's eigen33, in double.
    """
    scale = max(abs(a00), abs(a01), abs(a02), abs(a11), abs(a12), abs(a22))
    if scale <= 1e-300:
        return 0.0, 0.0, 0.0, 1.0
    inv = 1.0 / scale
    a00, a01, a02, a11, a12, a22 = a00 * inv, a01 * inv, a02 * inv, a11 * inv, a12 * inv, a22 * inv
    c2 = a00 + a11 + a22
    c1 = a00 * a11 - a01 * a01 + a00 * a22 - a02 * a02 + a11 * a22 - a12 * a12
    c0 = a00 * a11 * a22 + 2.0 * a01 * a02 * a12 - a00 * a12 * a12 - a11 * a02 * a02 - a22 * a01 * a01
    c2_3 = c2 / 3.0
    a_3 = min((c1 - c2 * c2_3) / 3.0, 0.0)
    half_b = 0.5 * (c0 + c2_3 * (2.0 * c2_3 * c2_3 - c1))
    q = min(half_b * half_b + a_3 * a_3 * a_3, 0.0)
    rho = math.sqrt(-a_3)
    theta = math.atan2(math.sqrt(-q), half_b) / 3.0
    cos_t, sin_t = math.cos(theta), math.sin(theta)
    s3 = math.sqrt(3.0)
    lam = min(c2_3 + 2.0 * rho * cos_t, c2_3 - rho * (cos_t + s3 * sin_t), c2_3 - rho * (cos_t - s3 * sin_t))
    lam = max(lam, 0.0)  # a covariance is positive semi-definite; clamp rounding below zero
    r0x, r0y, r0z = a00 - lam, a01, a02
    r1x, r1y, r1z = a01, a11 - lam, a12
    r2x, r2y, r2z = a02, a12, a22 - lam
    best = -1.0
    nx = ny = nz = 0.0
    for u, v in ((0, 1), (0, 2), (1, 2)):
        ux, uy, uz = (r0x, r0y, r0z) if u == 0 else (r1x, r1y, r1z)
        vx, vy, vz = (r1x, r1y, r1z) if v == 1 else (r2x, r2y, r2z)
        px, py, pz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        norm2 = px * px + py * py + pz * pz
        if norm2 > best:
            best, nx, ny, nz = norm2, px, py, pz
    if best <= 0.0:  # (near-)isotropic: every direction is an eigenvector
        return lam * scale, 0.0, 0.0, 1.0
    inv = 1.0 / math.sqrt(best)
    return lam * scale, nx * inv, ny * inv, nz * inv


@nb.njit(fastmath=True, **_JIT)  # reassociated sums: no serial add chains; still deterministic
def _normal_from_neighbours(bx, by, bz, positions, k, qx, qy, qz):
    """Normal and curvature of the k buffered points at positions[:k] from their 1/k covariance.

    Offsets from the query keep the one-pass covariance precise (PCL likewise shifts by the first
    neighbour, the query itself).
    """
    s_x = s_y = s_z = s_xx = s_xy = s_xz = s_yy = s_yz = s_zz = 0.0
    for j in range(k):
        p = positions[j]
        x = np.float64(bx[p]) - qx
        y = np.float64(by[p]) - qy
        z = np.float64(bz[p]) - qz
        s_x += x
        s_y += y
        s_z += z
        s_xx += x * x
        s_xy += x * y
        s_xz += x * z
        s_yy += y * y
        s_yz += y * z
        s_zz += z * z
    inv = 1.0 / k
    mx, my, mz = s_x * inv, s_y * inv, s_z * inv
    a00, a01, a02 = s_xx * inv - mx * mx, s_xy * inv - mx * my, s_xz * inv - mx * mz
    a11, a12, a22 = s_yy * inv - my * my, s_yz * inv - my * mz, s_zz * inv - mz * mz
    lam, nx, ny, nz = _smallest_eigenpair(a00, a01, a02, a11, a12, a22)
    trace = a00 + a11 + a22
    curvature = abs(lam / trace) if trace != 0.0 else 0.0
    return nx, ny, nz, curvature


@nb.njit(**_JIT)
def _bounds(xs, ys, zs, first, last):
    """Bounding box (lo x y z, hi x y z) of the points first..last-1."""
    lo_x = hi_x = xs[first]
    lo_y = hi_y = ys[first]
    lo_z = hi_z = zs[first]
    for q in range(first + 1, last):
        lo_x, hi_x = min(lo_x, xs[q]), max(hi_x, xs[q])
        lo_y, hi_y = min(lo_y, ys[q]), max(hi_y, ys[q])
        lo_z, hi_z = min(lo_z, zs[q]), max(hi_z, zs[q])
    return lo_x, lo_y, lo_z, hi_x, hi_y, hi_z


@nb.njit(**_JIT, inline="always")
def _search(bufs, n, qx, qy, qz, k, radius2, iota):
    """_knn_in_buffer on a buffers tuple (inlined: a call taking the tuple would pay refcounts)."""
    x, y, z, _, d2, near_d2, near_pos, keys = bufs
    return _knn_in_buffer(x, y, z, n, qx, qy, qz, k, radius2, d2, near_d2, near_pos, keys, iota)


@nb.njit(**_JIT)
def _knn_blocks(blocks, xs, ys, zs, iota, grid, k, block_start, viewpoint, out_nbr, out_normal, out_curv):
    """k-NN and normals of the queries of blocks [blocks[0], blocks[1]); returns the number of redos."""
    cell_start, dims, origin, h = grid
    shared = _new_buffers(4096)  # the block's candidates: within `radius` of its points' bounding box
    extra = _new_buffers(4096)  # a wider region around one query whose k-th neighbour lies beyond
    radius = 3.0 * h
    redone = 0
    for b in range(blocks[0], blocks[1]):
        first, last = block_start[b], block_start[b + 1]
        lo_x, lo_y, lo_z, hi_x, hi_y, hi_z = _bounds(xs, ys, zs, first, last)
        count, shared = _fill(lo_x, lo_y, lo_z, hi_x, hi_y, hi_z, radius, xs, ys, zs, iota, grid, shared)
        widest2 = 0.0
        for q in range(first, last):
            qx, qy, qz = xs[q], ys[q], zs[q]
            bufs, n_cand, reach = shared, count, radius
            kth = _search(bufs, n_cand, qx, qy, qz, k, reach * reach, iota)
            while kth < 0.0:
                # Some of the k nearest may lie beyond `reach`: search the region around q alone, 30%
                # wider first, then out to the k-th distance among the candidates at hand (>= the
                # true k-th distance), which guarantees that it holds all k nearest.
                redone += 1
                if reach == radius:
                    reach = 1.3 * radius
                elif n_cand >= k:
                    reach = max(1.3 * reach, math.sqrt(_search(bufs, n_cand, qx, qy, qz, k, np.inf, iota)))
                else:
                    reach = 2.0 * reach
                n_cand, extra = _fill(qx, qy, qz, qx, qy, qz, reach, xs, ys, zs, iota, grid, extra)
                bufs = extra
                kth = _search(bufs, n_cand, qx, qy, qz, k, reach * reach, iota)
            widest2 = max(widest2, kth)
            ids, near = bufs[3], bufs[6]
            for j in range(k):
                out_nbr[q, j] = ids[near[j]]
            nx, ny, nz, curvature = _normal_from_neighbours(bufs[0], bufs[1], bufs[2], near, k, qx, qy, qz)
            if (viewpoint[0] - qx) * nx + (viewpoint[1] - qy) * ny + (viewpoint[2] - qz) * nz < 0.0:
                nx, ny, nz = -nx, -ny, -nz
            out_normal[q, 0], out_normal[q, 1], out_normal[q, 2] = nx, ny, nz
            out_curv[q] = curvature
        # The next cell is usually adjacent with a similar density: aim a little beyond this one's
        # widest k-th distance (a miss costs a redo, an overshoot costs candidates).
        radius = max(math.sqrt(widest2) * RADIUS_MARGIN, 0.5 * h)
    return redone


@nb.njit(parallel=True, **_JIT)
def knn_normals(xs, ys, zs, grid, k, block_start, viewpoint, out_nbr, out_normal, out_curv):
    """Exact k nearest neighbours (the point itself included) of every sorted point, and its normal.

    xs, ys, zs: float32 coordinates of the points sorted by cell; grid: (cell_start, dims, origin,
    h); block_start: starts of the occupied cells (+ N at the end). The queries of a cell share the
    candidates within a radius of their bounding box, the radius predicted from the previous cell;
    a query with fewer than k candidates within that radius of itself is redone on a region wide
    enough to guarantee exactness. Normals point towards viewpoint (PCL's
    flipNormalTowardsViewpoint). Returns the number of redone queries.
    """
    n_blocks = block_start.shape[0] - 1
    iota = np.arange(max(xs.shape[0], 4096), dtype=np.int32)  # positions, as a source for compact
    chunk = 256  # blocks per task: small enough to balance two threads over uneven density
    n_chunks = (n_blocks + chunk - 1) // chunk
    redone = np.zeros(n_chunks, dtype=np.int64)
    for c in nb.prange(n_chunks):
        blocks = (c * chunk, min((c + 1) * chunk, n_blocks))
        redone[c] = _knn_blocks(
            blocks, xs, ys, zs, iota, grid, k, block_start, viewpoint, out_nbr, out_normal, out_curv
        )
    return redone.sum()
