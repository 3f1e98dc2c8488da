"""The limits on what callers send, one set for every edge.

REST request models (pydantic ``Field`` bounds) and the gRPC servicers (``check_*`` below) apply
them where a request enters a service; code behind an edge trusts what it is given.
"""

from __future__ import annotations

from collections.abc import Sequence

from .errors import InvalidInput

MAX_TEXT_CHARS = 2000  # a query, a label or a prompt
DEFAULT_TOP_K = 5
MAX_TOP_K = 1000
MAX_LABELS = 10_000  # labels of one /label call or prompt list, after '@name' expansion
MAX_TEXTS_PER_REQUEST = 4096  # texts of one EncodeTexts call
MAX_SCENES_PER_QUERY = 10_000  # scene ids named by one cross-scene query
# Pixels of one decoded picture (a frame's colour or depth image, a query image), checked from the
# file's header before anything is decoded: a 13000x13000 PNG of one colour is 2 MB on the wire and
# 0.5 GB decoded. PIL's own bomb limit is 179 M pixels. 40 M covers every RGB-D camera (ScanNet++'s
# DSLR is 24 M).
MAX_IMAGE_PIXELS = 40_000_000


def check_text(text: str, what: str = "text") -> str:
    if not text.strip():
        raise InvalidInput(f"{what} must not be empty")
    if len(text) > MAX_TEXT_CHARS:
        raise InvalidInput(f"{what} is longer than {MAX_TEXT_CHARS} characters")
    return text


def check_top_k(top_k: int) -> int:
    if not 1 <= top_k <= MAX_TOP_K:
        raise InvalidInput(f"top_k must be between 1 and {MAX_TOP_K}, got {top_k}")
    return top_k


def check_scene_ids(scene_ids: Sequence[str]) -> list[str]:
    """The scene ids a cross-scene query names (empty: every scene)."""
    if len(scene_ids) > MAX_SCENES_PER_QUERY:
        raise InvalidInput(f"at most {MAX_SCENES_PER_QUERY} scenes per query, got {len(scene_ids)}")
    return list(scene_ids)


def check_labels(labels: Sequence[str], what: str = "labels") -> list[str]:
    """A non-empty list of at most MAX_LABELS labels, each at most MAX_TEXT_CHARS long."""
    if not labels:
        raise InvalidInput(f"{what} must contain at least one non-empty label")
    if len(labels) > MAX_LABELS:
        raise InvalidInput(f"at most {MAX_LABELS} {what}, got {len(labels)}")
    if any(len(label) > MAX_TEXT_CHARS for label in labels):
        raise InvalidInput(f"an entry of {what} is longer than {MAX_TEXT_CHARS} characters")
    return list(labels)


def check_texts(texts: Sequence[str]) -> list[str]:
    """Texts of one encoder request (empty strings allowed: they embed to a zero row for the probe)."""
    if len(texts) > MAX_TEXTS_PER_REQUEST:
        raise InvalidInput(f"at most {MAX_TEXTS_PER_REQUEST} texts per request, got {len(texts)}")
    if any(len(t) > MAX_TEXT_CHARS for t in texts):
        raise InvalidInput(f"a text is longer than {MAX_TEXT_CHARS} characters")
    return list(texts)


def check_image_size(width: int, height: int, what: str) -> None:
    """Refuse a picture larger than MAX_IMAGE_PIXELS, from the dimensions its header declares."""
    if width * height > MAX_IMAGE_PIXELS:
        raise InvalidInput(
            f"{what} is {width}x{height}: more than {MAX_IMAGE_PIXELS // 1_000_000} M pixels (the limit)"
        )
