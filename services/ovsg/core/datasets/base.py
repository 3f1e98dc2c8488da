"""The frame every RGB-D layout decodes to, and the loader base class.

Conventions (every layout): metres, OpenCV camera (x right, y down, z forward), poses are
world_T_camera (camera-to-world). A layout's ``__init__`` checks the cheap things eagerly (files
exist, counts match, poses and intrinsics parse and are valid); ``load`` decodes images lazily.
"""

from __future__ import annotations

import abc
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ovsg.common.errors import InvalidInput

from .files import read_color, read_depth

# max |R^T R - I|: 7-Scenes' poses deviate by up to 2.4e-4; a 0.3 % scale error is already 6e-3
_ROTATION_TOL = 5e-3
_ASPECT_TOL = 0.02  # relative difference of colour and depth aspect ratios in unregistered layouts


@dataclass
class Frame:
    index: int  # index in the original sequence (before stride)
    color: np.ndarray  # (Hc, Wc, 3) uint8 RGB
    depth: np.ndarray  # (Hd, Wd) float32 metres, 0 where invalid
    world_T_camera: np.ndarray  # (4, 4) float64, OpenCV camera, metres
    K_color: np.ndarray  # (3, 3) float64 intrinsics of the colour image
    K_depth: np.ndarray  # (3, 3) float64 intrinsics of the depth image (== K_color when registered)


@dataclass(frozen=True)
class FrameFiles:
    """What a layout's index knows about one frame before decoding it."""

    index: int
    color: Path
    depth: Path
    world_T_camera: np.ndarray
    K_color: np.ndarray
    K_depth: np.ndarray | None  # None: K_color rescaled to the depth image's resolution
    depth_units_per_metre: float
    color_size: tuple[int, int] | None = None  # (w, h) the intrinsics were given for, if the layout says


def check_pose(T: np.ndarray, where: str) -> np.ndarray:
    """Return ``T`` if it is a finite rigid 4x4 transform, else InvalidInput naming ``where``."""
    if T.shape != (4, 4):
        raise InvalidInput(f"{where}: pose must be 4x4, got {'x'.join(map(str, T.shape))}")
    if not np.isfinite(T).all():
        raise InvalidInput(f"{where}: pose has non-finite values")
    R = T[:3, :3]
    orthonormal = np.abs(R.T @ R - np.eye(3)).max() <= _ROTATION_TOL and np.linalg.det(R) > 0
    if not orthonormal or not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise InvalidInput(
            f"{where}: pose is not a rigid transform (rotation must be orthonormal with det +1, "
            "last row 0 0 0 1)"
        )
    return T


def check_intrinsics(K: np.ndarray, where: str) -> np.ndarray:
    """Return ``K`` if it is a pinhole camera matrix (fx, fy > 0, last row 0 0 1)."""
    if K.shape != (3, 3) or not np.isfinite(K).all() or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InvalidInput(f"{where}: not a camera matrix (need 3x3 with fx, fy > 0)")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise InvalidInput(f"{where}: not a camera matrix (last row must be 0 0 1)")
    return K


def pinhole(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def _size(shape: tuple[int, ...]) -> str:
    return f"{shape[1]}x{shape[0]}"


class RGBDDataset(abc.ABC):
    format: ClassVar[str]
    needs: ClassVar[str]  # what the layout is made of, for the "unknown layout" message
    registered: ClassVar[bool]  # depth pixels are aligned with colour pixels (same size, same K)

    def __init__(self, root: Path):
        self.root = Path(root)
        self.skipped_frames: list[int] = []  # frames a layout drops while indexing (documented per layout)
        self._frames = self._index()
        if not self._frames:
            raise InvalidInput(f"{self.format} dataset has no frames")

    @classmethod
    @abc.abstractmethod
    def detect(cls, root: Path) -> bool:
        """Cheap test (a few stat calls) whether ``root`` is laid out like this format."""

    @abc.abstractmethod
    def _index(self) -> list[FrameFiles]:
        """Validate the layout and list its frames in sequence order."""

    def name(self, path: Path) -> str:
        """``path`` relative to the dataset root, as error messages show it."""
        try:
            return path.relative_to(self.root).as_posix()
        except ValueError:
            return path.as_posix()

    def __len__(self) -> int:
        return len(self._frames)

    def pose(self, i: int) -> np.ndarray:
        """world_T_camera of the i-th frame, without decoding its images."""
        return self._frames[i].world_T_camera

    def load(self, i: int) -> Frame:
        """Decode the i-th frame (0-based position in this dataset)."""
        if not 0 <= i < len(self._frames):
            raise IndexError(f"frame {i} out of range (dataset has {len(self._frames)})")
        f = self._frames[i]
        color = read_color(f.color, self.name(f.color))
        depth = read_depth(f.depth, self.name(f.depth), f.depth_units_per_metre)
        if f.color_size is not None and (color.shape[1], color.shape[0]) != f.color_size:
            w, h = f.color_size
            raise InvalidInput(
                f"{self.name(f.color)}: colour is {_size(color.shape)} but the intrinsics are for {w}x{h}"
            )
        if self.registered and depth.shape != color.shape[:2]:
            raise InvalidInput(
                f"{self.name(f.depth)}: depth is {_size(depth.shape)} but colour is {_size(color.shape)}"
            )
        K_depth = f.K_depth if f.K_depth is not None else self._rescaled(f, color.shape, depth.shape)
        return Frame(f.index, color, depth, f.world_T_camera, f.K_color, K_depth)

    def _rescaled(
        self, f: FrameFiles, color_shape: tuple[int, ...], depth_shape: tuple[int, ...]
    ) -> np.ndarray:
        """Colour intrinsics scaled to the depth image (same field of view, lower resolution)."""
        sx, sy = depth_shape[1] / color_shape[1], depth_shape[0] / color_shape[0]
        if abs(sx / sy - 1.0) > _ASPECT_TOL:
            raise InvalidInput(
                f"{self.name(f.depth)}: depth {_size(depth_shape)} and colour {_size(color_shape)} "
                "do not have the same aspect ratio"
            )
        return np.diag([sx, sy, 1.0]) @ f.K_color

    def frames(self, stride: int = 1) -> Iterator[Frame]:
        """Every ``stride``-th frame, starting with the first."""
        if stride < 1:
            raise InvalidInput(f"stride must be >= 1, got {stride}")
        for i in range(0, len(self._frames), stride):
            yield self.load(i)
