"""Entropy and peak score of the inter-concept similarity, against hand-computed distributions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ovsg.core.entropy import cosine, view_stats

EYE3 = np.eye(3, dtype=np.float32)


def test_two_to_one_to_one_distribution():
    # logit scale ln 2 on cos [1, 0, 0]: p = [2, 1, 1] / 4, H = 0.5 ln 2 + 2 * 0.25 ln 4 = 1.5 ln 2.
    stats = view_stats(EYE3[:1], EYE3, math.log(2.0))
    assert stats.entropy[0] == pytest.approx(1.5 * math.log(2.0), rel=1e-6)
    assert stats.max_score[0] == pytest.approx(0.5, rel=1e-6)


def test_feature_orthogonal_to_every_prompt_is_uniform():
    feature = np.array([[0.0, 0.0, 0.0, 1.0]], dtype=np.float32)
    prompts = np.eye(4, dtype=np.float32)[:3]
    stats = view_stats(feature, prompts, 100.0)
    assert stats.entropy[0] == pytest.approx(math.log(3.0), rel=1e-6)
    assert stats.max_score[0] == pytest.approx(1.0 / 3.0, rel=1e-6)


def test_zero_text_embedding_scores_cosine_zero():
    # The probe's text without colour words is the zero vector: cos 0, logit 0.
    prompts = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=np.float32)
    assert np.array_equal(cosine(EYE3[:1], prompts), [[1.0, 0.0]])
    stats = view_stats(EYE3[:1], prompts, math.log(3.0))  # p = [3/4, 1/4]
    assert stats.entropy[0] == pytest.approx(-(0.75 * math.log(0.75) + 0.25 * math.log(0.25)), rel=1e-6)
    assert stats.max_score[0] == pytest.approx(0.75, rel=1e-6)


def test_zero_probability_contributes_nothing():
    # exp(-1e4) underflows to an exact 0: 0 log 0 must count as 0, not NaN.
    stats = view_stats(EYE3[:1], EYE3, 1e4)
    assert stats.entropy[0] == 0.0
    assert stats.max_score[0] == 1.0


def test_scale_of_the_feature_does_not_matter():
    rng = np.random.default_rng(0)
    features, prompts = rng.normal(size=(5, 16)), rng.normal(size=(7, 16))
    a = view_stats(features, prompts, 50.0)
    b = view_stats(features * 3.7, prompts * 0.2, 50.0)
    np.testing.assert_allclose(a.entropy, b.entropy, rtol=1e-6)
    np.testing.assert_allclose(a.max_score, b.max_score, rtol=1e-6)


def test_batch_gives_the_same_numbers_as_single_rows():
    rng = np.random.default_rng(1)
    features = rng.normal(size=(300, 64)).astype(np.float32)
    prompts = rng.normal(size=(51, 64)).astype(np.float32)
    batch = view_stats(features, prompts, 100.0)
    for i in range(0, 300, 7):
        single = view_stats(features[i : i + 1], prompts, 100.0)
        assert single.entropy[0] == batch.entropy[i]
        assert single.max_score[0] == batch.max_score[i]
    assert batch.entropy.dtype == np.float32 and batch.entropy.shape == (300,)
    assert np.all((batch.entropy >= 0) & (batch.entropy <= math.log(51) + 1e-5))


def test_empty_batch():
    stats = view_stats(np.zeros((0, 3), np.float32), EYE3, 100.0)
    assert stats.entropy.shape == (0,) and stats.max_score.shape == (0,)
