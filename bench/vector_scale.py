"""Vector engines for search across scenes, at 100 k and 1 M objects (512-d) over 1,000 scenes.

Synthetic features with the structure of CLIP object features: every vector lies in a cone
around one shared direction (CLIP embeddings are far from isotropic), objects fall into 1,000
categories, and each scene holds objects of a scene-specific subset of categories. Queries are
"text" vectors near a category centre, with their own noise. Ground truth is exact inner-product
search (numpy). Scenes are written one at a time, as finalize writes them.

Per engine: ingest time (all scenes written, index built), memory (RSS growth of this process;
plus the files for an engine on disk), one-query-at-a-time latency p50/p99 (as a request thread
sees it), recall@10 against exact search. Each engine runs with its own parameters as shipped
(nothing is tuned to this data).

    python bench/vector_scale.py                      # 100 k and 1 M, every engine
    python bench/vector_scale.py --sizes 1000000 --engines ovsg ovsg-rebuild

Engines: exact (numpy, single-threaded BLAS), ovsg (ovsg.query.vector_index: what the service
runs, fed scene by scene as finalize does), ovsg-rebuild (the same index built in one call, as a
query process rebuilds it from the store at start), faiss-ivf (IVF-Flat, 4 sqrt(N) lists),
faiss-hnsw, usearch (HNSW, f16), lancedb-pq and
lancedb-flat (LanceDB's IVF_PQ and IVF_FLAT, embedded, on disk; scene by scene appends, then
compaction and the index).
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

DIM = 512
CATEGORIES = 1000
TOP_K = 10


def rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def normalise(x: np.ndarray) -> np.ndarray:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


class Synthetic:
    """Deterministic features: category centres in a cone, objects around their centres."""

    def __init__(self, n_objects: int, n_scenes: int, seed: int = 0):
        self.n_objects, self.n_scenes = n_objects, n_scenes
        rng = np.random.default_rng(seed)
        axis = normalise(rng.standard_normal(DIM))
        # cos(centre, centre') ~ 0.45, cos(object, its centre) ~ 0.7: like CLIP features of a room.
        self.centres = normalise(axis + 1.1 * normalise(rng.standard_normal((CATEGORIES, DIM)))).astype(
            np.float32
        )
        self.seed = seed

    def scenes(self) -> Iterator[tuple[int, np.ndarray]]:
        """(scene index, float32 (n, DIM) L2-normalised features), scene by scene."""
        per_scene = self.n_objects // self.n_scenes
        for s in range(self.n_scenes):
            rng = np.random.default_rng((self.seed, s))
            kinds = rng.choice(CATEGORIES, size=60, replace=False)  # a room has ~60 kinds of things
            cats = rng.choice(kinds, size=per_scene)
            noise = rng.standard_normal((per_scene, DIM)).astype(np.float32) * (1.0 / np.sqrt(DIM))
            yield s, normalise(self.centres[cats] + noise).astype(np.float32)

    def queries(self, n: int) -> np.ndarray:
        rng = np.random.default_rng((self.seed, 10**6))  # apart from every scene's stream
        cats = rng.integers(0, CATEGORIES, size=n)
        noise = rng.standard_normal((n, DIM)).astype(np.float32) * (1.2 / np.sqrt(DIM))
        return normalise(self.centres[cats] + noise).astype(np.float32)


def exact_top_k(matrix: np.ndarray, queries: np.ndarray, k: int) -> np.ndarray:
    out = np.empty((len(queries), k), dtype=np.int64)
    for start in range(0, len(queries), 64):
        scores = queries[start : start + 64] @ matrix.T
        part = np.argpartition(-scores, k, axis=1)[:, :k]
        order = np.argsort(-np.take_along_axis(scores, part, axis=1), axis=1)
        out[start : start + 64] = np.take_along_axis(part, order, axis=1)
    return out


# --- engines: build(scenes) -> search(query) -> row ids ------------------------------------------
Search = Callable[[np.ndarray], np.ndarray]
_built: dict[str, object] = {}  # the ovsg index, kept for the filtered figures


def build_exact(data: Synthetic, work: Path) -> Search:
    matrix = np.concatenate([f for _, f in data.scenes()])

    def search(q: np.ndarray) -> np.ndarray:
        scores = matrix @ q
        part = np.argpartition(-scores, TOP_K)[:TOP_K]
        return part[np.argsort(-scores[part])]

    return search


def build_ovsg(data: Synthetic, work: Path) -> Search:
    from ovsg.query.vector_index import VectorIndex

    index = VectorIndex(DIM)
    _built["ovsg"] = index
    offset = 0
    starts = {}
    for s, feats in data.scenes():
        starts[f"s{s}"] = offset
        index.put_scene(f"s{s}", feats)
        offset += len(feats)

    def search(q: np.ndarray) -> np.ndarray:
        hits = index.search(q, TOP_K)
        return np.array([starts[h.scene_id] + h.row for h in hits])

    return search


def build_ovsg_rebuild(data: Synthetic, work: Path) -> Search:
    """What a query process does at start: every scene read from the store and indexed in one call."""
    from ovsg.query.vector_index import VectorIndex

    index = VectorIndex(DIM)
    scenes = [(f"s{s}", feats, 1.0) for s, feats in data.scenes()]
    offsets = np.cumsum([0] + [len(f) for _, f, _ in scenes]).tolist()
    starts = {name: offset for (name, _, _), offset in zip(scenes, offsets, strict=False)}
    index.put_scenes(scenes)
    del scenes

    def search(q: np.ndarray) -> np.ndarray:
        return np.array([starts[h.scene_id] + h.row for h in index.search(q, TOP_K)])

    return search


def _faiss_ivf_nlist(n: int) -> int:
    return int(4 * np.sqrt(n))  # faiss' guideline: 4*sqrt(N) .. 16*sqrt(N) lists


def build_faiss_ivf(data: Synthetic, work: Path) -> Search:
    import faiss

    matrix = np.concatenate([f for _, f in data.scenes()])
    nlist = _faiss_ivf_nlist(len(matrix))
    index = faiss.IndexIVFFlat(faiss.IndexFlatIP(DIM), DIM, nlist, faiss.METRIC_INNER_PRODUCT)
    faiss.omp_set_num_threads(os.cpu_count() or 1)  # training may use the cores
    index.train(matrix[np.random.default_rng(1).choice(len(matrix), min(len(matrix), 64 * nlist), False)])
    index.add(matrix)
    del matrix
    faiss.omp_set_num_threads(1)
    index.nprobe = max(1, nlist // 32)

    def search(q: np.ndarray) -> np.ndarray:
        return index.search(q[None], TOP_K)[1][0]

    return search


def build_faiss_hnsw(data: Synthetic, work: Path) -> Search:
    import faiss

    faiss.omp_set_num_threads(os.cpu_count() or 1)
    index = faiss.IndexHNSWFlat(DIM, 32, faiss.METRIC_INNER_PRODUCT)
    for _, feats in data.scenes():
        index.add(feats)
    faiss.omp_set_num_threads(1)
    index.hnsw.efSearch = 64

    def search(q: np.ndarray) -> np.ndarray:
        return index.search(q[None], TOP_K)[1][0]

    return search


def build_usearch(data: Synthetic, work: Path) -> Search:
    from usearch.index import Index

    index = Index(ndim=DIM, metric="ip", dtype="f16")
    offset = 0
    for _, feats in data.scenes():
        index.add(np.arange(offset, offset + len(feats)), feats, threads=os.cpu_count() or 1)
        offset += len(feats)

    def search(q: np.ndarray) -> np.ndarray:
        return np.asarray(index.search(q, TOP_K, threads=1).keys)

    return search


def build_lancedb(data: Synthetic, work: Path, index_type: str) -> Search:
    import lancedb
    import pyarrow as pa

    db = lancedb.connect(work / "lancedb")
    schema = pa.schema(
        [("row", pa.int64()), ("scene_id", pa.string()), ("vector", pa.list_(pa.float32(), DIM))]
    )
    table = db.create_table("objects", schema=schema)
    offset = 0
    for s, feats in data.scenes():
        table.add(
            pa.table(
                {
                    "row": np.arange(offset, offset + len(feats)),
                    "scene_id": [f"s{s}"] * len(feats),
                    "vector": pa.FixedSizeListArray.from_arrays(pa.array(feats.ravel()), DIM),
                },
                schema=schema,
            )
        )
        offset += len(feats)
    table.optimize()  # 1,000 appends are 1,000 fragments: compact them
    table.create_index(metric="dot", index_type=index_type)

    def search(q: np.ndarray) -> np.ndarray:
        result = table.search(q).limit(TOP_K).select(["row", "_distance"]).to_arrow()
        return result.column("row").to_numpy()

    return search


ENGINES: dict[str, Callable[[Synthetic, Path], Search]] = {
    "exact": build_exact,
    "ovsg": build_ovsg,
    "ovsg-rebuild": build_ovsg_rebuild,
    "faiss-ivf": build_faiss_ivf,
    "faiss-hnsw": build_faiss_hnsw,
    "usearch": build_usearch,
    "lancedb-pq": lambda data, work: build_lancedb(data, work, "IVF_PQ"),
    "lancedb-flat": lambda data, work: build_lancedb(data, work, "IVF_FLAT"),
}
# Builds measured at 100 k: faiss HNSW 68 s, usearch 150 s (on 2 busy cores), and LanceDB's
# queries took 5-23 ms there; at 1 M their builds (or queries) are out of reach on 2 cores.
MAX_OBJECTS = {"faiss-hnsw": 200_000, "usearch": 200_000, "lancedb-pq": 200_000, "lancedb-flat": 200_000}


def dir_bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def run(engine: str, data: Synthetic, queries: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    work = Path(tempfile.mkdtemp(prefix=f"vector-{engine}-", dir=os.environ.get("BENCH_TMP")))
    gc.collect()
    rss0 = rss_bytes()
    t0 = time.perf_counter()
    search = ENGINES[engine](data, work)
    ingest_s = time.perf_counter() - t0
    gc.collect()
    mem = rss_bytes() - rss0
    for q in queries[:20]:  # warm caches
        search(q)
    latencies, recalls = [], []
    for q, want in zip(queries, truth, strict=True):
        t = time.perf_counter()
        got = search(q)
        latencies.append(time.perf_counter() - t)
        recalls.append(len(set(got[:TOP_K].tolist()) & set(want.tolist())) / TOP_K)
    disk = dir_bytes(work)
    shutil.rmtree(work, ignore_errors=True)
    qs = np.quantile(latencies, [0.5, 0.99])
    return {
        "ingest_s": ingest_s,
        "rss_mb": mem / 2**20,
        "disk_mb": disk / 2**20,
        "p50_ms": qs[0] * 1e3,
        "p99_ms": qs[1] * 1e3,
        "recall": statistics.fmean(recalls),
    }


def filtered(data: Synthetic, queries: np.ndarray, n_scenes: int) -> tuple[float, float, float]:
    """The ovsg index restricted to ``n_scenes`` scenes (a tenant's, a caller's list): p50, p99 ms
    and recall@10 against exact search over those scenes."""
    index = _built["ovsg"]
    chosen = [f"s{s}" for s in range(0, data.n_scenes, data.n_scenes // n_scenes)][:n_scenes]
    wanted = set(chosen)
    sub = {f"s{s}": f for s, f in data.scenes() if f"s{s}" in wanted}
    keys = [(scene, row) for scene in chosen for row in range(len(sub[scene]))]
    truth = exact_top_k(np.concatenate([sub[scene] for scene in chosen]), queries, TOP_K)
    latencies, recalls = [], []
    for q, want in zip(queries, truth, strict=True):
        t = time.perf_counter()
        hits = index.search(q, TOP_K, scenes=chosen)  # type: ignore[attr-defined]
        latencies.append(time.perf_counter() - t)
        got = {(h.scene_id, h.row) for h in hits}
        recalls.append(len(got & {keys[i] for i in want}) / TOP_K)
    qs = np.quantile(latencies, [0.5, 0.99]) * 1e3
    return float(qs[0]), float(qs[1]), statistics.fmean(recalls)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[100_000, 1_000_000])
    ap.add_argument("--scenes", type=int, default=1000)
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--engines", nargs="+", default=list(ENGINES), choices=list(ENGINES))
    args = ap.parse_args()

    from threadpoolctl import threadpool_limits

    threadpool_limits(1, user_api="blas")  # as in a request-serving process
    print(f"cpus={os.cpu_count()} dim={DIM} categories={CATEGORIES} top_k={TOP_K} queries={args.queries}")
    print(
        f"{'objects':>9} {'engine':<11} {'ingest s':>9} {'RSS MB':>8} {'disk MB':>8} "
        f"{'p50 ms':>8} {'p99 ms':>8} {'recall@10':>9}"
    )
    for n in args.sizes:
        data = Synthetic(n, args.scenes)
        queries = data.queries(args.queries)
        truth = exact_top_k(np.concatenate([f for _, f in data.scenes()]), queries, TOP_K)
        gc.collect()
        for engine in args.engines:
            if n > MAX_OBJECTS.get(engine, n):
                print(f"{n:>9} {engine:<11} skipped (over {MAX_OBJECTS[engine]:,} objects: see MAX_OBJECTS)")
                continue
            r = run(engine, data, queries, truth)
            print(
                f"{n:>9} {engine:<11} {r['ingest_s']:>9.1f} {r['rss_mb']:>8.0f} {r['disk_mb']:>8.0f} "
                f"{r['p50_ms']:>8.2f} {r['p99_ms']:>8.2f} {r['recall']:>9.3f}",
                flush=True,
            )
        if "ovsg" in _built:
            for n_scenes in (10, 100):
                p50, p99, recall = filtered(data, queries, n_scenes)
                print(
                    f"{n:>9} {'ovsg':<11} filtered to {n_scenes} of {args.scenes} scenes: "
                    f"p50 {p50:.2f} ms, p99 {p99:.2f} ms, recall@10 {recall:.3f}",
                    flush=True,
                )
            _built.clear()
    return 0


if __name__ == "__main__":
    sys.exit(main())
