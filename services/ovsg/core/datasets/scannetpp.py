"""ScanNet++ iPhone data after the toolkit's ``iphone.prepare_iphone_data`` extraction.

``iphone/rgb/frame_%06d.jpg`` (1920x1440), ``iphone/depth/frame_%06d.png`` (uint16 mm, 256x192) and
``iphone/pose_intrinsic_imu.json`` mapping ``"frame_%06d"`` to ``{"aligned_pose": 4x4, "intrinsic":
3x3, ...}`` (``"pose"`` is used when ``"aligned_pose"`` is absent). The root may also be the
``iphone`` folder itself. The poses are camera-to-world in the OpenCV camera convention already: the
toolkit's own ``iphone/arkit_pcl.py`` back-projects depth with ``K^-1 [u v 1]^T * z`` and applies
``aligned_pose`` unchanged, so no ARKit (y up, z back) flip is applied here. The intrinsics are for
the RGB image; depth intrinsics are those scaled to the depth resolution (as arkit_pcl.py does).
Only frames whose RGB image was extracted are used (the toolkit can extract a subset).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

import numpy as np

from ovsg.common.errors import InvalidInput

from .base import FrameFiles, RGBDDataset, check_intrinsics, check_pose
from .files import list_names

_JSON = "pose_intrinsic_imu.json"
_RGB = re.compile(r"^(frame_(\d+))\.jpg$")


def _matrix(entry: dict[str, Any], key: str, shape: tuple[int, int], where: str) -> np.ndarray:
    try:
        value = np.array(entry[key], dtype=np.float64)
    except (KeyError, TypeError, ValueError) as exc:
        raise InvalidInput(f"{where}: {key!r} missing or not numbers") from exc
    if value.size != shape[0] * shape[1]:
        raise InvalidInput(f"{where}: {key!r} must be {shape[0]}x{shape[1]}, got {value.size} values")
    return value.reshape(shape)


class ScanNetPPIphoneDataset(RGBDDataset):
    format = "scannetpp-iphone"
    needs = "iphone/rgb/frame_%06d.jpg, iphone/depth/frame_%06d.png, iphone/pose_intrinsic_imu.json"
    registered = False

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "iphone" / _JSON).is_file() or ((root / _JSON).is_file() and (root / "rgb").is_dir())

    def _load_json(self, data: Path) -> dict[str, Any]:
        name = self.name(data / _JSON)
        try:
            content = json.loads((data / _JSON).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InvalidInput(f"{name}: not valid JSON ({exc})") from exc
        if not isinstance(content, dict):
            raise InvalidInput(f"{name}: expected an object keyed by frame name")
        return content

    def _index(self) -> list[FrameFiles]:
        data = self.root / "iphone" if (self.root / "iphone" / _JSON).is_file() else self.root
        entries = self._load_json(data)
        json_name = self.name(data / _JSON)
        depths = list_names(data / "depth")
        rgb = sorted((int(m.group(2)), m.group(1)) for n in list_names(data / "rgb") if (m := _RGB.match(n)))
        frames = []
        for index, stem in rgb:
            entry = entries.get(stem)
            where = f"{json_name} {stem}"
            if not isinstance(entry, dict):
                raise InvalidInput(f"{json_name}: no entry for {stem} (rgb/{stem}.jpg exists)")
            if f"{stem}.png" not in depths:
                raise InvalidInput(
                    f"{self.name(data / 'depth' / (stem + '.png'))}: missing (rgb/{stem}.jpg exists)"
                )
            key = "aligned_pose" if "aligned_pose" in entry else "pose"
            pose = check_pose(_matrix(entry, key, (4, 4), where), where)
            K = check_intrinsics(_matrix(entry, "intrinsic", (3, 3), where), where)
            frames.append(
                FrameFiles(
                    index, data / "rgb" / f"{stem}.jpg", data / "depth" / f"{stem}.png", pose, K, None, 1000.0
                )
            )
        return frames
