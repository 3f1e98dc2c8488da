"""Relational and image queries over a ready scene: the parts of POST /v1/scenes/{id}/query beyond
plain text (which ``Searcher.search`` answers).

- Relational: ``{"text": "cup", "relation": {"type": "on", "text": "table"}}`` ranks the objects
  that match ``text`` and stand in that relation to one of the best matches of the relation's text
  (the anchors); each result names its anchor.
- Image: an uploaded picture instead of text, resized here with PIL to the encoder's input size
  (no torch in the query service) and embedded through the encoder's image path.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from PIL import Image, UnidentifiedImageError

from ..common.errors import Conflict, InvalidInput
from ..common.limits import check_image_size
from ..common.schemas import ObjectNode
from .graph import load_graph
from .scene_cache import LoadedScene
from .scope import Caller
from .search import Hit, Searcher

# Anchors: the best matches of the relation's text, at most this many, each within this share of
# the best one's score (a "table" query should not anchor on the best-scoring wall).
MAX_ANCHORS = 3
ANCHOR_SCORE_SHARE = 0.8


@dataclass(frozen=True)
class RelatedHit:
    object: ObjectNode
    score: float
    anchor: ObjectNode
    anchor_score: float


def _scores(scene: LoadedScene, embedding: np.ndarray) -> np.ndarray:
    dim = scene.features.shape[1]
    if embedding.shape[-1] != dim:
        raise Conflict(
            f"scene {scene.record.id!r} has {dim}-d features but the encoder gives "
            f"{embedding.shape[-1]}-d embeddings; re-ingest it with the current model"
        )
    return scene.features @ embedding


def related_search(
    searcher: Searcher,
    scene_id: str,
    text: str,
    relation: str,
    anchor_text: str,
    top_k: int,
    caller: Caller,
) -> list[RelatedHit]:
    """Objects matching ``text`` that are ``relation`` of an anchor, best ``text`` score first.
    The texts and ``top_k`` were checked at the edge (common.limits)."""
    graph = load_graph(searcher.cache, scene_id, caller.tenant)
    scene = graph.scene
    if not scene.objects:
        return []
    embeddings = np.asarray(searcher.encoder.encode_texts([text, anchor_text]), np.float32)
    scores, anchor_scores = _scores(scene, embeddings[0]), _scores(scene, embeddings[1])
    anchors = _anchors(anchor_scores)
    row_of = {obj.id: row for row, obj in enumerate(scene.objects)}
    # object row -> best anchor row it stands in `relation` to
    best_anchor: dict[int, int] = {}
    for edge in graph.edges.edges:
        if edge.relation != relation:
            continue
        pairs = [(edge.source, edge.target)]
        if relation in ("next_to", "near"):  # stored once per pair
            pairs.append((edge.target, edge.source))
        for source, target in pairs:
            s, t = row_of.get(source), row_of.get(target)
            if s is None or t not in anchors or s == t:
                continue
            if s not in best_anchor or anchor_scores[t] > anchor_scores[best_anchor[s]]:
                best_anchor[s] = t
    rows = sorted(best_anchor, key=lambda r: (-scores[r], r))[:top_k]
    return [
        RelatedHit(
            scene.objects[r],
            float(scores[r]),
            scene.objects[best_anchor[r]],
            float(anchor_scores[best_anchor[r]]),
        )
        for r in rows
    ]


def _anchors(anchor_scores: np.ndarray) -> set[int]:
    order = np.argsort(-anchor_scores, kind="stable")[:MAX_ANCHORS]
    best = float(anchor_scores[order[0]])
    if best <= 0:
        return set()
    return {int(r) for r in order if anchor_scores[r] >= ANCHOR_SCORE_SHARE * best}


def image_search(searcher: Searcher, scene_id: str, image: bytes, top_k: int, caller: Caller) -> list[Hit]:
    """The scene's objects ranked by cosine with the image's embedding (``top_k`` checked at the edge)."""
    scene = searcher.cache.get(scene_id, caller.tenant)
    pixels = model_input(image, searcher.encoder.info().input_size)
    if not scene.objects:
        return []
    embedding = np.asarray(searcher.encoder.encode_images(pixels[None]), np.float32)[0]
    scores = _scores(scene, embedding)
    order = np.argsort(-scores, kind="stable")[:top_k]
    return [Hit(scene.objects[int(r)], float(scores[r]), scene, int(r)) for r in order]


def model_input(image: bytes, size: int) -> np.ndarray:
    """Encoded image bytes -> (size, size, 3) uint8 RGB, resized the way ingestion resizes crops
    (the whole picture squeezed to a square, bilinear with antialiasing)."""
    if not image:
        raise InvalidInput("image is empty")
    try:
        with Image.open(io.BytesIO(image)) as img:
            check_image_size(img.width, img.height, "image")  # from the header, before decoding
            rgb = img.convert("RGB").resize((size, size), Image.Resampling.BILINEAR)
    except (UnidentifiedImageError, OSError, Image.DecompressionBombError) as e:
        raise InvalidInput(f"image is not a readable picture (JPEG, PNG, ...): {e}") from e
    return np.asarray(rgb, dtype=np.uint8)
