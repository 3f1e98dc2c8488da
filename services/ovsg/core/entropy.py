"""Inter-concept similarity of a view and its Shannon entropy (paper, eq. "entropy").

p = softmax(logit_scale * cos(feature, prompt embeddings)), H = -sum p log p (natural log,
0 log 0 = 0), S = max p. Computed in float64 and then rounded to float32: the rounding absorbs the
last-bit differences that BLAS gives the same row in batches of different sizes, so selection
does not depend on how views were batched, and ties are ties in the reported (float32) values.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import entr, softmax


def l2_normalise(rows: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; zero rows stay zero (they score cosine 0 against everything)."""
    rows = np.asarray(rows, dtype=np.float64)
    norms = np.linalg.norm(rows, axis=1, keepdims=True)
    return np.divide(rows, norms, out=np.zeros_like(rows), where=norms > 0)


def cosine(features: np.ndarray, prompt_embeddings: np.ndarray) -> np.ndarray:
    """(N, D) x (P, D) -> (N, P) float64 cosine similarities."""
    return l2_normalise(features) @ l2_normalise(prompt_embeddings).T


@dataclass(frozen=True)
class ViewStats:
    entropy: np.ndarray  # (N,) float32
    max_score: np.ndarray  # (N,) float32, the largest probability of the distribution


def view_stats(features: np.ndarray, prompt_embeddings: np.ndarray, logit_scale: float) -> ViewStats:
    probs = softmax(logit_scale * cosine(features, prompt_embeddings), axis=1)
    return ViewStats(
        entropy=entr(probs).sum(axis=1).astype(np.float32),
        max_score=probs.max(axis=1).astype(np.float32),
    )
