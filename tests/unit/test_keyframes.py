"""Keyframes by motion: a frame is kept when the camera moved or turned enough since the last kept one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from ovsg.common.schemas import SceneParams
from ovsg.core import stages
from ovsg.core.datasets import open_dataset
from tests.synthetic import look_at, make_room_scene, write_7scenes


def _yaw(deg: float, x: float = 0.0) -> np.ndarray:
    pose = np.eye(4)
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    pose[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    pose[0, 3] = x
    return pose


def test_a_camera_sliding_1_cm_a_frame_keeps_every_5th_at_5_cm() -> None:
    poses = [_yaw(0, x=0.01 * i) for i in range(21)]
    # (a threshold a hair under 5 cm: 0.01 * 5 in floats is not exactly 0.05)
    kept = stages.keyframes(poses, translation_m=0.0499, rotation_deg=10.0)
    assert kept == [0, 5, 10, 15, 20]


def test_turning_on_the_spot_keeps_a_frame_per_rotation_step() -> None:
    poses = [_yaw(3.0 * i) for i in range(13)]  # 3 degrees a frame, no translation
    assert stages.keyframes(poses, translation_m=0.05, rotation_deg=8.9) == [0, 3, 6, 9, 12]


def test_a_still_camera_keeps_only_its_first_frame_and_zero_keeps_all() -> None:
    poses = [_yaw(0)] * 6
    assert stages.keyframes(poses, 0.05, 10.0) == [0]
    assert stages.keyframes(poses, 0.0, 10.0) == list(range(6))
    assert stages.keyframes(poses, 0.05, 0.0) == list(range(6))
    assert stages.keyframes([], 0.05, 10.0) == []


def test_distance_is_measured_from_the_last_kept_frame_not_the_previous() -> None:
    # Jitter back and forth by 4 cm never gets 5 cm from frame 0.
    poses = [_yaw(0, x=0.04 * (i % 2)) for i in range(8)]
    assert stages.keyframes(poses, 0.05, 10.0) == [0]


def test_select_frames_applies_stride_then_keyframes(tmp_path) -> None:
    scene = make_room_scene(n_frames=2, width=32, height=24)
    # 12 frames 2 cm apart along x, all looking at the room centre from afar (turns < 1 degree).
    scene.poses = [
        look_at(np.array([2.4, -0.11 + 0.02 * i, 1.5]), np.array([-20.0, 0.0, 0.4])) for i in range(12)
    ]
    dataset = open_dataset(write_7scenes(scene, tmp_path / "slide"))
    plan = stages.select_frames(dataset, SceneParams(keyframe_translation=0.059))
    assert plan.positions == [0, 3, 6, 9] and plan.n_frames_total == 12
    strided = stages.select_frames(dataset, SceneParams(stride=2, keyframe_translation=0.059))
    assert strided.positions == [0, 4, 8]  # strided frames are 4 cm apart: every other one is kept
    every = stages.select_frames(dataset, SceneParams(stride=2, keyframe_translation=0))
    assert every.positions == [0, 2, 4, 6, 8, 10]


@pytest.mark.parametrize(
    "bad",
    [{"keyframe_translation": -0.01}, {"keyframe_rotation": 181}, {"keyframe_rotation": "fast"}],
)
def test_keyframe_params_are_validated(bad) -> None:
    with pytest.raises(ValidationError) as err:
        SceneParams(**bad)
    assert next(iter(bad)) in str(err.value)
