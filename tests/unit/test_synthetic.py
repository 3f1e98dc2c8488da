"""The synthetic RGB-D scene generator: geometry, camera conventions, colours, writers, ground truth."""

from __future__ import annotations

import dataclasses
import json
import tarfile
import time
import zipfile
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
from PIL import Image
from scipy.ndimage import binary_erosion
from scipy.spatial import cKDTree

from tests.synthetic import (
    PROBE_COLORS,
    REPLICA_DEPTH_SCALE,
    SyntheticScene,
    look_at,
    make_archive,
    make_room_scene,
    write_7scenes,
    write_instances,
    write_replica,
    write_replica_habitat,
)

N_FRAMES = 24
HUES = list(PROBE_COLORS)  # bin order of the probe model: red yellow green cyan blue magenta
NONE_BIN = len(HUES)


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return make_room_scene()


@pytest.fixture(scope="module")
def frames(scene):
    return [scene.render(i) for i in range(len(scene.poses))]


@pytest.fixture(scope="module")
def written(scene, tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synthetic")
    write_replica(scene, root / "replica")
    write_7scenes(scene, root / "7scenes")
    write_7scenes(scene, root / "7scenes_jpg", color_ext="jpg")
    write_instances(scene, root / "gt")
    write_replica_habitat(scene, root / "replica_gt")
    return root


def probe_bins(rgb: np.ndarray) -> np.ndarray:
    """The probe model's per-pixel rule (ARCHITECTURE.md): saturated pixels -> nearest hue, else none."""
    hsv = np.asarray(Image.fromarray(rgb).convert("HSV")).reshape(-1, 3).astype(float)
    hue_deg = hsv[:, 0] * 360.0 / 255.0
    saturated = (hsv[:, 1] / 255.0 >= 0.35) & (rgb.reshape(-1, 3).max(1) >= 40)
    return np.where(saturated, np.rint(hue_deg / 60.0).astype(int) % 6, NONE_BIN)


def expected_bin(obj) -> int:
    return HUES.index(obj.color_name) if obj.color_name else NONE_BIN


def backproject(depth_m: np.ndarray, K: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, tuple]:
    v, u = np.nonzero(depth_m > 0)
    z = depth_m[v, u]
    camera = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    return camera @ pose[:3, :3].T + pose[:3, 3], (v, u)


def test_default_scene_generates_and_renders(scene):
    start = time.perf_counter()
    fresh = make_room_scene()
    rendered = [fresh.render(i) for i in range(len(fresh.poses))]
    print(f"\nmake_room_scene + render {len(rendered)} frames: {time.perf_counter() - start:.2f} s")
    assert len(rendered) == N_FRAMES
    color, depth, instance = rendered[0]
    assert color.shape == (120, 160, 3) and color.dtype == np.uint8
    assert depth.shape == (120, 160) and depth.dtype == np.float32
    assert instance.shape == (120, 160) and instance.dtype == np.uint16
    for _, depth, instance in rendered:  # a closed room: every ray hits something
        assert (depth > 0).all() and (instance > 0).all()
    assert np.isclose(fresh.K[0, 2], 80) and np.isclose(np.degrees(2 * np.arctan(80 / fresh.K[0, 0])), 70)


def test_depth_is_distance_along_the_optical_axis(scene):
    # Camera 2.5 m in front of the east wall (x = 3), looking straight at it: every wall pixel, not only
    # the central one, has depth 2.5 (a ray-length depth would grow towards the image corners).
    pose = look_at(np.array([0.5, 0.3, 1.2]), np.array([3.0, 0.3, 1.2]))
    color, depth, instance = dataclasses.replace(scene, poses=[pose]).render(0)
    east = next(o.id for o in scene.objects if o.name == "wall_east")
    cy, cx = int(scene.K[1, 2]), int(scene.K[0, 2])
    assert instance[cy, cx] == east
    assert depth[cy, cx] == pytest.approx(2.5, abs=1e-5)
    wall = instance == east
    assert wall[0].all() and wall.sum() > 0.3 * wall.size  # the top row reaches the image corners
    np.testing.assert_allclose(depth[wall], 2.5, atol=1e-4)


def test_look_at_is_a_right_handed_opencv_camera():
    pose = look_at(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0.0, 1.5]))  # facing +x, world +y on the left
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    camera = np.linalg.inv(pose) @ np.array([1.0, 0.5, 1.0, 1.0])  # ahead, to the left, below eye level
    assert camera[0] < 0 and camera[1] > 0 and camera[2] == pytest.approx(1.0)


