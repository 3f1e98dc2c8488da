"""Replica in the NICE-SLAM layout.

``results/frame%06d.jpg``, ``results/depth%06d.png`` (uint16, divided by ``scale``), ``traj.txt``
(one row of 16 floats per frame: row-major 4x4 world_T_camera) and ``cam_params.json``
``{"camera": {"w", "h", "fx", "fy", "cx", "cy", "scale"}}``. NICE-SLAM's own Replica copy has no
cam_params.json; then the Replica camera of NICE-SLAM's config is used (``REPLICA_DEFAULT_CAMERA``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from ovsg.common.errors import InvalidInput

from .base import FrameFiles, RGBDDataset, check_intrinsics, check_pose, pinhole
from .files import data_lines, list_names, parse_floats

REPLICA_DEFAULT_CAMERA = {
    "w": 1200,
    "h": 680,
    "fx": 600.0,
    "fy": 600.0,
    "cx": 599.5,
    "cy": 339.5,
    "scale": 6553.5,
}
_COLOR_EXTS = (".jpg", ".png")


class ReplicaDataset(RGBDDataset):
    format = "replica"
    needs = "results/frame%06d.jpg, results/depth%06d.png, traj.txt (16 floats per row), cam_params.json"
    registered = True

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "results").is_dir() and (root / "traj.txt").is_file()

    def _camera(self) -> dict[str, Any]:
        path = self.root / "cam_params.json"
        if not path.is_file():
            return dict(REPLICA_DEFAULT_CAMERA)
        try:
            camera = json.loads(path.read_text(encoding="utf-8"))["camera"]
        except (ValueError, KeyError, TypeError) as exc:
            raise InvalidInput(f'cam_params.json: expected {{"camera": {{...}}}} ({exc})') from exc
        if not isinstance(camera, dict):
            raise InvalidInput("cam_params.json: 'camera' must be an object")
        values = {"scale": REPLICA_DEFAULT_CAMERA["scale"], **camera}
        for key in REPLICA_DEFAULT_CAMERA:
            if key not in values:
                raise InvalidInput(f"cam_params.json: missing camera.{key}")
            if isinstance(values[key], bool) or not isinstance(values[key], (int, float)) or values[key] <= 0:
                raise InvalidInput(f"cam_params.json: camera.{key} must be a positive number")
        return values

    def _index(self) -> list[FrameFiles]:
        cam = self._camera()
        K = check_intrinsics(pinhole(cam["fx"], cam["fy"], cam["cx"], cam["cy"]), "cam_params.json")
        size = (int(cam["w"]), int(cam["h"]))
        rows = data_lines(self.root / "traj.txt", "traj.txt")
        results = self.root / "results"
        names = list_names(results)
        frames = []
        for i, (lineno, text) in enumerate(rows):
            where = f"traj.txt row {lineno}"
            pose = check_pose(np.array(parse_floats(text, where, 16)).reshape(4, 4), where)
            color = next((f"frame{i:06d}{e}" for e in _COLOR_EXTS if f"frame{i:06d}{e}" in names), None)
            if color is None:
                raise InvalidInput(
                    f"results/frame{i:06d}.jpg: missing (traj.txt row {lineno} has a pose for it)"
                )
            depth = f"depth{i:06d}.png"
            if depth not in names:
                raise InvalidInput(f"results/{depth}: missing (traj.txt row {lineno} has a pose for it)")
            frames.append(FrameFiles(i, results / color, results / depth, pose, K, K, cam["scale"], size))
        n_color = sum(1 for n in names if n.startswith("frame") and n.endswith(_COLOR_EXTS))
        n_depth = sum(1 for n in names if n.startswith("depth") and n.endswith(".png"))
        if n_color != len(rows) or n_depth != len(rows):
            raise InvalidInput(
                f"traj.txt has {len(rows)} rows but results/ has {n_color} colour and {n_depth} depth images"
            )
        return frames
