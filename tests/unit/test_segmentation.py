"""Normals, curvature and PCL-style region growing (services/ovsg/core/segmentation.py)."""

from __future__ import annotations

import argparse
from collections import deque

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial import cKDTree

from ovsg.cli import segment as segment_cli
from ovsg.common.errors import InvalidInput
from ovsg.core.segmentation import segment_points

RNG = np.random.default_rng(7)


def grid_plane(n: int, spacing: float = 0.01, noise: float = 0.0) -> np.ndarray:
    """n x n points on z = 0 with spacing, jittered in-plane (no exact distance ties) and by noise in z."""
    u, v = np.meshgrid(np.arange(n) * spacing, np.arange(n) * spacing)
    pts = np.stack([u.ravel(), v.ravel(), np.zeros(n * n)], 1)
    pts[:, :2] += RNG.uniform(-0.2, 0.2, (n * n, 2)) * spacing
    pts[:, 2] += noise * RNG.standard_normal(n * n)
    return pts.astype(np.float32)


def fibonacci_sphere(n: int, radius: float) -> np.ndarray:
    i = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * i / n)
    azimuth = np.pi * (1 + 5**0.5) * i
    return (
        radius
        * np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)
    ).astype(np.float32)


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal up to renumbering, -1 (unassigned) matching -1."""
    if not np.array_equal(a < 0, b < 0):
        return False
    pairs = np.unique(np.stack([a[a >= 0], b[b >= 0]], 1), axis=0)
    return len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))


# --- a plain-Python transcription of PCL's NormalEstimation + RegionGrowing (smooth mode) ----------


def reference_normals(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """k-NN by cKDTree, normal = smallest eigenvector of the 1/k covariance, l0 / trace."""
    _, nbr = cKDTree(points).query(points, k)
    normals, curvature = np.zeros((len(points), 3)), np.zeros(len(points))
    for i, rows in enumerate(nbr):
        cov = np.cov(points[rows].astype(np.float64).T, bias=True)
        values, vectors = np.linalg.eigh(cov)
        normals[i], curvature[i] = vectors[:, 0], abs(values[0]) / np.trace(cov)
    return nbr, normals, curvature


def reference_region_growing(
    nbr: np.ndarray,
    normals: np.ndarray,
    curvature: np.ndarray,
    smoothness: float,
    curvature_threshold: float,
    min_size: int,
) -> np.ndarray:
    """applySmoothRegionGrowingAlgorithm / growRegion / validatePoint, then the min-size filter."""
    normals = normals.astype(np.float32)
    curvature = curvature.astype(np.float32)
    cos_threshold = np.cos(np.float32(smoothness))
    labels = np.full(len(nbr), -1)
    sizes = []
    for seed in sorted(range(len(nbr)), key=lambda i: (curvature[i], i)):
        if labels[seed] != -1:
            continue
        segment = len(sizes)
        labels[seed], size, queue = segment, 1, deque([seed])
        while queue:
            current = queue.popleft()
            for neighbour in nbr[current]:
                if labels[neighbour] != -1:
                    continue
                n, m = normals[current], normals[neighbour]
                if abs(np.float32(n[0] * m[0] + n[1] * m[1] + n[2] * m[2])) < cos_threshold:
                    continue
                labels[neighbour] = segment
                size += 1
                if curvature[neighbour] <= curvature_threshold:
                    queue.append(neighbour)
        sizes.append(size)
    small = np.array(sizes) < min_size
    return np.where(small[labels], -1, labels)


def corner_and_cylinder(n_per_face: int = 500) -> np.ndarray:
    """A noisy room corner (three planes) and a half cylinder standing in it: ~2,000 points."""

    def face(axes: tuple[int, int], fixed: int) -> np.ndarray:
        pts = np.zeros((n_per_face, 3))
        pts[:, list(axes)] = RNG.uniform(0.0, 0.4, (n_per_face, 2))
        pts[:, fixed] = 0.0
        return pts

    angle = RNG.uniform(0, np.pi, n_per_face)
    height = RNG.uniform(0.0, 0.3, n_per_face)
    cylinder = np.stack([0.25 + 0.08 * np.cos(angle), 0.25 + 0.08 * np.sin(angle), height], 1)
    pts = np.concatenate([face((0, 1), 2), face((1, 2), 0), face((0, 2), 1), cylinder])
    return (pts + 0.002 * RNG.standard_normal(pts.shape)).astype(np.float32)


@pytest.mark.parametrize("curvature_threshold", [1.0, 0.05])
def test_region_growing_matches_a_plain_python_pcl(curvature_threshold: float) -> None:
    points = corner_and_cylinder()
    seg = segment_points(points, knn=30, curvature_threshold=curvature_threshold, min_size=5)
    nbr, _, _ = reference_normals(points, 30)
    # Grown from our normals over an independent k-NN: any difference is in the k-NN or the growing.
    expected = reference_region_growing(nbr, seg.normals, seg.curvature, 0.05, curvature_threshold, 5)
    assert same_partition(seg.labels, expected)
    assert seg.n_segments == len(np.unique(expected[expected >= 0])) > 3


def test_normals_and_curvature_match_a_plain_python_pcl() -> None:
    points = corner_and_cylinder()
    seg = segment_points(points, knn=30)
    _, normals, curvature = reference_normals(points, 30)
    assert np.abs((seg.normals * normals).sum(1)).min() > 0.9999
    np.testing.assert_allclose(seg.curvature, curvature, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(seg.normals, axis=1), 1.0, atol=1e-5)


def test_knn_is_exact_on_an_irregular_cloud() -> None:
    """A cluster, a plane, a line and far outliers: growing with an all-accepting angle test turns
    every k-NN edge into a union, so equal partitions at a tiny k mean equal neighbourhoods."""
    points = np.concatenate(
        [
            RNG.normal(0, 0.05, (1500, 3)),
            grid_plane(30, 0.02) + [1.0, 0.0, 0.0],
            np.c_[np.linspace(0, 1, 200), np.zeros(200), np.ones(200)],
            [[40.0, 0, 0], [40.01, 0, 0], [-30.0, 20.0, 5.0]],
        ]
    ).astype(np.float32)
    seg = segment_points(points, knn=3, smoothness_rad=np.pi, min_size=1)
    nbr, _, _ = reference_normals(points, 3)
    expected = reference_region_growing(nbr, seg.normals, seg.curvature, np.pi, 1.0, 1)
    assert same_partition(seg.labels, expected)


# --- behaviour on shapes with certain answers -----------------------------------------------------


def test_two_planes_at_right_angles_give_two_segments() -> None:
    floor = grid_plane(50)
    wall = grid_plane(50)[:, [2, 0, 1]] + [0.0, 0.0, 0.01]  # x = 0, rising from the floor's edge
    seg = segment_points(np.concatenate([floor, wall]), min_size=300)
    assert seg.n_segments == 2
    for part in (seg.labels[:2500], seg.labels[2500:]):  # each plane: mostly one segment, its own
        kept = part[part >= 0]
        assert np.bincount(kept).max() > 0.75 * len(part)
    assert set(np.unique(seg.labels[:2500])) & set(np.unique(seg.labels[2500:])) <= {-1}


def test_a_noisy_plane_stays_one_segment() -> None:
    seg = segment_points(grid_plane(60, noise=0.001))
    assert (seg.n_segments, seg.n_unassigned) == (1, 0)


def test_a_sphere_is_one_segment_only_when_sampled_densely_enough() -> None:
    # Neighbouring normals on a sphere of radius rho differ by about distance / rho: with spacing
    # 2.5 cm on a 1 m sphere the nearest neighbours pass 0.05 rad, with 8 cm none do.
    dense = segment_points(fibonacci_sphere(20000, 1.0))
    assert (dense.n_segments, dense.n_unassigned) == (1, 0)
    sparse = segment_points(fibonacci_sphere(2000, 1.0), min_size=2)
    assert (sparse.n_segments, sparse.n_unassigned) == (0, 2000)


def test_min_size_drops_small_segments_and_reports_their_points() -> None:
    big = grid_plane(40)
    small = grid_plane(6) + [5.0, 5.0, 0.0]
    seg = segment_points(np.concatenate([big, small]), knn=20, min_size=50)
    assert (seg.n_segments, seg.n_unassigned) == (1, 36)
    assert (seg.labels[:1600] == 0).all() and (seg.labels[1600:] == -1).all()
    assert segment_points(np.concatenate([big, small]), knn=20, min_size=10).n_segments == 2


def test_labels_are_numbered_by_decreasing_size() -> None:
    seg = segment_points(corner_and_cylinder(), knn=30, min_size=1)
    sizes = np.bincount(seg.labels[seg.labels >= 0])
    assert len(sizes) == seg.n_segments and (np.diff(sizes) <= 0).all()


def test_curvature_is_zero_on_a_plane_and_a_third_in_an_isotropic_blob() -> None:
    assert segment_points(grid_plane(40)).curvature.max() < 1e-6
    blob = segment_points(RNG.standard_normal((5000, 3)).astype(np.float32)).curvature
    assert blob.max() <= 1 / 3 + 1e-6
    assert 0.25 < np.median(blob) < 1 / 3


def test_normals_agree_with_open3d_on_a_smooth_surface() -> None:
    pts = grid_plane(70)
    pts[:, 2] = 0.05 * np.sin(3 * pts[:, 0]) * np.cos(2 * pts[:, 1])
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts.astype(np.float64)))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(100))
    ours = segment_points(pts).normals
    assert np.abs((ours * np.asarray(cloud.normals)).sum(1)).min() > 0.99


def test_results_are_identical_between_runs_and_thread_counts() -> None:
    points = corner_and_cylinder()
    first = segment_points(points, knn=30, threads=1)
    second = segment_points(points, knn=30, threads=2)
    assert np.array_equal(first.labels, second.labels)
    assert np.array_equal(first.normals, second.normals)
    assert np.array_equal(first.curvature, second.curvature)


def test_bad_input_is_refused() -> None:
    with pytest.raises(InvalidInput):
        segment_points(np.zeros((10, 2), np.float32))
    with pytest.raises(InvalidInput):
        segment_points(np.full((10, 3), np.nan, np.float32))
    with pytest.raises(InvalidInput):
        segment_points(np.zeros((10, 3), np.float32), knn=2)


def test_segment_command_writes_labels_and_prints_counts(tmp_path, capsys) -> None:
    cloud_path, out = tmp_path / "plane.ply", tmp_path / "labels.npy"
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(grid_plane(30).astype(np.float64)))
    o3d.io.write_point_cloud(str(cloud_path), cloud)
    parser = argparse.ArgumentParser()
    segment_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["segment", str(cloud_path), "--out", str(out), "--knn", "20", "--min-size", "10"]
    )
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert "points=900 segments=1 " in printed and "seconds=" in printed
    labels = np.load(out)
    assert labels.shape == (900,) and (labels == 0).all()
