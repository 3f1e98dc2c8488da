"""Real open_clip models (random weights, a checkpoint file, missing weights), served over gRPC and
checked against open_clip used directly."""

import copy
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import open_clip
import pytest
import torch

from ovsg.common.encoder_client import EncoderClient
from ovsg.common.errors import ModelUnavailable
from ovsg.encoder.models import RANDOM_WEIGHTS_SEED
from ovsg.encoder.server import create_server
from ovsg.encoder.service import EncoderService

pytestmark = pytest.mark.slow

ARCH = "ViT-B-32"
TEXTS = ["a red chair", "a wooden table", "a sofa to sit on", "a kitchen sink"]


@pytest.fixture(scope="module")
def crops() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (6, 224, 224, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def reference() -> torch.nn.Module:
    """The same architecture built by open_clip directly, seeded as the registry promises."""
    torch.manual_seed(RANDOM_WEIGHTS_SEED)
    return open_clip.create_model(ARCH, pretrained=None).eval()


def encode_directly(
    model: torch.nn.Module, crops: np.ndarray, texts: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    mean = torch.tensor(open_clip.OPENAI_DATASET_MEAN).view(1, 3, 1, 1)
    std = torch.tensor(open_clip.OPENAI_DATASET_STD).view(1, 3, 1, 1)
    images = (torch.from_numpy(crops).permute(0, 3, 1, 2).float() / 255.0 - mean) / std
    with torch.no_grad():
        image_features = model.encode_image(images, normalize=True)
        text_features = model.encode_text(open_clip.get_tokenizer(ARCH)(texts), normalize=True)
    return image_features.numpy(), text_features.numpy()


@pytest.fixture(scope="module")
def random_server() -> Iterator[tuple[EncoderService, str]]:
    service = EncoderService(f"random:{ARCH}", device="cpu")
    server = create_server(service, "127.0.0.1:0").start()
    yield service, f"127.0.0.1:{server.port}"
    server.stop(0)
    service.close()


def test_random_weights_over_grpc_equal_open_clip_with_the_same_seed(
    random_server: tuple[EncoderService, str], reference: torch.nn.Module, crops: np.ndarray
) -> None:
    with EncoderClient(random_server[1], timeout_s=120) as client:
        info = client.info()
        images = client.encode_images(crops)
        texts = client.encode_texts(TEXTS)
    assert (info.dim, info.input_size, info.dtype) == (512, 224, "float32")
    assert info.logit_scale == pytest.approx(float(reference.logit_scale.detach().exp()))
    assert images.shape == (6, 512) and texts.shape == (4, 512)
    np.testing.assert_allclose(np.linalg.norm(images, axis=1), 1.0, rtol=1e-5)
    expected_images, expected_texts = encode_directly(reference, crops, TEXTS)
    np.testing.assert_allclose(images, expected_images, atol=1e-4)
    np.testing.assert_allclose(texts, expected_texts, atol=1e-4)
    ranking = np.argsort(-(texts @ images.T), axis=1)
    np.testing.assert_array_equal(ranking, np.argsort(-(expected_texts @ expected_images.T), axis=1))


def test_bf16_agrees_with_fp32(random_server: tuple[EncoderService, str], crops: np.ndarray) -> None:
    with EncoderService(f"random:{ARCH}", device="cpu", precision="bf16") as bf16:
        assert bf16.info().dtype == "bfloat16"
        cosine = np.sum(bf16.encode_images(crops) * random_server[0].encode_images(crops), axis=1)
    assert (cosine > 0.98).all()


def test_checkpoint_file_loads_the_saved_weights(
    tmp_path: Path, reference: torch.nn.Module, crops: np.ndarray
) -> None:
    source = copy.deepcopy(reference)
    generator = torch.Generator().manual_seed(123)
    # Weights that differ from random:ViT-B-32 (so the file must really be read): perturb both
    # projections and the last block of each tower.
    changed = [
        source.visual.proj,
        source.text_projection,
        *source.visual.transformer.resblocks[-1].parameters(),
        *source.transformer.resblocks[-1].parameters(),
    ]
    with torch.no_grad():
        for param in changed:
            param.add_(0.05 * torch.randn(param.shape, generator=generator))
    path = tmp_path / "ckpt.pt"
    torch.save(source.state_dict(), path)
    with EncoderService(f"{ARCH}:{path}", device="cpu") as service:
        images = service.encode_images(crops)
        texts = service.encode_texts(TEXTS)
    expected_images, expected_texts = encode_directly(source, crops, TEXTS)
    np.testing.assert_allclose(images, expected_images, atol=1e-4)
    np.testing.assert_allclose(texts, expected_texts, atol=1e-4)
    assert np.abs(images - encode_directly(reference, crops, TEXTS)[0]).max() > 1e-2


def test_missing_weights_say_what_to_set(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("HF_HOME", str(tmp_path / "empty-hf-home"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    with pytest.raises(ModelUnavailable) as err:
        EncoderService(f"{ARCH}:laion2b_s34b_b79k", device="cpu")
    message = err.value.message
    assert str(tmp_path / "empty-hf-home") in message
    for hint in (
        "HF_HOME",
        "--fetch-weights",
        "OVSG_MODEL=ARCH:/path/to/checkpoint",
        "random:ARCH",
        "probe-color",
    ):
        assert hint in message


@pytest.mark.parametrize(
    ("name", "hint"),
    [
        ("NoSuchArch:laion2b", "unknown open_clip architecture"),
        (f"{ARCH}:no_such_tag", "laion2b_s34b_b79k"),  # lists the known tags
        (f"{ARCH}:/no/such/ckpt.pt", "does not exist"),
        (ARCH, "ARCH:TAG"),
    ],
)
def test_bad_names_are_model_unavailable(name: str, hint: str) -> None:
    with pytest.raises(ModelUnavailable, match=hint):
        EncoderService(name, device="cpu")
