"""A ready scene as a file a robot stack loads: graph JSON, NumPy .npz, or a rerun recording (.rrd).

Each format is documented with a snippet that loads it in docs/exports.md; tests run those
snippets. Nothing here pickles: the .npz holds only numeric and fixed-width unicode arrays, so
``np.load(path)`` (allow_pickle=False, the default) reads it.
"""

from __future__ import annotations

import base64
import io
import json
from typing import Literal

import numpy as np

from ..common import artifacts
from ..common.errors import OvsgError, Unavailable
from .graph import SceneGraph

ExportFormat = Literal["json", "npz", "rrd"]
MEDIA_TYPES = {
    "json": "application/json",
    "npz": "application/octet-stream",
    "rrd": "application/octet-stream",
}
SUFFIXES = {"json": "graph.json", "npz": "npz", "rrd": "rrd"}
UNASSIGNED_GREY = (110, 110, 110)


def export_json(graph: SceneGraph, with_features: bool) -> bytes:
    """``{scene, model, params, up, up_source, relation_params, nodes, edges[, features]}``;
    features as base64 of little-endian float16, row i belongs to nodes[i]."""
    record = graph.scene.record
    doc: dict = {
        "scene": {"id": record.id, "name": record.name, "format": record.format, "stats": record.stats},
        "model": record.stats.get("model"),
        "params": record.params.model_dump(),
        "up": graph.edges.up,
        "up_source": graph.edges.up_source,
        "relation_params": graph.edges.params,
        "nodes": [node.model_dump() for node in graph.nodes],
        "edges": [edge.model_dump() for edge in graph.edges.edges],
    }
    if with_features:
        half = np.ascontiguousarray(graph.scene.features, dtype="<f2")
        doc["features"] = {
            "dtype": "float16",
            "shape": list(half.shape),
            "base64": base64.b64encode(half.tobytes()).decode(),
        }
    return json.dumps(doc).encode()


def export_npz(graph: SceneGraph) -> bytes:
    """Row i of every per-object array belongs to ``object_ids[i]``; edges as parallel arrays."""
    nodes, edges = graph.nodes, graph.edges.edges
    arrays = {
        "object_ids": np.array([n.id for n in nodes], np.int64),
        "features": graph.scene.features.astype(np.float32),
        "labels": np.array([n.label for n in nodes], dtype=np.str_),
        "label_scores": np.array([n.label_score for n in nodes], np.float32),
        "n_points": np.array([n.n_points for n in nodes], np.int64),
        "centroids": np.array([n.centroid for n in nodes], np.float32).reshape(-1, 3),
        "aabb_min": np.array([n.aabb_min for n in nodes], np.float32).reshape(-1, 3),
        "aabb_max": np.array([n.aabb_max for n in nodes], np.float32).reshape(-1, 3),
        "edge_source": np.array([e.source for e in edges], np.int64),
        "edge_target": np.array([e.target for e in edges], np.int64),
        "edge_relation": np.array([e.relation for e in edges], dtype="<U8"),
        "edge_distance": np.array([e.distance for e in edges], np.float32),
        "up": np.array(graph.edges.up, np.float32),
    }
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]
    return buf.getvalue()


def segment_colours(ids: np.ndarray) -> np.ndarray:
    """A stable, well-spread colour per object id (golden-ratio hues), uint8 RGB."""
    hue = (np.asarray(ids, np.float64) * 0.618033988749895) % 1.0
    k = (np.array([5.0, 3.0, 1.0])[None, :] + hue[:, None] * 6.0) % 6.0
    rgb = 0.9 - 0.9 * 0.65 * np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)  # HSV with s=0.65, v=0.9
    return np.rint(rgb * 255).astype(np.uint8)


def export_rrd(graph: SceneGraph, ply: bytes) -> bytes:
    """A rerun recording: ``world/points`` (class id = object id, coloured and labelled per object
    through an annotation context), ``world/unassigned``, ``world/objects`` (boxes with labels) and
    ``world/edges`` (a line per relation between object centroids). Open it with ``rerun FILE``."""
    try:
        import rerun as rr  # 0.5 GB installed, and only this export needs it: the extra ovsg[export]
    except ImportError as e:
        raise Unavailable("the rrd export needs rerun-sdk on the server: pip install 'ovsg[export]'") from e
    xyz, _rgb, segment = artifacts.decode_ply(ply)
    nodes = graph.nodes
    ids = np.array([n.id for n in nodes], np.int64)
    colours = segment_colours(ids)
    record = graph.scene.record
    rec = rr.RecordingStream("ovsg", recording_id=record.id)
    stream = rec.binary_stream()  # type: ignore[misc]  # rerun-sdk types it as a free function
    rec.log(
        "world",
        rr.AnnotationContext(
            [
                rr.AnnotationInfo(id=int(i), label=n.label or f"object {i}", color=tuple(int(c) for c in col))
                for i, n, col in zip(ids, nodes, colours, strict=True)
            ]
        ),
        static=True,
    )
    assigned = segment >= 0
    rec.log("world/points", rr.Points3D(xyz[assigned], class_ids=segment[assigned]), static=True)
    rec.log("world/unassigned", rr.Points3D(xyz[~assigned], colors=UNASSIGNED_GREY), static=True)
    if nodes:
        lo = np.array([n.aabb_min for n in nodes])
        hi = np.array([n.aabb_max for n in nodes])
        rec.log(
            "world/objects",
            rr.Boxes3D(
                centers=(lo + hi) / 2,
                half_sizes=(hi - lo) / 2,
                class_ids=ids,
                labels=[f"{n.id} {n.label}" for n in nodes],
            ),
            static=True,
        )
    centroid = {n.id: n.centroid for n in nodes}
    edges = [e for e in graph.edges.edges if e.source in centroid and e.target in centroid]
    if edges:
        rec.log(
            "world/edges",
            rr.LineStrips3D(
                [[centroid[e.source], centroid[e.target]] for e in edges],
                labels=[e.relation for e in edges],
            ),
            static=True,
        )
    rec.flush()
    data = stream.read()
    if not data:
        raise OvsgError(f"scene {record.id!r}: the rerun recording came out empty")
    return data