def test_object_pixels_classify_to_their_hue(scene, frames, written):
    # Rendered: every pixel. JPEG: chroma bleeds across object outlines, so pixels >= 2 px inside a mask.
    jpegs = [np.asarray(Image.open(written / f"replica/results/frame{i:06d}.jpg")) for i in range(N_FRAMES)]
    for source, colors, erosion in (("rendered", [f[0] for f in frames], 0), ("jpeg", jpegs, 2)):
        bins = np.concatenate([probe_bins(c) for c in colors])
        for obj in scene.objects:
            masks = [f[2] == obj.id for f in frames]
            if erosion:
                masks = [binary_erosion(m, iterations=erosion) for m in masks]
            mask = np.concatenate([m.ravel() for m in masks])
            if mask.any():  # the ceiling is out of view
                share = np.mean(bins[mask] == expected_bin(obj))
                assert share >= 0.995, f"{source} {obj.name}: {share:.4f} in the {expected_bin(obj)} bin"


def test_every_coloured_object_is_seen_in_several_views(scene, frames):
    coloured = [o for o in scene.objects if o.color_name]
    assert sorted(o.color_name for o in coloured) == sorted(PROBE_COLORS)
    for obj in coloured:
        views = sum(int((instance == obj.id).sum() >= 100) for _, _, instance in frames)
        assert views >= 3, obj.name


@pytest.mark.parametrize("seed", range(4))
def test_objects_stand_apart_on_the_floor(seed):
    scene = make_room_scene(n_frames=1, seed=seed)
    coloured = [np.asarray(o.mesh.vertices) for o in scene.objects if o.color_name]
    for i, a in enumerate(coloured):
        assert a[:, 2].min() == pytest.approx(0.0, abs=1e-9) and 0.3 <= a[:, 2].max() <= 0.8
        for b in coloured[i + 1 :]:
            gap = cKDTree(a[:, :2]).query(b[:, :2])[0].min()
            assert gap >= 0.3


def test_instance_at_names_surfaces_and_rejects_free_space(scene):
    red = scene.object_by_color("red")
    top = np.asarray(red.mesh.vertices)[:, 2].max()
    centre = np.asarray(red.mesh.vertices)[:, :2].mean(0)
    points = np.array([[*centre, top + 0.01], [*centre, top + 0.2], [0.0, 0.0, 0.0], [0.0, 0.0, 1.6]])
    np.testing.assert_array_equal(scene.instance_at(points), [red.id, 0, 1, 0])
    with pytest.raises(KeyError, match="no object coloured 'grey'"):
        scene.object_by_color("grey")


def _read_7scenes(root: Path, i: int):
    depth = np.asarray(Image.open(root / f"frame-{i:06d}.depth.png"))
    assert depth.dtype == np.uint16
    return (
        depth / 1000.0,
        np.loadtxt(root / "camera-intrinsics.txt"),
        np.loadtxt(root / f"frame-{i:06d}.pose.txt"),
    )


def _read_replica(root: Path, i: int):
    depth = np.asarray(Image.open(root / f"results/depth{i:06d}.png"))
    assert depth.dtype == np.uint16
    cam = json.loads((root / "cam_params.json").read_text())["camera"]
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    return depth / cam["scale"], K, np.loadtxt(root / "traj.txt")[i].reshape(4, 4)


@pytest.mark.parametrize("layout, read", [("7scenes", _read_7scenes), ("replica", _read_replica)])
def test_backprojected_depth_lands_on_the_rendered_surface(scene, written, layout, read):
    # Catches pose/intrinsics convention bugs: files -> points -> nearest surface == rendered instance.
    for i in range(N_FRAMES):
        depth, K, pose = read(written / layout, i)
        instance = np.asarray(Image.open(written / f"gt/instance{i:06d}.png"))
        points, pixels = backproject(depth, K, pose)
        assert len(points) == depth.size
        agree = np.mean(scene.instance_at(points) == instance[pixels])
        assert agree >= 0.99, f"frame {i}: {agree:.4f}"


