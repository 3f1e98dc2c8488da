"""Live scenes: frames mapped as they arrive, the map published while it grows, finished like an
upload (docs/live.md).

One ``LiveSession`` per live scene, run by the ``LiveWorker`` that holds the scene's job. It reads
the scene's frame log (``ovsg.common.frames``) in order and, per frame:

- decides from its pose whether it is fused (the upload's stride and keyframe choice),
- writes it to a scratch folder in the Replica layout (so the folder *is* an upload of the frames),
- if fused, decodes it and folds it into the running voxel grid (``VoxelAccumulator``: constant
  cost per frame); the other frames are never decoded.

Beside it an updater thread publishes the map every ``update_s`` while frames come: on a snapshot
of the grid it segments again only the chunks that grew since their last segmentation (with a ring
around them), keeps object ids stable by matching the new segments to the last map's by the
voxels they share, associates views in the frames that arrived since (at most ``views_frames`` of
them: bounded work per update), encodes their crops and feeds them to an incremental min-entropy
selection (``core.strategies``), and writes objects, features, point cloud and thumbnails with
status ``live``. The end marker (``finish``, or the idle timeout) stops the updater; the exact
upload pipeline then runs on the folder with the grid already fused, so the scene ends as an
upload of the same frames would.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import os
import threading
import time
import uuid
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

import numpy as np

from ..common import artifacts
from ..common.errors import InvalidInput, OvsgError
from ..common.frames import FrameLog, LiveFrame, LiveSetup
from ..common.interfaces import EncoderAPI, ViewRef
from ..common.jobs import Delivery, JobQueue
from ..common.prompts import default_entropy_prompts, default_label_prompts, prompt_text, resolve_prompts
from ..common.schemas import BestView, ObjectNode, SceneParams, SceneStatus
from ..common.store import Store
from ..core import stages
from ..core.crops import crop_and_resize, thumbnail_jpeg
from ..core.datasets import ReplicaDataset
from ..core.datasets.base import Frame, pinhole
from ..core.datasets.files import read_color, read_depth
from ..core.entropy import cosine, l2_normalise, view_stats
from ..core.fusion import ReducedFrame, VoxelAccumulator, backproject
from ..core.strategies import SceneAccumulator, ViewBatch
from ..core.views import associate_views
from .pipeline import Progress, SceneCancelled, ScenePipeline
from .scratch import ScratchSpace

log = logging.getLogger(__name__)

IdleAction = Literal["finish", "fail"]
STATS_EVERY_S = 0.25  # the reader refreshes the record's counts at most this often
READ_FRAMES = 8  # frames the reader takes from the log at a time (decoded together on the pool)
BEHIND_READS = 4  # more frames than this many reads waiting: map updates give way to the reader
# A map update re-segments only the chunks (cubes of this size) that grew since they were last
# segmented, with a ring of one chunk around them for context: its cost follows what the map gained
# meanwhile, not the length of the sequence. An object reaching further out keeps its id there: the
# part segmented anew is matched to it by the voxels they share (merge_region). 0.25 m: on the
# redkitchen frames 0.5 m chunks re-segmented 85-100 % of the map at every update, 0.25 m 40-85 %.
CHUNK_M = 0.25
# A chunk is re-segmented once it gained this many voxels since its last segmentation (a handful
# of new voxels at the fringes, depth noise, would otherwise make every chunk in view dirty).
NEW_VOXELS_PER_CHUNK = 25
_CHUNK_BITS = 21  # per axis in a packed chunk key
_CHUNK_OFFSET = 1 << (_CHUNK_BITS - 1)


@dataclass
class LiveConfig:
    update_s: float = 0.5  # at most one map update starts per this long
    idle_s: float = 300.0  # no frame for this long: the scene is finished (or failed)
    idle_action: IdleAction = "finish"
    views_frames: int = 4  # newest frames whose views an update encodes (bounded work per update)
    encode_batch: int = 32
    prompt_template: str = "{}"


@dataclass
class _MapState:
    """What the last published map was: its voxels' stable ids and the next free id."""

    keys: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    next_id: int = 0
    thumbnails: dict[int, ViewRef] = field(default_factory=dict)  # view each stored thumbnail shows


def chunk_keys(xyz: np.ndarray, size: float = CHUNK_M) -> np.ndarray:
    """The packed key of the chunk (a cube of ``size`` metres) each point lies in."""
    ijk = np.floor(np.asarray(xyz, dtype=np.float64) / size).astype(np.int64) + _CHUNK_OFFSET
    return (ijk[:, 0] << (2 * _CHUNK_BITS)) | (ijk[:, 1] << _CHUNK_BITS) | ijk[:, 2]


