"""Microsoft 7-Scenes as used by tsdf-fusion: one flat folder of numbered frames.

``frame-%06d.color.jpg`` (or ``.png``), ``frame-%06d.depth.png`` (uint16 mm; 0 and 65535 invalid),
``frame-%06d.pose.txt`` (4x4 world_T_camera) and ``camera-intrinsics.txt`` (3x3 K shared by colour
and depth, which must have the same size).
"""

from __future__ import annotations

import re
from pathlib import Path

from ovsg.common.errors import InvalidInput

from .base import FrameFiles, RGBDDataset, check_intrinsics, check_pose
from .files import list_names, read_matrix

_FRAME = re.compile(r"^frame-(\d+)\.(color\.jpg|color\.png|depth\.png|pose\.txt)$")
_INTRINSICS = "camera-intrinsics.txt"


class SevenScenesDataset(RGBDDataset):
    format = "7scenes"
    needs = "frame-%06d.color.jpg|png, frame-%06d.depth.png, frame-%06d.pose.txt, camera-intrinsics.txt"
    registered = True

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "frame-000000.pose.txt").is_file() or (
            (root / _INTRINSICS).is_file() and any(root.glob("frame-*.pose.txt"))
        )

    def _index(self) -> list[FrameFiles]:
        if not (self.root / _INTRINSICS).is_file():
            raise InvalidInput(
                f"{_INTRINSICS}: missing (3x3 K; Microsoft 7-Scenes' Kinect is 585 0 320 / 0 585 240 / 0 0 1)"
            )
        K = check_intrinsics(read_matrix(self.root / _INTRINSICS, _INTRINSICS, 3, 3), _INTRINSICS)
        parts: dict[int, dict[str, str]] = {}
        for name in list_names(self.root):
            m = _FRAME.match(name)
            if m:
                parts.setdefault(int(m.group(1)), {})[m.group(2).split(".")[0]] = name
        frames = []
        for index in sorted(parts):
            have = parts[index]
            stem = f"frame-{index:06d}"
            for kind, expected in (("pose", ".pose.txt"), ("color", ".color.jpg"), ("depth", ".depth.png")):
                if kind not in have:
                    present = ", ".join(sorted(have.values()))
                    raise InvalidInput(f"{stem}{expected}: missing (have {present})")
            pose_name = have["pose"]
            pose = check_pose(read_matrix(self.root / pose_name, pose_name, 4, 4), pose_name)
            frames.append(
                FrameFiles(index, self.root / have["color"], self.root / have["depth"], pose, K, K, 1000.0)
            )
        return frames
