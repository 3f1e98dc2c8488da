"""Write a SyntheticScene in the dataset layouts ovsg ingests (ARCHITECTURE.md, "Input layouts").

Ground truth (write_instances) goes to a folder of its own, so an uploaded dataset folder holds only
what a real capture would.
"""

from __future__ import annotations

import json
import tarfile
import zipfile
from pathlib import Path
from typing import Literal

import numpy as np
from PIL import Image

from .scene import SyntheticScene

REPLICA_DEPTH_SCALE = 6553.5  # NICE-SLAM's Replica export: uint16 depth = metres * 6553.5


def _uint16(depth_units: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(depth_units), 0, np.iinfo(np.uint16).max).astype(np.uint16)


def write_replica(scene: SyntheticScene, out_dir: Path, jpeg_quality: int = 95) -> Path:
    """NICE-SLAM Replica layout: results/frame%06d.jpg, results/depth%06d.png, traj.txt, cam_params.json."""
    out_dir = Path(out_dir)
    results = out_dir / "results"
    results.mkdir(parents=True, exist_ok=True)
    for i in range(len(scene.poses)):
        color, depth, _ = scene.render(i)
        Image.fromarray(color).save(results / f"frame{i:06d}.jpg", quality=jpeg_quality)
        Image.fromarray(_uint16(depth * REPLICA_DEPTH_SCALE)).save(results / f"depth{i:06d}.png")
    np.savetxt(out_dir / "traj.txt", np.stack([pose.reshape(16) for pose in scene.poses]), fmt="%.9e")
    K = scene.K
    camera = {"w": scene.width, "h": scene.height, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    (out_dir / "cam_params.json").write_text(json.dumps({"camera": {**camera, "scale": REPLICA_DEPTH_SCALE}}))
    return out_dir


def write_7scenes(scene: SyntheticScene, out_dir: Path, color_ext: Literal["png", "jpg"] = "png") -> Path:
    """7-Scenes layout: frame-%06d.color.{png,jpg}, frame-%06d.depth.png (uint16 mm, 0 = no hit),
    frame-%06d.pose.txt (4x4 world_T_camera), camera-intrinsics.txt (3x3)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for i, pose in enumerate(scene.poses):
        color, depth, _ = scene.render(i)
        Image.fromarray(color).save(out_dir / f"frame-{i:06d}.color.{color_ext}", quality=95)
        Image.fromarray(_uint16(depth * 1000.0)).save(out_dir / f"frame-{i:06d}.depth.png")
        np.savetxt(out_dir / f"frame-{i:06d}.pose.txt", pose, fmt="%.9e")
    np.savetxt(out_dir / "camera-intrinsics.txt", scene.K, fmt="%.9e")
    return out_dir


def write_instances(scene: SyntheticScene, out_dir: Path) -> Path:
    """Ground truth: instance%06d.png (uint16 object ids per pixel, 0 = no hit) and instances.json."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    for i in range(len(scene.poses)):
        Image.fromarray(scene.render(i)[2]).save(out_dir / f"instance{i:06d}.png")
    table = [
        {
            "id": o.id,
            "name": o.name,
            "class_name": o.class_name,
            "color": list(o.color),
            "color_name": o.color_name,
        }
        for o in scene.objects
    ]
    (out_dir / "instances.json").write_text(json.dumps({"objects": table}, indent=1))
    return out_dir


def make_archive(
    src_dir: Path, dest_path: Path, kind: Literal["zip", "tar", "tar.gz"] = "zip", top_dir: bool = True
) -> Path:
    """Pack src_dir's files; with top_dir the entries sit under src_dir's name (as `zip -r x.zip x/` does)."""
    src_dir, dest_path = Path(src_dir), Path(dest_path)
    files = sorted(p for p in src_dir.rglob("*") if p.is_file())
    names = [(Path(src_dir.name) if top_dir else Path()) / p.relative_to(src_dir) for p in files]
    if kind == "zip":
        with zipfile.ZipFile(dest_path, "w", zipfile.ZIP_DEFLATED) as archive:
            for path, name in zip(files, names, strict=True):
                archive.write(path, name.as_posix())
    elif kind in ("tar", "tar.gz"):
        with tarfile.open(dest_path, "w:gz" if kind == "tar.gz" else "w") as archive:
            for path, name in zip(files, names, strict=True):
                archive.add(path, name.as_posix())
    else:
        raise ValueError(f"unknown archive kind {kind!r}: use zip, tar or tar.gz")
    return dest_path