def with_neighbours(chunks: np.ndarray) -> np.ndarray:
    """The chunks and the 26 around each, sorted and unique (packed keys add per axis: no axis
    comes near its 21-bit limit at any real scene size)."""
    steps = np.array([-1, 0, 1], dtype=np.int64)
    offsets = (
        (steps[:, None, None] << (2 * _CHUNK_BITS))
        + (steps[None, :, None] << _CHUNK_BITS)
        + steps[None, None, :]
    ).ravel()
    return np.unique((np.asarray(chunks, dtype=np.int64)[:, None] + offsets[None, :]).ravel())


def previous_ids(state: _MapState, keys: np.ndarray, known: bool = False) -> np.ndarray:
    """Per voxel key of the new map, its stable id in the last map (-1: new or unassigned); with
    ``known``, whether the last map had the voxel at all."""
    if not len(state.keys):
        return np.zeros(len(keys), dtype=bool) if known else np.full(len(keys), -1, dtype=np.int64)
    at = np.clip(np.searchsorted(state.keys, keys), 0, len(state.keys) - 1)
    found = state.keys[at] == keys
    return found if known else np.where(found, state.ids[at], -1)


def merge_region(
    state: _MapState,
    keys: np.ndarray,
    core: np.ndarray,
    region: np.ndarray,
    region_labels: np.ndarray,
    min_points: int,
) -> tuple[np.ndarray, int, np.ndarray]:
    """Per point of the new map its stable id (-1: none), the next free id and which points are
    settled (all but new voxels of the ring that no segment reaching the core took), when only
    ``region`` (a mask: the grown chunks, ``core``, and the ring around them) was segmented anew
    into ``region_labels`` (per region point, -1: none).

    Points outside the core keep the ids they had. A new segment that reaches into the core gets
    its id by ``stable_ids`` over all its points, the ring's included (they still carry the ids of
    the objects the core's parts belong to), and gives it to its core points and to new voxels;
    segments wholly in the ring are context only. An object left with fewer than ``min_points``
    (its core part went to another object) is dropped."""
    previous = previous_ids(state, keys)
    labels = np.full(len(keys), -1, dtype=np.int64)
    labels[region] = region_labels
    in_core = np.unique(labels[core & (labels >= 0)])
    reaching = np.full(int(labels.max(initial=-1)) + 1, -1, dtype=np.int64)
    reaching[in_core] = np.arange(len(in_core))  # the segments reaching into the core, renumbered
    labels = np.where(labels >= 0, reaching[np.maximum(labels, 0)], -1)
    ids, next_id = stable_ids(state, keys, labels, len(in_core))
    out = np.where(core, -1, previous)
    take = (labels >= 0) & (core | (previous < 0))
    out[take] = ids[labels[take]]
    assigned = out >= 0
    _, inverse, counts = np.unique(out[assigned], return_inverse=True, return_counts=True)
    out[np.flatnonzero(assigned)[counts[inverse] < min_points]] = -1
    settled = core | take | previous_ids(state, keys, known=True)
    return out, next_id, settled


def stable_ids(
    state: _MapState, keys: np.ndarray, labels: np.ndarray, n_segments: int
) -> tuple[np.ndarray, int]:
    """Per segment of the new map, its stable id; and the next free id.

    A new segment keeps the id of the previous object it shares the most voxels with when that
    object also shares the most with it (mutual best match); any other segment (an object seen
    for the first time, or the smaller part of a split) gets a fresh id. ``keys`` are the voxel
    keys of the new points (sorted, as the accumulator keeps them), ``labels`` their segments."""
    out = np.full(n_segments, -1, dtype=np.int64)
    next_id = state.next_id
    if len(state.keys) and n_segments:
        previous = previous_ids(state, keys)
        both = (labels >= 0) & (previous >= 0)
        if both.any():
            # (segment, previous id) pairs packed in one int64 (both < 2^31): a 1-D unique is
            # several times faster than np.unique(axis=0).
            packed, counts = np.unique(
                (labels[both].astype(np.int64) << 32) | previous[both], return_counts=True
            )
            pairs = np.stack([packed >> 32, packed & 0xFFFFFFFF], axis=1)
            # Best previous id per new segment and best new segment per previous id (ties: lower id).
            order = np.lexsort((pairs[:, 1], -counts, pairs[:, 0]))
            seg_sorted = pairs[order, 0]
            first = order[np.r_[True, seg_sorted[1:] != seg_sorted[:-1]]]
            best_prev = {int(pairs[i, 0]): int(pairs[i, 1]) for i in first}
            order = np.lexsort((pairs[:, 0], -counts, pairs[:, 1]))
            prev_sorted = pairs[order, 1]
            first = order[np.r_[True, prev_sorted[1:] != prev_sorted[:-1]]]
            best_new = {int(pairs[i, 1]): int(pairs[i, 0]) for i in first}
            for seg, prev in best_prev.items():
                if best_new.get(prev) == seg:
                    out[seg] = prev
    fresh = np.flatnonzero(out < 0)
    out[fresh] = next_id + np.arange(len(fresh))
    return out, next_id + len(fresh)


