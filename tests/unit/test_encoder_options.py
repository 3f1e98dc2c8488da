"""The image tower's GPU options on the CPU: bucket padding, channels-last and a chosen attention
kernel give the features of the plain model (torch.compile itself is exercised by bench/gpu.sh:
inductor needs minutes per bucket on these CPUs)."""

from __future__ import annotations

import numpy as np
import pytest

from ovsg.common.errors import ModelUnavailable
from ovsg.encoder.clip_model import bucket_chunks
from ovsg.encoder.models import COMPILE_BUCKETS, ClipOptions, load_model, parse_buckets


def test_bucket_chunks_pad_to_the_smallest_bucket_and_split_at_the_largest() -> None:
    assert bucket_chunks(3, (4, 8)) == [(0, 3, 4)]
    assert bucket_chunks(8, (4, 8)) == [(0, 8, 8)]
    assert bucket_chunks(19, (4, 8)) == [(0, 8, 8), (8, 16, 8), (16, 19, 4)]
    assert bucket_chunks(0, (4, 8)) == []


def test_options_are_validated() -> None:
    assert parse_buckets("32, 8,16,8") == (8, 16, 32) and parse_buckets("") == ()
    with pytest.raises(ModelUnavailable, match="buckets"):
        parse_buckets("8,big")
    with pytest.raises(ModelUnavailable, match="compile mode"):
        ClipOptions(compile="fast")
    with pytest.raises(ModelUnavailable, match="attention backend"):
        ClipOptions(sdpa_backend="triton")
    with pytest.raises(ModelUnavailable, match="ascending"):
        ClipOptions(batch_buckets=(16, 8))
    assert ClipOptions().buckets == () and ClipOptions(compile="default").buckets == COMPILE_BUCKETS


@pytest.mark.slow
def test_padding_channels_last_and_math_attention_give_the_plain_features() -> None:
    crops = np.random.default_rng(0).integers(0, 256, (5, 224, 224, 3), dtype=np.uint8)
    plain = load_model("random:ViT-B-32", device="cpu")
    expected = plain.encode_images(crops)
    plain.close()
    options = ClipOptions(batch_buckets=(2, 4), channels_last=True, sdpa_backend="math")
    tuned = load_model("random:ViT-B-32", device="cpu", options=options)
    got = tuned.encode_images(crops)  # chunks of 4 and 1 (padded to 2)
    assert got.shape == expected.shape == (5, 512)
    np.testing.assert_allclose(got, expected, atol=1e-5)
    np.testing.assert_allclose(tuned.encode_images(crops[:1]), expected[:1], atol=1e-5)
