"""probe-color: hand-made crops and prompts with answers worked out from the spec by hand."""

import numpy as np
import pytest

from ovsg.common.errors import InvalidInput
from ovsg.encoder.probe import BINS, ProbeColorModel
from ovsg.encoder.service import EncoderService

S = 64


def solid(rgb: tuple[int, int, int]) -> np.ndarray:
    return np.broadcast_to(np.array(rgb, dtype=np.uint8), (S, S, 3)).copy()


def one_hot(name: str) -> np.ndarray:
    v = np.zeros(len(BINS), dtype=np.float32)
    v[BINS.index(name)] = 1.0
    return v


@pytest.fixture(scope="module")
def model() -> ProbeColorModel:
    return ProbeColorModel()


@pytest.mark.parametrize(
    ("rgb", "expected"),
    [
        ((255, 0, 0), "red"),
        ((250, 240, 10), "yellow"),
        ((0, 180, 0), "green"),
        ((0, 200, 200), "cyan"),
        ((0, 0, 90), "blue"),
        ((200, 0, 200), "magenta"),
        ((255, 120, 0), "red"),  # hue 28 deg: nearer red (0) than yellow (60)
        ((255, 130, 0), "yellow"),  # hue 31 deg
        ((255, 0, 20), "red"),  # hue 355 deg wraps to red
        ((128, 128, 128), "none"),  # no saturation
        ((255, 255, 255), "none"),
        ((0, 0, 0), "none"),  # v = 0 -> s = 0
        ((39, 0, 0), "none"),  # saturated but too dark (v < 40)
        ((40, 0, 0), "red"),  # v = 40 is bright enough
        ((200, 140, 140), "none"),  # s = 0.3 < 0.35
        ((200, 130, 130), "red"),  # s = 0.35 counts
    ],
)
def test_solid_colours(model: ProbeColorModel, rgb: tuple[int, int, int], expected: str) -> None:
    np.testing.assert_allclose(model.encode_images(solid(rgb)[None])[0], one_hot(expected))


def test_only_the_central_two_thirds_count(model: ProbeColorModel) -> None:
    crop = solid((255, 0, 0))  # red frame
    crop[11:53, 11:53] = (0, 0, 255)  # blue centre: rows/cols 11..52 are the middle 2/3 of 64
    np.testing.assert_allclose(model.encode_images(crop[None])[0], one_hot("blue"))


def test_histogram_is_l2_normalised(model: ProbeColorModel) -> None:
    crop = solid((0, 0, 0))
    crop[:, :32] = (0, 255, 0)  # left half green, right half black: equal counts in the centre
    expected = (one_hot("green") + one_hot("none")) / np.sqrt(2)
    np.testing.assert_allclose(model.encode_images(crop[None])[0], expected, atol=1e-6)


def test_batch_rows_are_independent(model: ProbeColorModel) -> None:
    crops = np.stack([solid((255, 0, 0)), solid((0, 0, 255)), solid((90, 90, 90))])
    np.testing.assert_allclose(
        model.encode_images(crops), np.stack([one_hot(n) for n in ("red", "blue", "none")])
    )


def test_texts(model: ProbeColorModel) -> None:
    out = model.encode_texts(
        ["a Red chair", "grey wall", "green and BLUE cups", "a chair", "reddish", "black"]
    )
    np.testing.assert_allclose(out[0], one_hot("red"))
    np.testing.assert_allclose(out[1], one_hot("none"))
    np.testing.assert_allclose(out[2], (one_hot("green") + one_hot("blue")) / np.sqrt(2), atol=1e-6)
    np.testing.assert_array_equal(out[3], np.zeros(8))  # no colour word -> zero vector
    np.testing.assert_array_equal(out[4], np.zeros(8))  # whole words only
    np.testing.assert_allclose(out[5], one_hot("none"))


def test_text_ranks_matching_crop_first(model: ProbeColorModel) -> None:
    crops = np.stack([solid((0, 0, 255)), solid((255, 0, 0)), solid((0, 200, 0))])
    scores = model.logit_scale * model.encode_texts(["something red"]) @ model.encode_images(crops).T
    assert scores.argmax() == 1 and scores[0, 1] == pytest.approx(100.0)


def test_service_validates_crops() -> None:
    with EncoderService("probe-color") as service:
        assert service.info().input_size == S and service.info().dim == 8
        assert service.encode_images(np.zeros((0, S, S, 3), np.uint8)).shape == (0, 8)
        with pytest.raises(InvalidInput, match="64x64"):
            service.encode_images(np.zeros((1, 32, 32, 3), np.uint8))
        with pytest.raises(InvalidInput, match="uint8"):
            service.encode_images(np.zeros((1, S, S, 3), np.float32))