class _Selection:
    """Per stable object id, the min-entropy view so far (the selection service's accumulator,
    in-process: a live map needs a snapshot of it at every update, which finalize does not give)."""

    def __init__(self, encoder: EncoderAPI, params: SceneParams, store: Store, template: str):
        info = encoder.info()
        lookup = store.get_prompt_list
        self.labels = resolve_prompts(params.label_prompts or default_label_prompts(info.name), lookup)
        entropy = resolve_prompts(params.entropy_prompts or default_entropy_prompts(info.name), lookup)
        self.entropy_embeddings = self._embed(encoder, entropy, template)
        self.label_embeddings = self._embed(encoder, self.labels, template)
        self.logit_scale = float(info.logit_scale)
        self.dim = info.dim
        self.accumulator = SceneAccumulator(params.selection)

    @staticmethod
    def _embed(encoder: EncoderAPI, labels: list[str], template: str) -> np.ndarray:
        return l2_normalise(encoder.encode_texts([prompt_text(label, template) for label in labels]))

    def add(self, views: list[ViewRef], features: np.ndarray) -> None:
        features = l2_normalise(features).astype(np.float32)
        stats = view_stats(features, self.entropy_embeddings, self.logit_scale)
        label_index = cosine(features, self.label_embeddings).argmax(axis=1)
        self.accumulator.add(ViewBatch(views, features, stats.entropy, stats.max_score, label_index))


@dataclass(frozen=True)
class _Prepared:
    pose: tuple[float, ...]
    color_path: Path
    depth_path: Path
    frame: Frame
    reduced: ReducedFrame


