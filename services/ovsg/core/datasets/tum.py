"""TUM RGB-D benchmark sequences (``rgbd_dataset_freiburgN_*``).

``rgb.txt`` and ``depth.txt`` list ``timestamp filename`` lines ('#' comments), ``groundtruth.txt``
lists ``timestamp tx ty tz qx qy qz qw`` (pose of the colour camera's optical centre in the world,
i.e. world_T_camera in OpenCV convention). Colour, depth and pose are matched by timestamp the way
TUM's associate.py does (pairs closer than 0.02 s, taken greedily by smallest difference, one to one):
colour with depth first, then those colour frames with the ground truth. Colour frames left without a
depth image or a pose are skipped (``skipped_frames``). Depth is uint16 / 5000 m, registered to colour.

Intrinsics: a ``camera.txt`` or ``intrinsics.txt`` holding ``fx fy cx cy`` wins; otherwise the
calibrated colour camera of the Freiburg sensor named in the folder name (freiburg1/2/3 or fr1/2/3).
Lens distortion is ignored (freiburg3 images are already undistorted).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ovsg.common.errors import InvalidInput

from .base import FrameFiles, RGBDDataset, check_intrinsics, check_pose, pinhole
from .files import data_lines, parse_floats

MAX_TIME_DIFFERENCE_S = 0.02
DEPTH_UNITS_PER_METRE = 5000.0
# TUM's calibrated colour cameras (fx, fy, cx, cy), https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats
FREIBURG_CAMERAS = {
    "1": (517.3, 516.5, 318.6, 255.3),
    "2": (520.9, 521.0, 325.1, 249.7),
    "3": (535.4, 539.2, 320.1, 247.6),
}
_INTRINSICS_FILES = ("camera.txt", "intrinsics.txt")
_FREIBURG = re.compile(r"freiburg([123])|(?:^|[_-])fr([123])(?:[_-]|$)", re.IGNORECASE)
_QUATERNION_TOL = 1e-3


def associate(a: np.ndarray, b: np.ndarray, max_difference: float) -> dict[int, int]:
    """TUM associate.py's matching: index into ``a`` -> index into ``b``.

    Written here because TUM ships it as a script, not a library; candidates are found with a sorted
    search instead of associate.py's all-pairs loop, so it stays linear for 100 Hz ground truth.
    """
    order = np.argsort(b, kind="stable")
    sorted_b = b[order]
    lo = np.searchsorted(sorted_b, a - max_difference, side="left")
    hi = np.searchsorted(sorted_b, a + max_difference, side="right")
    candidates = sorted(
        (abs(a[i] - sorted_b[j]), i, int(order[j]))
        for i in range(len(a))
        for j in range(lo[i], hi[i])
        if abs(a[i] - sorted_b[j]) < max_difference
    )
    matches: dict[int, int] = {}
    used_b: set[int] = set()
    for _, i, j in candidates:
        if i not in matches and j not in used_b:
            matches[i] = j
            used_b.add(j)
    return matches


class TumDataset(RGBDDataset):
    format = "tum"
    needs = (
        "rgb.txt and depth.txt ('timestamp file' lines), groundtruth.txt ('timestamp tx ty tz qx qy qz qw'), "
        "a freiburg1/2/3 folder name or camera.txt with 'fx fy cx cy'"
    )
    registered = True

    @classmethod
    def detect(cls, root: Path) -> bool:
        return (root / "rgb.txt").is_file() and (root / "depth.txt").is_file()

    def _listed_file(self, list_name: str, lineno: int, file: str) -> Path:
        path = self.root / file
        inside = path.resolve().is_relative_to(self.root.resolve())
        if Path(file).is_absolute() or not inside:
            raise InvalidInput(f"{list_name} row {lineno}: {file} is outside the dataset folder")
        if not path.is_file():
            raise InvalidInput(f"{list_name} row {lineno}: {file} does not exist")
        return path

    def _file_list(self, name: str) -> tuple[np.ndarray, list[tuple[int, str]]]:
        stamps, files = [], []
        for lineno, text in data_lines(self.root / name, name):
            fields = text.split()
            if len(fields) != 2:
                raise InvalidInput(
                    f"{name} row {lineno}: expected 'timestamp filename', got {len(fields)} fields"
                )
            stamps.append(parse_floats(fields[0], f"{name} row {lineno}", 1)[0])
            files.append((lineno, fields[1]))
        return np.array(stamps, dtype=np.float64), files

    def _groundtruth(self) -> tuple[np.ndarray, list[np.ndarray]]:
        stamps, poses = [], []
        for lineno, text in data_lines(self.root / "groundtruth.txt", "groundtruth.txt"):
            where = f"groundtruth.txt row {lineno}"
            t, tx, ty, tz, *quat = parse_floats(text, where, 8)
            if not np.isfinite([t, tx, ty, tz, *quat]).all():
                raise InvalidInput(f"{where}: pose has non-finite values")
            if abs(np.linalg.norm(quat) - 1.0) > _QUATERNION_TOL:
                raise InvalidInput(f"{where}: pose is not a rigid transform (quaternion is not unit length)")
            pose = np.eye(4)
            pose[:3, :3] = Rotation.from_quat(quat).as_matrix()  # scalar-last (x, y, z, w), as TUM writes it
            pose[:3, 3] = tx, ty, tz
            stamps.append(t)
            poses.append(check_pose(pose, where))
        return np.array(stamps, dtype=np.float64), poses

    def _camera(self) -> np.ndarray:
        for name in _INTRINSICS_FILES:
            if (self.root / name).is_file():
                lines = data_lines(self.root / name, name)
                if len(lines) != 1:
                    raise InvalidInput(f"{name}: expected one line 'fx fy cx cy', got {len(lines)} lines")
                lineno, text = lines[0]
                return check_intrinsics(pinhole(*parse_floats(text, f"{name} row {lineno}", 4)), name)
        match = _FREIBURG.search(self.root.name)
        if match is None:
            raise InvalidInput(
                f"cannot tell the TUM camera: folder {self.root.name!r} names no freiburg1/2/3 sensor "
                "and there is no camera.txt with 'fx fy cx cy'"
            )
        return pinhole(*FREIBURG_CAMERAS[match.group(1) or match.group(2)])

    def _index(self) -> list[FrameFiles]:
        K = self._camera()
        rgb_t, rgb_files = self._file_list("rgb.txt")
        depth_t, depth_files = self._file_list("depth.txt")
        pose_t, poses = self._groundtruth()
        with_depth = associate(rgb_t, depth_t, MAX_TIME_DIFFERENCE_S)
        matched = np.array(sorted(with_depth), dtype=np.int64)
        with_pose = {
            int(matched[k]): j for k, j in associate(rgb_t[matched], pose_t, MAX_TIME_DIFFERENCE_S).items()
        }
        frames = []
        for i in np.argsort(rgb_t, kind="stable"):
            i = int(i)
            if i not in with_pose:
                self.skipped_frames.append(i)
                continue
            color = self._listed_file("rgb.txt", *rgb_files[i])
            depth = self._listed_file("depth.txt", *depth_files[with_depth[i]])
            frames.append(FrameFiles(i, color, depth, poses[with_pose[i]], K, K, DEPTH_UNITS_PER_METRE))
        if not frames:
            raise InvalidInput(
                f"tum: no rgb.txt frame has a depth image and a groundtruth.txt pose within "
                f"{MAX_TIME_DIFFERENCE_S} s"
            )
        return frames
