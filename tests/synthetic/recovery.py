"""How whole the map's objects are: per ground-truth object, the best segment and the pieces.

For every ground-truth object that is not floor, wall or ceiling (and has at least ``min_points``
points): the best IoU over points of any one segment with it (recovered at >= 0.5), its pieces
(segments holding >= 5% of its points), the share of its points in no segment, and whether a quarter
or more of it went into segments that are mostly floor/wall/ceiling. Used by bench/recovery.py and
the tests, so both measure the same thing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ovsg.core.datasets.base import Frame
from ovsg.core.fusion import FusedCloud, fuse_frames

from .relations_room import STRUCTURE
from .scene import SyntheticScene

RECOVERED_IOU = 0.5
PIECE_SHARE = 0.05
MERGED_SHARE = 0.25


@dataclass
class ObjectRecovery:
    name: str
    n_points: int
    best_iou: float
    pieces: int
    unassigned: float  # share of its points in no segment
    in_structure: float  # share of its points in segments that are mostly floor/wall/ceiling


@dataclass
class Recovery:
    objects: list[ObjectRecovery]

    @property
    def recovered(self) -> float:
        """Share of the objects whose best segment has IoU >= 0.5."""
        return float(np.mean([o.best_iou >= RECOVERED_IOU for o in self.objects]))

    @property
    def pieces(self) -> float:
        return float(np.mean([o.pieces for o in self.objects]))

    @property
    def unassigned(self) -> float:
        """Share of all object points that are in no segment."""
        total = sum(o.n_points for o in self.objects)
        return sum(o.unassigned * o.n_points for o in self.objects) / total

    @property
    def merged_into_structure(self) -> int:
        return sum(o.in_structure >= MERGED_SHARE for o in self.objects)

    def summary(self) -> str:
        return (
            f"recovered {self.recovered:.0%} of {len(self.objects)}, pieces {self.pieces:.2f}, "
            f"unassigned {self.unassigned:.1%}, merged into floor/walls {self.merged_into_structure}"
        )


def structure_ids(scene: SyntheticScene) -> set[int]:
    return {o.id for o in scene.objects if o.name in STRUCTURE}


def recovery(
    truth: np.ndarray, labels: np.ndarray, names: dict[int, str], structure: set[int], min_points: int = 30
) -> Recovery:
    """truth: (N,) object id per point (0 = none); labels: (N,) segment per point, -1 = unassigned."""
    n_segments = int(labels.max()) + 1 if (labels >= 0).any() else 0
    assigned = labels >= 0
    segment_sizes = np.bincount(labels[assigned], minlength=n_segments)
    # Segments that are mostly floor/wall/ceiling.
    structure_points = np.bincount(
        labels[assigned], weights=np.isin(truth[assigned], list(structure)), minlength=n_segments
    )
    structure_segment = structure_points > 0.5 * np.maximum(segment_sizes, 1)
    rows = []
    for object_id, name in names.items():
        mine = truth == object_id
        n = int(mine.sum())
        if object_id in structure or n < min_points:
            continue
        own = labels[mine]
        overlap = np.bincount(own[own >= 0], minlength=n_segments)
        iou = overlap / (n + segment_sizes - overlap).clip(min=1)
        rows.append(
            ObjectRecovery(
                name=name,
                n_points=n,
                best_iou=float(iou.max()) if n_segments else 0.0,
                pieces=int((overlap >= PIECE_SHARE * n).sum()),
                unassigned=float((own < 0).mean()),
                in_structure=float(overlap[structure_segment].sum() / n),
            )
        )
    return Recovery(rows)


def fuse_scene(scene: SyntheticScene, voxel_size: float, depth_trunc: float = 4.0) -> FusedCloud:
    """The scene's frames fused by the pipeline's own fusion (what an upload of it would map)."""

    def frames():
        for i, pose in enumerate(scene.poses):
            color, depth, _ = scene.render(i)
            yield Frame(i, color, depth, pose, scene.K, scene.K)

    return fuse_frames(frames(), voxel_size=voxel_size, depth_trunc=depth_trunc, n_frames=len(scene.poses))


def point_truth(scene: SyntheticScene, points: np.ndarray, tol: float = 0.04) -> np.ndarray:
    """Object id of the surface nearest each point, 0 beyond tol (noise and pose error included)."""
    return scene.instance_at(points.astype(np.float64), tol=tol)