class LiveSession:
    def __init__(
        self,
        scene_id: str,
        setup: LiveSetup,
        params: SceneParams,
        store: Store,
        frames: FrameLog,
        encoder: EncoderAPI,
        pipeline: ScenePipeline,
        config: LiveConfig,
        folder: Path,
        cancel: threading.Event | None = None,
        worker: str = "",
    ):
        """``folder``: an empty scratch folder of this run, which the caller removes."""
        self.scene_id, self.setup, self.params = scene_id, setup, params
        self.worker = worker  # the consumer mapping the scene, shown in its stats
        self.store, self.frames, self.encoder, self.pipeline = store, frames, encoder, pipeline
        self.config = config
        self.cancel = cancel or threading.Event()
        cam = setup.camera
        self.K = pinhole(cam.fx, cam.fy, cam.cx, cam.cy)
        self.folder = folder
        (self.folder / "results").mkdir()
        # As stages.fuse builds it, so that the last finish is the upload's computation.
        self.acc = VoxelAccumulator(params.voxel_size, max(stages.PROVENANCE_BLOCK_M, params.voxel_size))
        self.poses: list[tuple[float, ...]] = []  # of every frame kept, in the folder's order
        self.frame_ids: list[int] = []  # folder positions of the fused frames (keyframes of the stride)
        self._keyframes = stages.KeyframeGate(params.keyframe_translation, params.keyframe_rotation)
        self.rejected = 0
        self.last_error: str | None = None
        self._fresh: list[tuple[int, Frame]] = []  # (fused position, frame) since the last update
        self._lock = threading.Lock()  # accumulator, frame lists, _fresh
        self._map = _MapState()
        self._selection: _Selection | None = None
        self._mapped = 0  # fused frames the published map covers
        self._covered = 0  # frames received (keyframes or not) the published map covers
        self._n_objects = self._n_points = 0
        self._updates = 0
        self._update_seconds = 0.0
        self._stop_updates = threading.Event()
        self._stats_written: dict | None = None
        self._stats_lock = threading.Lock()
        self._stats_at = 0.0
        # Frames read together are decoded and reduced in parallel (numpy and PIL release the GIL).
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix=f"live-{scene_id}-frames")

    # -- the session --------------------------------------------------------------------------------
    def run(self) -> dict:
        """Map until the end marker, then build the scene; returns its stats. Raises SceneCancelled
        when ``cancel`` is set (the worker stops: another takes the scene over from the log)."""
        updater = threading.Thread(target=self._update_loop, name=f"live-{self.scene_id}", daemon=True)
        updater.start()
        try:
            after: str | None = None
            last_frame = time.monotonic()
            while True:
                if self.cancel.is_set():
                    raise SceneCancelled(f"live scene {self.scene_id} handed back: the worker is stopping")
                entries = self.frames.read(self.scene_id, after, count=READ_FRAMES, block_ms=200)
                if not entries:
                    if self.store.get_scene(self.scene_id) is None:
                        raise _Deleted()
                    # The last frames' counts now, not when the map update in flight ends.
                    self._write_stats()
                    if time.monotonic() - last_frame > self.config.idle_s:
                        self._on_idle()
                    continue
                last_frame = time.monotonic()
                self._take([e.frame for e in entries if e.frame is not None])
                if time.monotonic() - self._stats_at >= STATS_EVERY_S:
                    self._write_stats()
                after = entries[-1].id
                if entries[-1].frame is None:  # the end marker is the log's last entry
                    self._stop_updater(updater)
                    return self._finish()
        finally:
            self._stop_updater(updater)
            self._pool.shutdown()

    def _stop_updater(self, updater: threading.Thread) -> None:
        self._stop_updates.set()
        updater.join()

    def _on_idle(self) -> None:
        idle = f"no frame for {self.config.idle_s:g} s"
        if self.config.idle_action == "finish" and self.frame_ids:
            log.info("live scene %s: %s, finishing", self.scene_id, idle)
            self.frames.finish(self.scene_id)  # the end marker: read next, like a client's finish
            return
        raise LiveFailed(f"{idle} (idle timeout)" + ("" if self.frame_ids else "; no frame was mapped"))

    # -- per frame ----------------------------------------------------------------------------------
    def _prepare(self, live: LiveFrame) -> _Prepared | str:
        """Decode, back-project and voxel-reduce one frame to fuse (threads run this for the frames
        read together); the error message for a frame the worker cannot use."""
        ext = ".jpg" if live.color[:2] == b"\xff\xd8" else ".png"
        token = uuid.uuid4().hex
        color_path = self.folder / f"incoming-{token}-color{ext}"
        depth_path = self.folder / f"incoming-{token}-depth.png"
        color_path.write_bytes(live.color)
        depth_path.write_bytes(live.depth)
        cam = self.setup.camera
        try:
            color = read_color(color_path, "color")
            depth = read_depth(depth_path, "depth", self.setup.depth_scale)
            for name, shape in (("color", color.shape[:2]), ("depth", depth.shape)):
                if shape != (cam.h, cam.w):
                    raise InvalidInput(f"{name} is {shape[1]}x{shape[0]}, not {cam.w}x{cam.h}")
        except OvsgError as e:  # the query service checked the headers; a body can still be broken
            color_path.unlink()
            depth_path.unlink()
            return e.message
        pose = np.array(live.meta.pose, dtype=np.float64).reshape(4, 4)
        frame = Frame(-1, color, depth, pose, self.K, self.K)
        world, rgb = backproject(frame, self.params.depth_trunc)
        reduced = self.acc.reduce(world, rgb, pose[:3, 3])
        return _Prepared(live.meta.pose, color_path, depth_path, frame, reduced)

    def _plan(self, frames: list[LiveFrame]) -> list[stages.KeyframeGate | None]:
        """Per frame, whether it is fused: the upload's frame choice (stages.select_frames: every
        ``stride``-th position, then the keyframe test), decided from the poses alone; for a fused
        frame, the keyframe gate once it is taken (None: not fused)."""
        gate, position, out = copy.copy(self._keyframes), len(self.poses), []
        for live in frames:
            pose = np.array(live.meta.pose, dtype=np.float64).reshape(4, 4)
            fused = position % self.params.stride == 0 and gate.keep(pose)
            out.append(gate if fused else None)
            if fused:
                gate = copy.copy(gate)
            position += 1
        return out

    def _take(self, frames: list[LiveFrame]) -> None:
        """Integrate frames read together, in order. Only the frames to fuse are decoded, on the
        pool, in parallel; the others go to the folder as sent (an upload of the folder never
        decodes them either). A fused frame whose body is broken is skipped: it takes no position,
        so the choice is made again for the frames after it."""
        while frames:
            plan = self._plan(frames)
            jobs = [
                self._pool.submit(self._prepare, f) if g else None for f, g in zip(frames, plan, strict=True)
            ]
            for k, (live, gate, job) in enumerate(zip(frames, plan, jobs, strict=True)):
                if job is None:
                    self._keep_unfused(live)
                    continue
                prepared = job.result()
                if isinstance(prepared, str):
                    self._reject(prepared)
                    for later in jobs[k + 1 :]:  # decoded on a choice that no longer holds
                        if later is not None and isinstance(done := later.result(), _Prepared):
                            done.color_path.unlink()
                            done.depth_path.unlink()
                    frames = frames[k + 1 :]
                    break
                assert gate is not None
                self._keyframes = gate
                self._fuse(prepared)
            else:
                return

    def _reject(self, message: str) -> None:
        self.rejected += 1
        self.last_error = f"frame {len(self.poses) + self.rejected - 1} of the stream: {message}"
        log.warning("live scene %s: frame skipped: %s", self.scene_id, self.last_error)

    def _keep_unfused(self, live: LiveFrame) -> None:
        """A frame off the stride or not a keyframe: into the folder at the next position only."""
        position = len(self.poses)
        ext = ".jpg" if live.color[:2] == b"\xff\xd8" else ".png"
        (self.folder / "results" / f"frame{position:06d}{ext}").write_bytes(live.color)
        (self.folder / "results" / f"depth{position:06d}.png").write_bytes(live.depth)
        self.poses.append(live.meta.pose)

    def _fuse(self, prepared: _Prepared) -> None:
        """A decoded frame into the folder at the next position and into the voxel grid."""
        position = len(self.poses)
        ext = prepared.color_path.suffix
        prepared.color_path.rename(self.folder / "results" / f"frame{position:06d}{ext}")
        prepared.depth_path.rename(self.folder / "results" / f"depth{position:06d}.png")
        frame = replace(prepared.frame, index=position)
        with self._lock:
            fused = len(self.frame_ids)
            self.acc.add_reduced(fused, prepared.reduced)
            self.frame_ids.append(position)
            self.poses.append(prepared.pose)  # after frame_ids: live_stats reads them the other way
            self._fresh.append((fused, frame))
            del self._fresh[: -self.config.views_frames]

    # -- map updates --------------------------------------------------------------------------------
    def _update_loop(self) -> None:
        try:  # the prompts' embeddings before the first frame comes, not in the first map's delay
            self._selection = _Selection(self.encoder, self.params, self.store, self.config.prompt_template)
        except OvsgError as e:  # e.g. an encoder replica down: the first update tries again
            log.warning("live scene %s: prompts not encoded yet: %s", self.scene_id, e.message)
        while not self._stop_updates.is_set():
            started = time.monotonic()
            try:
                if len(self.frame_ids) > self._mapped:
                    self._update()
                self._write_stats()
            except _UpdateAbandoned:
                return
            except OvsgError as e:  # e.g. an encoder replica down: the next update tries again
                log.warning("live scene %s: map update failed: %s", self.scene_id, e.message)
            except Exception:
                log.exception("live scene %s: map update failed", self.scene_id)
            took = time.monotonic() - started
            rest = self.config.update_s - took
            if self._reader_behind():  # the mapping must keep up; the map may lag and catch up
                rest = max(rest, took)  # so the updates take at most half the time meanwhile
            self._stop_updates.wait(max(0.0, rest))

    def _reader_behind(self) -> bool:
        """More frames wait in the log than BEHIND_READS reads take: a burst (or a reader that
        cannot keep up), not the jitter of a stream that it keeps up with."""
        waiting = self.frames.received(self.scene_id) - len(self.poses) - self.rejected
        return waiting > BEHIND_READS * READ_FRAMES

    def _update(self) -> None:
        t = time.perf_counter()
        with self._lock:
            cloud, keys = self.acc.snapshot(list(self.frame_ids))
            fresh, self._fresh = self._fresh, []
            mapped, covered = len(self.frame_ids), len(self.poses)
        if len(cloud.points) >= self.params.knn + 1:
            self._publish(t, cloud, keys, fresh, mapped, covered)

    def _segment_grown(self, cloud, keys: np.ndarray) -> tuple[np.ndarray, int, np.ndarray, np.ndarray]:
        """Stable id per point of the snapshot (-1: none), the next free id, which points the next
        update treats as known, and which were segmented anew (the core). The chunks that gained
        NEW_VOXELS_PER_CHUNK voxels since they were last segmented are segmented anew with a ring
        around them; the rest is as published."""
        point_chunks = chunk_keys(cloud.points)
        known = previous_ids(self._map, keys, known=True)
        chunks, gained = np.unique(point_chunks[~known], return_counts=True)
        grown = chunks[gained >= NEW_VOXELS_PER_CHUNK]
        core = np.isin(point_chunks, grown)
        region = core | np.isin(point_chunks, with_neighbours(grown))
        if np.count_nonzero(core) == 0 or np.count_nonzero(region) < self.params.knn + 1:
            return previous_ids(self._map, keys), self._map.next_id, known, np.zeros(len(keys), dtype=bool)
        sub = np.flatnonzero(region)
        # The region as a cloud of its own (every per-point field cut; the block table is shared).
        part = replace(
            cloud,
            points=cloud.points[sub],
            colors=cloud.colors[sub],
            view_dirs=cloud.view_dirs[sub],
            block_of_point=cloud.block_of_point[sub],
        )
        seg = stages.segment(part, self.params)
        log.debug("live scene %s: re-segmented %d of %d points", self.scene_id, len(sub), len(keys))
        ids, next_id, settled = merge_region(
            self._map, keys, core, region, seg.labels, self.params.min_segment_points
        )
        return ids, next_id, settled, core

    def _publish(self, t: float, cloud, keys, fresh, mapped: int, covered: int) -> None:
        point_ids, next_id, settled, core = self._segment_grown(cloud, keys)
        t_segmented = time.perf_counter()
        self._give_way()
        # Objects numbered densely for the geometry and views; ``ids`` maps them to stable ids.
        assigned = point_ids >= 0
        ids, dense = np.unique(point_ids[assigned], return_inverse=True)
        labels = np.full(len(point_ids), -1, dtype=np.int64)
        labels[assigned] = dense
        if self._selection is None:
            self._selection = _Selection(self.encoder, self.params, self.store, self.config.prompt_template)
        # Views only of the objects this update changed (segmented anew) or that have none yet:
        # an unchanged object keeps its best view, and the encoding follows what the map gained.
        changed = np.isin(ids, point_ids[core]) | np.array(
            [self._selection.accumulator.result(int(i)) is None for i in ids], dtype=bool
        )
        view_labels = np.where(labels >= 0, np.where(changed[np.maximum(labels, 0)], labels, -1), -1)
        views, by_view = self._encode_views(cloud, view_labels, ids, fresh)
        geometry = stages.object_geometry(cloud.points, labels, len(ids))
        nodes, features, thumbs = self._objects(geometry, ids, by_view)
        out = {
            artifacts.OBJECTS: artifacts.encode_objects(nodes),
            artifacts.FEATURES: artifacts.encode_matrix(features),
            artifacts.POINTCLOUD: artifacts.encode_ply(
                cloud.points, cloud.colors, point_ids.astype(np.int32)
            ),
            **thumbs,
        }
        # Only while live: a scene deleted or finished meanwhile keeps what it has.
        self.store.put_artifacts(self.scene_id, out, expect=SceneStatus.live)
        # New voxels not segmented yet stay out of the state: they count towards their chunk's growth.
        self._map = _MapState(keys[settled], point_ids[settled], next_id, self._map.thumbnails)
        self._mapped, self._covered = mapped, covered
        self._n_objects, self._n_points = len(nodes), len(cloud.points)
        self._updates += 1
        self._update_seconds = time.perf_counter() - t
        log.debug(
            "live scene %s: map of %d frames, %d objects, %d views in %.3f s (segmentation %.3f s)",
            self.scene_id,
            mapped,
            len(nodes),
            views,
            self._update_seconds,
            t_segmented - t,
        )

    def _give_way(self) -> None:
        """Abandon the update when the session ends: the finish waits for this thread."""
        if self._stop_updates.is_set():
            raise _UpdateAbandoned()

    def _encode_views(
        self, cloud, labels: np.ndarray, ids: np.ndarray, fresh: list[tuple[int, Frame]]
    ) -> tuple[int, dict[tuple[int, int], Frame]]:
        """Views of the current segments in the fresh frames, encoded into the selection under their
        stable ids; returns the count and the frames by (stable id, frame index) for thumbnails."""
        assert self._selection is not None
        if not fresh:
            return 0, {}
        table = associate_views(cloud, labels, fresh, stages.view_params(self.params))
        if len(table) == 0:
            return 0, {}
        size = self.encoder.info().input_size
        frame_of = dict(fresh)
        crops, views, by_view = [], [], {}
        for p in np.unique(table.frame_pos):
            rows = np.flatnonzero(table.frame_pos == p)
            frame = frame_of[int(p)]
            crops.append(crop_and_resize(frame.color, table.bbox[rows], size))
            for r in rows:
                x0, y0, x1, y1 = (float(v) for v in table.bbox[r])
                stable = int(ids[table.segment[r]])
                views.append(ViewRef(stable, frame.index, (x0, y0, x1, y1), int(table.visible[r])))
                by_view[(stable, frame.index)] = frame
        all_crops = np.concatenate(crops)
        for start in range(0, len(views), self.config.encode_batch):
            self._give_way()
            stop = start + self.config.encode_batch
            self._selection.add(views[start:stop], self.encoder.encode_images(all_crops[start:stop]))
        return len(views), by_view

    def _objects(
        self, geometry, ids: np.ndarray, by_view: dict[tuple[int, int], Frame]
    ) -> tuple[list[ObjectNode], np.ndarray, dict[str, bytes]]:
        assert self._selection is not None
        sel = self._selection
        features = np.zeros((len(geometry), sel.dim), dtype=np.float64)
        chosen = [sel.accumulator.result(int(ids[g.object_id])) for g in geometry]
        for row, c in enumerate(chosen):
            if c is not None:
                features[row] = c.feature
        features = l2_normalise(features)
        scores = cosine(features, sel.label_embeddings)
        nodes, thumbs = [], {}
        for g, c, row in zip(geometry, chosen, scores, strict=True):
            stable = int(ids[g.object_id])
            label, score, view = "", 0.0, None
            if c is not None:
                index = int(row.argmax()) if c.label_index is None else c.label_index
                label, score, view = sel.labels[index], float(row[index]), c.view
                frame = by_view.get((stable, c.view.frame))
                if frame is not None and self._map.thumbnails.get(stable) != c.view:
                    thumbs[artifacts.thumbnail(stable)] = thumbnail_jpeg(frame.color, c.view.bbox)
                    self._map.thumbnails[stable] = c.view
            nodes.append(
                ObjectNode(
                    id=stable,
                    label=label,
                    label_score=score,
                    n_points=g.n_points,
                    centroid=list(g.centroid),
                    aabb_min=list(g.aabb_min),
                    aabb_max=list(g.aabb_max),
                    best_view=None if view is None else BestView(frame=view.frame, bbox=list(view.bbox)),
                    entropy=None if c is None else c.entropy,
                    n_views=0 if c is None else c.n_views,
                )
            )
        return nodes, features.astype(np.float32), thumbs

    def live_stats(self) -> dict:
        integrated = len(self.poses)  # first: a fused frame is in frame_ids before it is in poses
        fused = len(self.frame_ids)
        # A frame that is not fused adds nothing to the map: once the map covers every fused
        # frame, it covers every frame integrated so far.
        covered = integrated if fused and self._mapped == fused else self._covered
        return {
            "frames_received": self.frames.received(self.scene_id),
            "frames_integrated": integrated,
            "frames_fused": fused,
            "frames_mapped": self._mapped,
            "frames_covered": covered,
            "frames_rejected": self.rejected,
            "n_objects": self._n_objects,
            "n_points": self._n_points,
            "map_updates": self._updates,
            "seconds_last_update": round(self._update_seconds, 3),
            "live_worker": self.worker,
        }

    def _write_stats(self) -> None:
        """The record's stats while live; the reader (after frames) and the updater (after a map)
        both call it, one at a time, so the record's counts never go back."""
        with self._stats_lock:
            self._stats_at = time.monotonic()
            stats = self.live_stats()
            if stats == self._stats_written:
                return
            fields: dict = {"stats": stats}
            if self.last_error:
                fields["error"] = f"frames skipped, last: {self.last_error}"
            if self.store.get_scene(self.scene_id) is not None:
                self.store.update_scene(self.scene_id, **fields)
                self._stats_written = stats

    # -- the end ------------------------------------------------------------------------------------
    def _finish(self) -> dict:
        """The upload pipeline over the folder (a Replica dataset of the frames), the grid fused so
        far standing in for its mapping: the same computation an upload of these frames runs."""
        if not self.poses:
            raise LiveFailed("finished without any frame")
        live = self.live_stats()
        with (self.folder / "traj.txt").open("w") as f:
            for pose in self.poses:
                f.write(" ".join(repr(float(v)) for v in pose) + "\n")
        cam = self.setup.camera
        camera = {**cam.model_dump(), "scale": self.setup.depth_scale}
        (self.folder / "cam_params.json").write_text(json.dumps({"camera": camera}))
        dataset = ReplicaDataset(self.folder)
        with self._lock:
            cloud = self.acc.finish(list(self.frame_ids))
        self.store.delete_artifacts(self.scene_id)
        self.store.update_scene(
            self.scene_id, status=SceneStatus.running, stage=None, progress=0.0, error=None
        )
        progress = Progress(self.store, self.scene_id, cancel=self.cancel)
        stats = self.pipeline.run_dataset(self.scene_id, dataset, self.params, progress, cloud=cloud)
        kept = ("frames_received", "frames_integrated", "frames_rejected", "map_updates")
        stats.update(format="live", **{k: live[k] for k in kept})
        return stats


