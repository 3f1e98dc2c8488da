"""The vector engine behind search across scenes: one FAISS inverted-file index of every object
feature of the ready scenes, with the scene as a filterable column.

Chosen by measurement (bench/vector_scale.py, docs/search.md): IVF-Flat answers a query over
1 M 512-d features in a few ms at recall@10 >= 0.95 on 2 cores, its build is minutes shorter
than an HNSW graph's (faiss HNSW, usearch: 70-150 s already at 100 k objects), and LanceDB's
embedded IVF indexes were 5-10x slower per query at 100 k. Vectors are stored unquantised, so a
hit's score is the same cosine the per-scene ranking gives.

Every scene owns one contiguous range of ids; a scene filter (a caller's scenes, a tenant's) is a
bitmap over those ranges that FAISS checks before it computes a distance. The index is derived
state: ``ovsg.query.scene_index`` fills it from the store and keeps it in step with changes.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Collection, Sequence
from dataclasses import dataclass

import faiss
import numpy as np

# Below this many vectors one list holds everything: the search is exact (a 20 k x 512 scan is
# ~3 ms) and there is nothing worth training.
MIN_TRAIN = 20_000
# Lists = 2 sqrt(N) (faiss' guideline is 4-16 sqrt(N); fewer lists train 4-8x faster, and at 1 M
# objects 2,000 lists of ~500 keep a probe cheap). Probing 1/32 of them gave recall@10 1.000 at
# 100 k and 1 M (bench/vector_scale.py).
LISTS_PER_SQRT_N = 2
PROBE_FRACTION = 1 / 32
MIN_PROBES = 32  # small indexes have small lists: at 30 k objects 10 probes gave recall 0.94
# k-means on 40 points per list (faiss warns below 39), 10 iterations: at 1 M that is ~30 s on
# one core, paid once per doubling of the index.
TRAIN_POINTS_PER_LIST = 40
TRAIN_ITERATIONS = 10


@dataclass(frozen=True)
class IndexHit:
    scene_id: str
    row: int  # the object's row in its scene's feature matrix (= position in objects.json)
    score: float
    version: float  # what put_scene was given (the scene record's updated_at)


@dataclass(frozen=True)
class _Range:
    start: int
    count: int
    version: float


class VectorIndex:
    """Thread-safe. ``put_scene`` replaces a scene's features, ``remove_scene`` drops them."""

    def __init__(self, dim: int, *, min_train: int = MIN_TRAIN):
        self.dim = dim
        self.min_train = min_train
        self._lock = threading.Lock()
        self._ranges: dict[str, _Range] = {}
        self._starts: list[int] = []  # sorted range starts and their scenes, for id -> scene
        self._start_scene: list[str] = []
        self._next_id = 0
        self._trained_on = 0
        self._index = self._new_index(1)
        self._index.train(np.zeros((1, dim), dtype=np.float32))  # one list: nothing to learn

    # --- writing ------------------------------------------------------------------------------
    def put_scene(self, scene_id: str, features: np.ndarray, version: float = 0.0) -> None:
        """Index ``features`` (n x dim, L2-normalised rows) as the scene's, replacing older ones."""
        self.put_scenes([(scene_id, features, version)])

    def put_scenes(self, scenes: Sequence[tuple[str, np.ndarray, float]]) -> None:
        """:meth:`put_scene` for several scenes at once, training at most once for all of them
        (a rebuild from the store: one k-means instead of one per doubling)."""
        parts = []
        for scene_id, features, _ in scenes:
            features = np.ascontiguousarray(features, dtype=np.float32)
            if features.ndim != 2 or features.shape[1] != self.dim:
                raise ValueError(f"scene {scene_id}: features {features.shape} are not (n, {self.dim})")
            parts.append(features)
        with self._lock:
            added = []
            for (scene_id, _, version), features in zip(scenes, parts, strict=True):
                self._remove_locked(scene_id)
                ids = np.arange(self._next_id, self._next_id + len(features), dtype=np.int64)
                self._ranges[scene_id] = _Range(self._next_id, len(features), version)
                self._next_id += len(features)
                added.append((features, ids))
            self._reindex_ranges()
            if self._needs_training(self._index.ntotal + sum(len(ids) for _, ids in added)):
                self._retrain_locked(added)
                return
            for features, ids in added:
                if len(ids):
                    self._index.add_with_ids(features, ids)

    def remove_scene(self, scene_id: str) -> bool:
        with self._lock:
            removed = self._remove_locked(scene_id)
            self._reindex_ranges()
            return removed

    # --- reading ------------------------------------------------------------------------------
    def versions(self) -> dict[str, float]:
        """scene id -> the version its features were indexed at."""
        with self._lock:
            return {scene: r.version for scene, r in self._ranges.items()}

    def __len__(self) -> int:
        return int(self._index.ntotal)

    @property
    def lists(self) -> int:
        return int(self._index.nlist)

    def search(self, query: np.ndarray, k: int, scenes: Collection[str] | None = None) -> list[IndexHit]:
        """The ``k`` best (highest inner product) rows, best first; only ``scenes`` when given."""
        query = np.ascontiguousarray(query, dtype=np.float32).reshape(1, self.dim)
        with self._lock:
            total = int(self._index.ntotal)
            params = faiss.SearchParametersIVF()
            selected = total
            if scenes is not None:
                bitmap, selected = self._bitmap_locked(scenes)
                if selected == 0:
                    return []
                params.sel = faiss.IDSelectorBitmap(len(bitmap) * 8, faiss.swig_ptr(bitmap))
            if total == 0:
                return []
            # A filter leaves a fraction of each list: probe proportionally more lists so that
            # about as many candidates are scored as without one (exact once it reaches nlist).
            probes = max(MIN_PROBES, math.ceil(self._index.nlist * PROBE_FRACTION))
            params.nprobe = min(self._index.nlist, math.ceil(probes * total / selected))
            scores, ids = self._index.search(query, min(k, selected), params=params)
            hits = sorted(
                ((float(s), int(i)) for s, i in zip(scores[0], ids[0], strict=True) if i >= 0),
                key=lambda hit: (-hit[0], hit[1]),  # ties: the earlier-indexed object first
            )
            return [self._hit_locked(i, s) for s, i in hits]

    # --- internals ----------------------------------------------------------------------------
    def _new_index(self, nlist: int) -> faiss.IndexIVFFlat:
        quantizer = faiss.IndexFlatIP(self.dim)
        index = faiss.IndexIVFFlat(quantizer, self.dim, nlist, faiss.METRIC_INNER_PRODUCT)
        index.cp.niter = TRAIN_ITERATIONS
        index.cp.max_points_per_centroid = TRAIN_POINTS_PER_LIST
        index.cp.min_points_per_centroid = 1  # the sample is sized here; no warning for one list
        index.cp.seed = 1234
        return index

    def _target_lists(self, n: int) -> int:
        return 1 if n < self.min_train else max(2, round(LISTS_PER_SQRT_N * math.sqrt(n)))

    def _needs_training(self, n: int) -> bool:
        if self._index.nlist == 1:
            return n >= self.min_train
        return n > 2 * self._trained_on  # retrain at every doubling: lists stay ~2 sqrt(N)

    def _retrain_locked(self, added: list[tuple[np.ndarray, np.ndarray]]) -> None:
        """A new inverted file, trained on a sample of every vector (stored and ``added``)."""
        parts = [self._extract_locked(), *added]
        self._index.reset()  # its vectors are in parts[0] now: free them before the new index fills
        sizes = np.array([len(ids) for _, ids in parts])
        total = int(sizes.sum())
        nlist = self._target_lists(total)
        index = self._new_index(nlist)
        picked = np.arange(total)
        if total > nlist * TRAIN_POINTS_PER_LIST:
            picked = np.sort(
                np.random.default_rng(0).choice(total, nlist * TRAIN_POINTS_PER_LIST, replace=False)
            )
        ends = np.cumsum(sizes)
        part_of = np.searchsorted(ends, picked, side="right")
        index.train(
            np.concatenate(
                [parts[p][0][picked[part_of == p] - (ends[p] - sizes[p])] for p in np.unique(part_of)]
            )
        )
        for features, ids in parts:
            if len(ids):
                index.add_with_ids(features, ids)
        self._index, self._trained_on = index, total

    def _extract_locked(self) -> tuple[np.ndarray, np.ndarray]:
        """Every stored vector and its id, read back from the inverted lists (IVF-Flat keeps them
        raw)."""
        lists = self._index.invlists
        assert lists is not None  # an IVF index always has its lists
        total = int(self._index.ntotal)
        features = np.empty((total, self.dim), dtype=np.float32)
        ids = np.empty(total, dtype=np.int64)
        at = 0
        for list_no in range(self._index.nlist):
            size = lists.list_size(list_no)
            if size == 0:
                continue
            ids[at : at + size] = faiss.rev_swig_ptr(lists.get_ids(list_no), size)
            codes = faiss.rev_swig_ptr(lists.get_codes(list_no), size * lists.code_size)
            features[at : at + size] = np.frombuffer(codes, dtype=np.float32).reshape(size, self.dim)
            at += size
        return features, ids

    def _remove_locked(self, scene_id: str) -> bool:
        old = self._ranges.pop(scene_id, None)
        if old is None:
            return False
        if old.count:
            self._index.remove_ids(faiss.IDSelectorRange(old.start, old.start + old.count))
        return True

    def _reindex_ranges(self) -> None:
        ordered = sorted((r.start, scene) for scene, r in self._ranges.items() if r.count)
        self._starts = [start for start, _ in ordered]
        self._start_scene = [scene for _, scene in ordered]

    def _bitmap_locked(self, scenes: Collection[str]) -> tuple[np.ndarray, int]:
        mask = np.zeros(max(self._next_id, 1), dtype=bool)
        selected = 0
        for scene in scenes:
            r = self._ranges.get(scene)
            if r is not None and r.count:
                mask[r.start : r.start + r.count] = True
                selected += r.count
        return np.packbits(mask, bitorder="little"), selected

    def _hit_locked(self, vector_id: int, score: float) -> IndexHit:
        pos = bisect.bisect_right(self._starts, vector_id) - 1
        scene = self._start_scene[pos]
        r = self._ranges[scene]
        return IndexHit(scene, vector_id - r.start, score, r.version)