def test_writers_produce_exactly_the_documented_files(scene, frames, written):
    def files(folder: str) -> set[str]:
        return {
            p.relative_to(written / folder).as_posix() for p in (written / folder).rglob("*") if p.is_file()
        }

    n = range(N_FRAMES)
    assert files("replica") == (
        {f"results/frame{i:06d}.jpg" for i in n}
        | {f"results/depth{i:06d}.png" for i in n}
        | {"traj.txt", "cam_params.json"}
    )
    for folder, ext in (("7scenes", "png"), ("7scenes_jpg", "jpg")):
        assert files(folder) == (
            {f"frame-{i:06d}.color.{ext}" for i in n}
            | {f"frame-{i:06d}.depth.png" for i in n}
            | {f"frame-{i:06d}.pose.txt" for i in n}
            | {"camera-intrinsics.txt"}
        )
    assert files("gt") == {f"instance{i:06d}.png" for i in n} | {"instances.json"}
    assert files("replica_gt") == {"habitat/mesh_semantic.ply", "habitat/info_semantic.json"}

    color, depth, instance = frames[3]
    np.testing.assert_array_equal(np.asarray(Image.open(written / "7scenes/frame-000003.color.png")), color)
    np.testing.assert_array_equal(np.asarray(Image.open(written / "gt/instance000003.png")), instance)
    mm = np.asarray(Image.open(written / "7scenes/frame-000003.depth.png"))
    np.testing.assert_allclose(mm / 1000.0, depth, atol=0.5e-3 + 1e-6)
    replica_depth = np.asarray(Image.open(written / "replica/results/depth000003.png")) / REPLICA_DEPTH_SCALE
    np.testing.assert_allclose(replica_depth, depth, atol=0.5 / REPLICA_DEPTH_SCALE + 1e-6)
    traj = np.loadtxt(written / "replica/traj.txt")
    assert traj.shape == (N_FRAMES, 16)
    np.testing.assert_allclose(traj[3].reshape(4, 4), scene.poses[3], atol=1e-8)
    cam = json.loads((written / "replica/cam_params.json").read_text())["camera"]
    assert cam == pytest.approx(
        {
            "w": 160,
            "h": 120,
            "fx": scene.K[0, 0],
            "fy": scene.K[1, 1],
            "cx": 80.0,
            "cy": 60.0,
            "scale": 6553.5,
        }
    )
    table = json.loads((written / "gt/instances.json").read_text())["objects"]
    assert {(o["id"], o["class_name"], o["color_name"]) for o in table} == {
        (o.id, o.class_name, o.color_name) for o in scene.objects
    }


def test_habitat_mesh_is_the_rendered_geometry(scene, written):
    habitat = written / "replica_gt/habitat"
    mesh = o3d.io.read_triangle_mesh(str(habitat / "mesh_semantic.ply"))  # an independent PLY reader
    vertices, triangles = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    assert len(vertices) == sum(len(o.mesh.vertices) for o in scene.objects)

    raw = (habitat / "mesh_semantic.ply").read_bytes()
    body = raw[raw.index(b"end_header\n") + len(b"end_header\n") :]
    face_records = np.frombuffer(body[len(vertices) * 15 :], np.uint8).reshape(len(triangles), 17)
    assert (face_records[:, 0] == 3).all()
    np.testing.assert_array_equal(face_records[:, 1:13].copy().view("<i4"), triangles)
    object_id = face_records[:, 13:17].copy().view("<i4").ravel()

    info = json.loads((habitat / "info_semantic.json").read_text())
    classes = {c["id"]: c["name"] for c in info["classes"]}
    assert {(o["id"], classes[o["class_id"]], o["class_name"]) for o in info["objects"]} == {
        (o.id, o.class_name, o.class_name) for o in scene.objects
    }
    assert set(np.unique(object_id)) == {o.id for o in scene.objects}

    centroids = vertices[triangles].mean(1)
    assert np.mean(scene.instance_at(centroids, tol=1e-4) == object_id) >= 0.999
    edges = np.linalg.norm(vertices[triangles] - vertices[np.roll(triangles, 1, axis=1)], axis=2)
    assert edges.max() <= 0.06 and np.median(edges) <= 0.05  # dense enough to be a GT point set


@pytest.mark.parametrize("kind", ["zip", "tar", "tar.gz"])
@pytest.mark.parametrize("top_dir", [True, False])
def test_make_archive_round_trips(written, tmp_path, kind, top_dir):
    src = written / "7scenes"
    archive = make_archive(src, tmp_path / f"scene.{kind}", kind=kind, top_dir=top_dir)
    prefix = "7scenes/" if top_dir else ""
    pose_name = prefix + "frame-000005.pose.txt"
    if kind == "zip":
        with zipfile.ZipFile(archive) as z:
            names, pose_bytes = z.namelist(), z.read(pose_name)
    else:
        with tarfile.open(archive, "r:gz" if kind == "tar.gz" else "r:") as t:
            names, pose_bytes = t.getnames(), t.extractfile(pose_name).read()
    assert sorted(names) == sorted(prefix + p.name for p in src.iterdir())
    assert pose_bytes == (src / "frame-000005.pose.txt").read_bytes()


def test_make_archive_rejects_unknown_kind(written, tmp_path):
    with pytest.raises(ValueError, match="unknown archive kind"):
        make_archive(written / "gt", tmp_path / "x.rar", kind="rar")