class LiveFailed(Exception):
    """The live scene ends failed (idle timeout, nothing to map); the message is its error."""


class _UpdateAbandoned(Exception):
    """A map update stopped half-way because the session ends; nothing of it was published."""


class _Deleted(Exception):
    """The scene was deleted while live."""


class LiveWorker:
    """Takes live jobs off their bus and runs one ``LiveSession`` at a time; a job is acknowledged
    when its scene is ready, failed or deleted. Stopping hands the scene back at once (its frames
    stay in the log for the next worker); a worker that dies leaves its job pending until another
    reclaims it after ``job_reclaim_s``."""

    def __init__(
        self,
        store: Store,
        jobs: JobQueue,
        frames: FrameLog,
        encoder: EncoderAPI,
        pipeline: ScenePipeline,
        config: LiveConfig,
        scratch_dir: Path,
        consumer: str | None = None,
        heartbeat_s: float = 30.0,
    ):
        self.store, self.jobs, self.frames, self.encoder, self.pipeline = (
            store,
            jobs,
            frames,
            encoder,
            pipeline,
        )
        # Run folders with a lock beside them, so a dead worker's are swept (ingestion/scratch.py).
        self.config, self.scratch = config, ScratchSpace(Path(scratch_dir))
        self.consumer = consumer or f"live-{os.uname().nodename}-{os.getpid()}"
        self.heartbeat_s = heartbeat_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._thread = threading.Thread(target=self.run_forever, name="live-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float | None = 30.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)

    def run_forever(self) -> None:
        while not self._stop.is_set():
            try:
                delivery = self.jobs.claim(self.consumer, block_ms=500)
            except Exception:
                log.exception("could not read the live job bus")
                self._stop.wait(2.0)
                continue
            if delivery is not None:
                self.process(delivery)

    def process(self, delivery: Delivery) -> None:
        scene_id = delivery.job.scene_id
        record = self.store.get_scene(scene_id)
        setup = self.frames.setup(scene_id)
        # Running: a worker stopped or died during the finish; the log still ends with its marker.
        resumable = (SceneStatus.live, SceneStatus.running)
        ours = record is not None and record.format == "live" and record.status in resumable
        if record is None or not ours or setup is None:
            if ours:
                self._fail(scene_id, "the scene's frame log is gone")
            self.frames.delete(scene_id)
            self.jobs.ack(delivery.id)
            return
        if record.status is SceneStatus.running:  # the map is rebuilt from the log, then finished
            self.store.update_scene(scene_id, status=SceneStatus.live, stage=None, progress=0.0)
        log.info("live scene %s taken by %s", scene_id, self.consumer)
        beat = threading.Event()
        heart = threading.Thread(target=self._heartbeat, args=(delivery.id, beat), daemon=True)
        heart.start()
        run_dir = contextlib.ExitStack()
        folder = run_dir.enter_context(self.scratch.run_dir(f"live-{scene_id}"))
        session = LiveSession(
            scene_id,
            setup,
            record.params,
            self.store,
            self.frames,
            self.encoder,
            self.pipeline,
            self.config,
            folder,
            cancel=self._stop,
            worker=self.consumer,
        )
        try:
            stats = session.run()
        except SceneCancelled:
            new_id = self.jobs.release(delivery)
            log.info("live scene %s handed back by %s: job %s", scene_id, self.consumer, new_id)
            return
        except _Deleted:
            self.store.delete_artifacts(scene_id)
        except LiveFailed as e:
            self._fail(scene_id, str(e))
        except OvsgError as e:
            self._fail(scene_id, e.message)
        except Exception as e:
            log.exception("live scene %s failed", scene_id)
            self._fail(scene_id, f"internal error: {type(e).__name__}: {e}")
        else:
            if self.store.get_scene(scene_id) is None:
                self.store.delete_artifacts(scene_id)
            else:
                self.store.update_scene(
                    scene_id, status=SceneStatus.ready, stage=None, progress=1.0, stats=stats
                )
                log.info("live scene %s ready: %d frames", scene_id, stats.get("frames_integrated", 0))
        finally:
            beat.set()
            run_dir.close()
        self.frames.delete(scene_id)
        self.jobs.ack(delivery.id)

    def _heartbeat(self, delivery_id: str, done: threading.Event) -> None:
        while not done.wait(self.heartbeat_s):
            try:
                self.jobs.touch(delivery_id, self.consumer)
            except Exception:
                log.warning("heartbeat for live job %s failed", delivery_id, exc_info=True)

    def _fail(self, scene_id: str, message: str) -> None:
        log.warning("live scene %s failed: %s", scene_id, message)
        self.store.delete_artifacts(scene_id)
        if self.store.get_scene(scene_id) is not None:
            self.store.update_scene(scene_id, status=SceneStatus.failed, stage=None, error=message)
