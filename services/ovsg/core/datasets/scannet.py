"""ScanNet as exported by its SensReader.

``color/%d.jpg`` (1296x968 typically), ``depth/%d.png`` (uint16 mm, 640x480 typically),
``pose/%d.txt`` (4x4 world_T_camera) and ``intrinsic/intrinsic_color.txt`` /
``intrinsic/intrinsic_depth.txt`` (4x4; the top-left 3x3 is K). Colour and depth have their own
resolution and intrinsics. ScanNet marks frames whose tracking failed with a pose of -inf: those
frames are skipped (listed in ``skipped_frames``); any other non-finite or non-rigid pose is an error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ovsg.common.errors import InvalidInput

from .base import FrameFiles, RGBDDataset, check_intrinsics, check_pose
from .files import list_names, read_matrix


class ScanNetDataset(RGBDDataset):
    format = "scannet"
    needs = "color/%d.jpg, depth/%d.png, pose/%d.txt, intrinsic/intrinsic_color.txt and intrinsic_depth.txt"
    registered = False

    @classmethod
    def detect(cls, root: Path) -> bool:
        return all((root / d).is_dir() for d in ("color", "depth", "pose", "intrinsic"))

    def _intrinsics(self, which: str) -> np.ndarray:
        name = f"intrinsic/intrinsic_{which}.txt"
        return check_intrinsics(read_matrix(self.root / name, name, 4, 4)[:3, :3], name)

    def _index(self) -> list[FrameFiles]:
        K_color, K_depth = self._intrinsics("color"), self._intrinsics("depth")
        colors, depths = list_names(self.root / "color"), list_names(self.root / "depth")
        poses = sorted(
            int(n[:-4]) for n in list_names(self.root / "pose") if n.endswith(".txt") and n[:-4].isdigit()
        )
        frames = []
        for index in poses:
            pose_name = f"pose/{index}.txt"
            pose = read_matrix(self.root / pose_name, pose_name, 4, 4)
            if np.isneginf(pose).any():  # ScanNet's "tracking lost" marker
                self.skipped_frames.append(index)
                continue
            check_pose(pose, pose_name)
            for folder, names, ext in (("color", colors, ".jpg"), ("depth", depths, ".png")):
                if f"{index}{ext}" not in names:
                    raise InvalidInput(f"{folder}/{index}{ext}: missing ({pose_name} exists)")
            frames.append(
                FrameFiles(
                    index,
                    self.root / f"color/{index}.jpg",
                    self.root / f"depth/{index}.png",
                    pose,
                    K_color,
                    K_depth,
                    1000.0,
                )
            )
        n_color = sum(1 for n in colors if n.endswith(".jpg"))
        if n_color != len(poses):
            raise InvalidInput(f"pose/ has {len(poses)} poses but color/ has {n_color} images")
        return frames
