"""The 7-Scenes loader on the real redkitchen sample (500 Kinect frames) next to the checkout."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ovsg.core.datasets import SevenScenesDataset, detect_format, open_dataset

DATA = Path(__file__).parents[2] / ".." / "shared" / "data" / "7scenes-redkitchen"

pytestmark = [
    pytest.mark.realdata,
    pytest.mark.skipif(not DATA.is_dir(), reason=f"real 7-Scenes sample not found at {DATA}"),
]


def test_redkitchen_frame_zero_is_sane() -> None:
    assert detect_format(DATA) == "7scenes"
    ds = open_dataset(DATA)
    assert isinstance(ds, SevenScenesDataset) and len(ds) == 500

    frame = ds.load(0)
    assert frame.index == 0
    assert frame.color.shape == (480, 640, 3) and frame.color.dtype == np.uint8
    assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.float32
    np.testing.assert_allclose(frame.K_color, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    np.testing.assert_array_equal(frame.K_depth, frame.K_color)

    valid = frame.depth[frame.depth > 0]
    assert valid.size > 0.5 * frame.depth.size
    assert 0.3 <= valid.min() and valid.max() <= 6.0

    R = frame.world_T_camera[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-3)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-3)
    np.testing.assert_array_equal(frame.world_T_camera[3], [0, 0, 0, 1])
    assert np.linalg.norm(frame.world_T_camera[:3, 3]) < 10.0  # a kitchen, in metres

    last = ds.load(len(ds) - 1)
    assert last.index == 499
