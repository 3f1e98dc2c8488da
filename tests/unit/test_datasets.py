"""RGB-D loaders: each layout on a tiny scene written here (a plane at known depth, known poses and
intrinsics), and each rejection path with the message it gives."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from ovsg.common.errors import InvalidInput
from ovsg.core.datasets import (
    LAYOUTS,
    ReplicaDataset,
    ScanNetDataset,
    ScanNetPPIphoneDataset,
    SevenScenesDataset,
    TumDataset,
    open_dataset,
)
from ovsg.core.datasets.replica import REPLICA_DEFAULT_CAMERA
from ovsg.core.datasets.tum import FREIBURG_CAMERAS, associate

W, H = 32, 24
K = np.array([[20.0, 0.0, 15.5], [0.0, 21.0, 11.5], [0.0, 0.0, 1.0]])
N = 3


def pose(k: int) -> np.ndarray:
    a = np.deg2rad(30.0 * k)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = [0.5 * k, 2.0, -1.0]
    return T


def plane_depth(k: int) -> float:
    return 1.0 + 0.5 * k


def colour(k: int) -> tuple[int, int, int]:
    return (40 + 60 * k, 120, 200 - 50 * k)


def write_color(path: Path, k: int, size: tuple[int, int] = (W, H)) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, colour(k)).save(path, quality=95)


def write_depth(path: Path, k: int, units_per_metre: float, size: tuple[int, int] = (W, H)) -> None:
    """The plane of frame k, with one 0 and one 65535 (invalid) pixel in the top-left corner."""
    raw = np.full((size[1], size[0]), round(plane_depth(k) * units_per_metre), dtype=np.uint16)
    raw[0, 0], raw[0, 1] = 0, 65535
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(raw).save(path)


def matrix_text(M: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.10f}" for v in row) for row in M) + "\n"


def assert_frame(frame, k: int, units_per_metre: float, K_color: np.ndarray, jpeg: bool) -> None:
    assert frame.color.dtype == np.uint8 and frame.color.shape[2] == 3
    tol = 4 if jpeg else 0
    assert np.abs(frame.color.astype(int) - colour(k)).max() <= tol
    assert frame.depth.dtype == np.float32
    assert frame.depth[0, 0] == 0.0 and frame.depth[0, 1] == 0.0  # raw 0 and 65535
    valid = frame.depth.copy()
    valid[0, :2] = plane_depth(k)
    np.testing.assert_allclose(valid, plane_depth(k), atol=0.5 / units_per_metre)
    np.testing.assert_allclose(frame.world_T_camera, pose(k), atol=1e-9)
    assert frame.world_T_camera.dtype == np.float64 and frame.K_color.dtype == np.float64
    np.testing.assert_allclose(frame.K_color, K_color)


# ---------------------------------------------------------------- layout writers


def write_replica(root: Path, cam_params: bool = True) -> Path:
    scale = 6553.5
    for k in range(N):
        write_color(root / "results" / f"frame{k:06d}.jpg", k)
        write_depth(root / "results" / f"depth{k:06d}.png", k, scale)
    rows = [" ".join(f"{v:.10f}" for v in pose(k).ravel()) for k in range(N)]
    (root / "traj.txt").write_text("\n".join(rows) + "\n")
    if cam_params:
        camera = {"w": W, "h": H, "fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2], "scale": scale}
        (root / "cam_params.json").write_text(json.dumps({"camera": camera}))
    return root


def write_7scenes(root: Path) -> Path:
    root.mkdir(parents=True)
    for k in range(N):
        write_color(root / f"frame-{k:06d}.color.png", k)
        write_depth(root / f"frame-{k:06d}.depth.png", k, 1000.0)
        (root / f"frame-{k:06d}.pose.txt").write_text(matrix_text(pose(k)))
    (root / "camera-intrinsics.txt").write_text(matrix_text(K))
    return root


K_DEPTH_SCANNET = np.array([[10.0, 0.0, 7.5], [0.0, 10.5, 5.5], [0.0, 0.0, 1.0]])


def write_scannet(root: Path) -> Path:
    for k in range(N):
        write_color(root / "color" / f"{k}.jpg", k)
        write_depth(root / "depth" / f"{k}.png", k, 1000.0, size=(W // 2, H // 2))
        (root / "pose").mkdir(exist_ok=True)
        (root / "pose" / f"{k}.txt").write_text(matrix_text(pose(k)))
    (root / "intrinsic").mkdir()
    for name, K3 in (("color", K), ("depth", K_DEPTH_SCANNET)):
        K4 = np.eye(4)
        K4[:3, :3] = K3
        (root / "intrinsic" / f"intrinsic_{name}.txt").write_text(matrix_text(K4))
    return root


def quaternion_xyzw(T: np.ndarray) -> tuple[float, float, float, float]:
    """Our poses rotate about z only: q = (0, 0, sin(a/2), cos(a/2))."""
    a = np.arctan2(T[1, 0], T[0, 0])
    return (0.0, 0.0, float(np.sin(a / 2)), float(np.cos(a / 2)))


RGB_T = [100.0, 100.033, 100.066, 100.5]  # the last has no depth within 0.02 s


def write_tum(root: Path) -> Path:
    rgb_lines, depth_lines, gt_lines = (
        ["# colour images"],
        ["# depth maps"],
        ["# timestamp tx ty tz qx qy qz qw"],
    )
    for k, t in enumerate(RGB_T):
        write_color(root / "rgb" / f"{t:.6f}.png", k % N)
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if k < N:
            td = t + 0.004
            write_depth(root / "depth" / f"{td:.6f}.png", k, 5000.0)
            depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
            tx, ty, tz = pose(k)[:3, 3]
            gt_lines.append(f"{t - 0.003:.4f} {tx} {ty} {tz} " + " ".join(map(str, quaternion_xyzw(pose(k)))))
            gt_lines.append(f"{t + 0.012:.4f} 9 9 9 0 0 0 1")  # a farther sample that must not win
    for name, lines in (("rgb.txt", rgb_lines), ("depth.txt", depth_lines), ("groundtruth.txt", gt_lines)):
        (root / name).write_text("\n".join(lines) + "\n")
    return root


def write_scannetpp(root: Path) -> Path:
    iphone = root / "iphone"
    entries = {}
    for k in range(N):
        write_color(iphone / "rgb" / f"frame_{k:06d}.jpg", k)
        write_depth(iphone / "depth" / f"frame_{k:06d}.png", k, 1000.0, size=(W // 4, H // 4))
        entries[f"frame_{k:06d}"] = {
            "aligned_pose": pose(k).tolist(),
            "pose": np.eye(4).tolist(),
            "intrinsic": K.tolist(),
        }
    entries["frame_000099"] = {
        "aligned_pose": np.eye(4).tolist(),
        "intrinsic": K.tolist(),
    }  # rgb not extracted
    (iphone / "pose_intrinsic_imu.json").write_text(json.dumps(entries))
    return root


# ---------------------------------------------------------------- loading each layout


def test_replica(tmp_path: Path) -> None:
    ds = open_dataset(write_replica(tmp_path / "room0"))
    assert isinstance(ds, ReplicaDataset) and len(ds) == N
    for k, frame in enumerate(ds.frames()):
        assert frame.index == k
        assert_frame(frame, k, 6553.5, K, jpeg=True)
        np.testing.assert_array_equal(frame.K_depth, frame.K_color)


def test_replica_without_cam_params_uses_replica_camera(tmp_path: Path) -> None:
    root = write_replica(tmp_path / "room0", cam_params=False)
    c = REPLICA_DEFAULT_CAMERA
    write_color(root / "results" / "frame000000.jpg", 0, size=(c["w"], c["h"]))
    write_depth(root / "results" / "depth000000.png", 0, c["scale"], size=(c["w"], c["h"]))
    ds = open_dataset(root)
    frame = ds.load(0)
    np.testing.assert_allclose(frame.K_color, [[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]])
    assert frame.depth[5, 5] == pytest.approx(plane_depth(0), abs=1e-4)
    with pytest.raises(
        InvalidInput, match=r"results/frame000001\.jpg: colour is 32x24 but the intrinsics are for 1200x680"
    ):
        ds.load(1)


def test_7scenes(tmp_path: Path) -> None:
    ds = open_dataset(write_7scenes(tmp_path / "seq"))
    assert isinstance(ds, SevenScenesDataset) and len(ds) == N
    assert [f.index for f in ds.frames(stride=2)] == [0, 2]
    for k in range(N):
        assert_frame(ds.load(k), k, 1000.0, K, jpeg=False)


def test_scannet_skips_invalid_poses_and_keeps_depth_intrinsics(tmp_path: Path) -> None:
    root = write_scannet(tmp_path / "scene0000_00")
    (root / "pose" / "1.txt").write_text(matrix_text(np.full((4, 4), -np.inf)))
    ds = open_dataset(root)
    assert isinstance(ds, ScanNetDataset)
    assert len(ds) == 2 and ds.skipped_frames == [1]
    frames = list(ds.frames())
    assert [f.index for f in frames] == [0, 2]
    for frame in frames:
        assert_frame(frame, frame.index, 1000.0, K, jpeg=True)
        assert frame.depth.shape == (H // 2, W // 2) and frame.color.shape[:2] == (H, W)
        np.testing.assert_allclose(frame.K_depth, K_DEPTH_SCANNET)


def test_tum_associates_like_associate_py(tmp_path: Path) -> None:
    ds = open_dataset(write_tum(tmp_path / "rgbd_dataset_freiburg1_desk"))
    assert isinstance(ds, TumDataset)
    assert len(ds) == N and ds.skipped_frames == [3]
    fx, fy, cx, cy = FREIBURG_CAMERAS["1"]
    K_fr1 = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    for k, frame in enumerate(ds.frames()):
        assert frame.index == k
        assert_frame(frame, k, 5000.0, K_fr1, jpeg=False)
        np.testing.assert_array_equal(frame.K_depth, frame.K_color)


def test_tum_camera_file_overrides_folder_name(tmp_path: Path) -> None:
    root = write_tum(tmp_path / "my_capture")
    with pytest.raises(InvalidInput, match="cannot tell the TUM camera"):
        open_dataset(root)
    (root / "camera.txt").write_text("# fx fy cx cy\n20 21 15.5 11.5\n")
    np.testing.assert_allclose(open_dataset(root).load(0).K_color, K)


def test_associate_is_greedy_one_to_one() -> None:
    a, b = np.array([0.0, 0.012, 5.0]), np.array([0.008, 0.03])
    # nearest-per-a would map both 0 and 1 to b[0]; associate.py takes the closest pair (1, 0) first,
    # then (1, 1) and (0, 0) are taken, and 0.03 - 0.0 is beyond 0.02.
    assert associate(a, b, 0.02) == {1: 0}
    assert associate(a, np.array([]), 0.02) == {}


@pytest.mark.parametrize("iphone_root", [False, True])
def test_scannetpp_iphone(tmp_path: Path, iphone_root: bool) -> None:
    root = write_scannetpp(tmp_path / "0a5c013435")
    ds = open_dataset(root / "iphone" if iphone_root else root)
    assert isinstance(ds, ScanNetPPIphoneDataset) and len(ds) == N
    for k, frame in enumerate(ds.frames()):
        assert frame.index == k
        assert_frame(frame, k, 1000.0, K, jpeg=True)  # aligned_pose wins over pose
        assert frame.depth.shape == (H // 4, W // 4)
        np.testing.assert_allclose(frame.K_depth, np.diag([0.25, 0.25, 1.0]) @ K)


def test_depth_stays_16_bit(tmp_path: Path) -> None:
    """Raw values far above 255 decode exactly (no 8-bit conversion on the way)."""
    root = write_7scenes(tmp_path / "seq")
    raw = np.arange(W * H, dtype=np.uint16).reshape(H, W) * 80 + 1
    Image.fromarray(raw).save(root / "frame-000000.depth.png")
    np.testing.assert_allclose(open_dataset(root).load(0).depth, raw / 1000.0, rtol=1e-6)


# ---------------------------------------------------------------- rejections


def test_missing_depth_names_the_file(tmp_path: Path) -> None:
    root = write_replica(tmp_path / "room0")
    (root / "results" / "depth000001.png").unlink()
    with pytest.raises(InvalidInput, match=r"results/depth000001\.png: missing"):
        open_dataset(root)
    root = write_7scenes(tmp_path / "seq")
    (root / "frame-000002.depth.png").unlink()
    with pytest.raises(InvalidInput, match=r"frame-000002\.depth\.png: missing"):
        open_dataset(root)
    root = write_scannetpp(tmp_path / "pp")
    (root / "iphone" / "depth" / "frame_000001.png").unlink()
    with pytest.raises(InvalidInput, match=r"iphone/depth/frame_000001\.png: missing"):
        open_dataset(root)


def test_extra_images_without_poses(tmp_path: Path) -> None:
    root = write_replica(tmp_path / "room0")
    write_color(root / "results" / "frame000003.jpg", 0)
    with pytest.raises(
        InvalidInput, match="traj.txt has 3 rows but results/ has 4 colour and 3 depth images"
    ):
        open_dataset(root)
    root = write_7scenes(tmp_path / "seq")
    (root / "frame-000001.pose.txt").unlink()
    with pytest.raises(InvalidInput, match=r"frame-000001\.pose\.txt: missing"):
        open_dataset(root)


def test_mismatched_depth_size(tmp_path: Path) -> None:
    root = write_replica(tmp_path / "room0")
    write_depth(root / "results" / "depth000002.png", 2, 6553.5, size=(W // 2, H // 2))
    ds = open_dataset(root)
    ds.load(0)
    with pytest.raises(InvalidInput, match=r"results/depth000002\.png: depth is 16x12 but colour is 32x24"):
        ds.load(2)
    root = write_scannetpp(tmp_path / "pp")
    write_depth(root / "iphone" / "depth" / "frame_000000.png", 0, 1000.0, size=(8, 8))
    with pytest.raises(InvalidInput, match="do not have the same aspect ratio"):
        open_dataset(root).load(0)


def test_bad_pose_row_names_file_and_line(tmp_path: Path) -> None:
    root = write_replica(tmp_path / "room0")
    lines = (root / "traj.txt").read_text().splitlines()
    lines[1] = " ".join(lines[1].split()[:12])
    (root / "traj.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(InvalidInput, match="traj.txt row 2: expected 16 floats, got 12"):
        open_dataset(root)
    root = write_7scenes(tmp_path / "seq")
    text = (root / "frame-000001.pose.txt").read_text().splitlines()
    text[2] = "0 0 1"
    (root / "frame-000001.pose.txt").write_text("\n".join(text))
    with pytest.raises(InvalidInput, match=r"frame-000001\.pose\.txt row 3: expected 4 floats, got 3"):
        open_dataset(root)
    root = write_tum(tmp_path / "rgbd_dataset_freiburg2_x")
    (root / "groundtruth.txt").write_text("# header\n100.0 1 2 3 zero 0 0 1\n")
    with pytest.raises(InvalidInput, match="groundtruth.txt row 2: could not convert"):
        open_dataset(root)


def test_non_rigid_and_non_finite_poses(tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "seq")
    scaled = pose(1)
    scaled[:3, :3] *= 1.05
    (root / "frame-000001.pose.txt").write_text(matrix_text(scaled))
    with pytest.raises(InvalidInput, match=r"frame-000001\.pose\.txt: pose is not a rigid transform"):
        open_dataset(root)
    reflected = pose(1) @ np.diag([1.0, 1.0, -1.0, 1.0])
    (root / "frame-000001.pose.txt").write_text(matrix_text(reflected))
    with pytest.raises(InvalidInput, match="pose is not a rigid transform"):
        open_dataset(root)
    bad_row = pose(1)
    bad_row[3] = [0, 0, 1, 1]
    (root / "frame-000001.pose.txt").write_text(matrix_text(bad_row))
    with pytest.raises(InvalidInput, match="pose is not a rigid transform"):
        open_dataset(root)
    root = write_scannet(tmp_path / "scene")
    (root / "pose" / "2.txt").write_text(matrix_text(np.full((4, 4), np.nan)))
    with pytest.raises(InvalidInput, match=r"pose/2\.txt: pose has non-finite values"):
        open_dataset(root)
    root = write_tum(tmp_path / "rgbd_dataset_freiburg3_x")
    (root / "groundtruth.txt").write_text("100.0 1 2 3 0 0 0.5 0.5\n")
    with pytest.raises(InvalidInput, match="groundtruth.txt row 1: pose is not a rigid transform"):
        open_dataset(root)


def test_bad_intrinsics_and_images(tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "seq")
    (root / "camera-intrinsics.txt").unlink()
    with pytest.raises(InvalidInput, match="camera-intrinsics.txt: missing"):
        open_dataset(root)
    (root / "camera-intrinsics.txt").write_text(matrix_text(np.zeros((3, 3))))
    with pytest.raises(InvalidInput, match="camera-intrinsics.txt: not a camera matrix"):
        open_dataset(root)
    (root / "camera-intrinsics.txt").write_text(matrix_text(K))
    (root / "frame-000001.color.png").write_bytes(b"not an image")
    Image.new("L", (W, H), 7).save(root / "frame-000002.depth.png")
    ds = open_dataset(root)
    with pytest.raises(InvalidInput, match=r"frame-000001\.color\.png: cannot decode image"):
        ds.load(1)
    with pytest.raises(
        InvalidInput, match=r"frame-000002\.depth\.png: depth must be a 16-bit single-channel PNG"
    ):
        ds.load(2)
    root = write_replica(tmp_path / "room0")
    (root / "cam_params.json").write_text(json.dumps({"camera": {"w": W, "h": H, "fx": 1, "fy": 1, "cx": 1}}))
    with pytest.raises(InvalidInput, match="cam_params.json: missing camera.cy"):
        open_dataset(root)


def test_tum_listed_file_must_stay_inside(tmp_path: Path) -> None:
    root = write_tum(tmp_path / "rgbd_dataset_freiburg1_x")
    lines = (root / "rgb.txt").read_text().splitlines()
    lines[1] = "100.000000 ../../etc/passwd"
    (root / "rgb.txt").write_text("\n".join(lines))
    with pytest.raises(
        InvalidInput, match=r"rgb.txt row 2: \.\./\.\./etc/passwd is outside the dataset folder"
    ):
        open_dataset(root)


def test_scannetpp_missing_json_entry(tmp_path: Path) -> None:
    root = write_scannetpp(tmp_path / "pp")
    write_color(root / "iphone" / "rgb" / "frame_000005.jpg", 0)
    with pytest.raises(InvalidInput, match="iphone/pose_intrinsic_imu.json: no entry for frame_000005"):
        open_dataset(root)


def test_unknown_layout_lists_what_each_needs(tmp_path: Path) -> None:
    (tmp_path / "stuff").mkdir()
    (tmp_path / "stuff" / "readme.txt").write_text("hello")
    with pytest.raises(InvalidInput) as err:
        open_dataset(tmp_path / "stuff")
    message = err.value.message
    assert message.startswith("unknown dataset layout")
    for cls in LAYOUTS:
        assert f"{cls.format}: {cls.needs}" in message
    assert (
        "traj.txt" in message and "camera-intrinsics.txt" in message and "pose_intrinsic_imu.json" in message
    )


def test_explicit_format(tmp_path: Path) -> None:
    root = write_7scenes(tmp_path / "seq")
    assert isinstance(open_dataset(root, "7scenes"), SevenScenesDataset)
    with pytest.raises(InvalidInput, match=r"not in the 'replica' layout .*it looks like '7scenes'"):
        open_dataset(root, "replica")
    with pytest.raises(InvalidInput, match=r"unknown format 'kitti'; known formats: replica, 7scenes"):
        open_dataset(root, "kitti")


def test_each_layout_is_detected_only_as_itself(tmp_path: Path) -> None:
    writers = {
        "replica": write_replica,
        "7scenes": write_7scenes,
        "scannet": write_scannet,
        "tum": write_tum,
        "scannetpp-iphone": write_scannetpp,
    }
    assert set(writers) == {cls.format for cls in LAYOUTS}
    for name, writer in writers.items():
        root = writer(tmp_path / f"rgbd_dataset_freiburg1_{name}")
        assert [cls.format for cls in LAYOUTS if cls.detect(root)] == [name]
        shutil.rmtree(root)


def test_stride_must_be_positive(tmp_path: Path) -> None:
    ds = open_dataset(write_7scenes(tmp_path / "seq"))
    with pytest.raises(InvalidInput, match="stride must be >= 1"):
        next(ds.frames(0))


@pytest.mark.parametrize("depth16", [False, True], ids=["colour", "depth"])
def test_oversized_frames_are_refused_from_their_header(tmp_path: Path, depth16: bool) -> None:
    """A 13000x13000 frame (0.5 MB of PNG) is refused before decoding: peak memory stays flat."""
    import resource

    from ovsg.core.datasets.files import read_color, read_depth
    from tests.bombs import png_bomb

    bomb = png_bomb(tmp_path / "frame.png", 13000, 13000, depth16=depth16)
    assert bomb.stat().st_size < 2 * 2**20
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with pytest.raises(InvalidInput, match=r"frame.png is 13000x13000: more than 40 M pixels"):
        if depth16:
            read_depth(bomb, "frame.png", 1000.0)
        else:
            read_color(bomb, "frame.png")
    grown_mb = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) / 1024
    assert grown_mb < 50, f"peak RSS grew by {grown_mb:.0f} MB"
