"""One scene, upload to ready: the stages of the paper's minimal pipeline.

loading -> mapping -> segmenting -> encoding (views, crops, encoder, selection) -> finalizing.
Each stage reports progress through ``Progress``; any failure leaves only the scene's status record.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..common import artifacts
from ..common.errors import SceneNotBegun
from ..common.interfaces import EncoderAPI, SelectedView, SelectionAPI, ViewRef
from ..common.prompts import default_entropy_prompts, default_label_prompts
from ..common.schemas import ResumePoint, SceneParams, SceneStatus, Stage
from ..common.store import Store
from ..core import stages
from ..core.archive import extract_archive
from ..core.crops import thumbnail_jpeg
from ..core.datasets import open_dataset
from ..core.datasets.base import Frame, RGBDDataset
from ..core.fusion import FusedCloud
from ..core.segmentation import Segmentation
from ..core.stages import FramePlan
from ..core.views import ViewTable
from .scratch import ScratchSpace

log = logging.getLogger(__name__)

# Times a scene's views are sent to selection again after it lost them (restarts mid-scene).
SELECTION_RESTARTS = 3

# Share of the overall progress bar given to each stage.
_STAGE_SPAN = {
    Stage.loading: (0.0, 0.05),
    Stage.mapping: (0.05, 0.30),
    Stage.segmenting: (0.30, 0.40),
    Stage.encoding: (0.40, 0.95),
    Stage.finalizing: (0.95, 1.0),
}


class SceneCancelled(Exception):
    """The worker is shutting down: raised at the scene's next progress report, so the scene stops
    at a safe point. ``resume`` (once encoding has begun) says which crop batches selection already
    holds, so the worker that takes the scene over encodes only the rest."""

    def __init__(self, message: str, resume: ResumePoint | None = None):
        super().__init__(message)
        self.resume = resume


class Progress:
    """Writes stage and overall progress to the scene record, at most every ``min_interval_s``.

    Every stage reports progress often (per frame, per crop batch), so this is also where a
    cancelled scene stops: ``update`` raises SceneCancelled once ``cancel`` is set."""

    def __init__(
        self,
        store: Store,
        scene_id: str,
        min_interval_s: float = 0.25,
        cancel: threading.Event | None = None,
    ):
        self.store, self.scene_id, self.min_interval_s = store, scene_id, min_interval_s
        self.cancel = cancel
        self.stage = Stage.loading
        self._last = 0.0
        self._lock = threading.Lock()

    def enter(self, stage: Stage) -> None:
        self.stage = stage
        self.update(0.0, force=True)

    def check_cancelled(self) -> None:
        if self.cancel is not None and self.cancel.is_set():
            raise SceneCancelled(f"scene {self.scene_id} cancelled: the worker is shutting down")

    def update(self, fraction: float, force: bool = False) -> None:
        self.check_cancelled()
        now = time.monotonic()
        with self._lock:
            if not force and now - self._last < self.min_interval_s:
                return
            self._last = now
        lo, hi = _STAGE_SPAN[self.stage]
        overall = lo + (hi - lo) * min(max(fraction, 0.0), 1.0)
        self.store.update_scene(self.scene_id, stage=self.stage, progress=round(overall, 4))


@dataclass
class PipelineConfig:
    encode_batch: int = 32  # crops per encoder request
    max_in_flight: int = 4  # concurrent encoder requests (spread over replicas)


class ScenePipeline:
    def __init__(
        self,
        store: Store,
        encoder: EncoderAPI,
        selection: SelectionAPI,
        scratch_dir: Path,
        max_unpacked_bytes: int,
        config: PipelineConfig | None = None,
    ):
        self.store = store
        self.encoder = encoder
        self.selection = selection
        self.scratch = ScratchSpace(scratch_dir)
        self.max_unpacked_bytes = max_unpacked_bytes
        self.config = config or PipelineConfig()

    def run(
        self,
        scene_id: str,
        upload_path: Path,
        fmt: str | None,
        params: SceneParams,
        cancel: threading.Event | None = None,
        resume: ResumePoint | None = None,
    ) -> dict:
        """Build the scene; returns stats. Raises on failure (the caller records it), and
        SceneCancelled soon after ``cancel`` is set. ``resume``: the scene was handed back during
        encoding; the stages before are run again (they are deterministic) and only the crop
        batches selection does not hold yet are encoded."""
        progress = Progress(self.store, scene_id, cancel=cancel)
        with self.scratch.run_dir(scene_id) as work:  # removed afterwards, or at the next start
            started = time.perf_counter()
            progress.enter(Stage.loading)
            root = extract_archive(Path(upload_path), work / "unpacked", self.max_unpacked_bytes)
            dataset = open_dataset(root, fmt)
            return self.run_dataset(scene_id, dataset, params, progress, resume=resume, started=started)

    def run_dataset(
        self,
        scene_id: str,
        dataset: RGBDDataset,
        params: SceneParams,
        progress: Progress,
        resume: ResumePoint | None = None,
        cloud: FusedCloud | None = None,
        started: float | None = None,
    ) -> dict:
        """``run`` from an opened dataset on; ``cloud``: its frames already fused (a live scene's
        map), so mapping is skipped."""
        stats: dict = {}
        try:
            t = time.perf_counter() if started is None else started
            plan = stages.select_frames(dataset, params)
            stats.update(
                format=dataset.format,
                n_frames_total=plan.n_frames_total,
                n_frames=len(plan.positions),
                n_frames_kept=len(plan.positions),
            )
            stats["seconds_loading"] = round(time.perf_counter() - t, 3)

            t = time.perf_counter()
            progress.enter(Stage.mapping)
            if cloud is None:
                cloud = stages.fuse(dataset, plan, params, progress=progress.update)
            else:
                stages.check_fused(cloud, params)
            stats.update(n_points=len(cloud.points), seconds_mapping=round(time.perf_counter() - t, 3))

            t = time.perf_counter()
            progress.enter(Stage.segmenting)
            seg = stages.segment(cloud, params)
            stats.update(
                n_segments=seg.n_segments,
                n_unassigned=seg.n_unassigned,
                seconds_segmenting=round(time.perf_counter() - t, 3),
            )

            geometry = stages.object_geometry(cloud.points, seg.labels, seg.n_segments)
            for restart in range(SELECTION_RESTARTS + 1):
                try:
                    t = time.perf_counter()
                    progress.enter(Stage.encoding)
                    table, resumed = self._encode(
                        scene_id, dataset, plan, cloud, seg, params, progress, resume
                    )
                    stats.update(
                        n_views=len(table),
                        n_views_considered=table.n_considered,
                        n_views_encoded=len(table),
                        seconds_encoding=round(time.perf_counter() - t, 3),
                    )
                    if resumed:
                        stats["n_views_resumed"] = resumed
                    t = time.perf_counter()
                    progress.enter(Stage.finalizing)
                    selected = self.selection.finalize_scene(scene_id, geometry)
                    break
                except SceneNotBegun:
                    # The selection replica restarted (or was replaced) and lost the scene: what
                    # it needs is the views again, so begin it and encode them once more.
                    if restart == SELECTION_RESTARTS:
                        raise
                    log.warning("scene %s: selection lost its state; encoding the views again", scene_id)
                    stats["selection_restarts"] = restart + 1
                    resume = None
            thumbs = self._thumbnails(dataset, plan, cloud, selected)
            thumbs[artifacts.POINTCLOUD] = artifacts.encode_ply(cloud.points, cloud.colors, seg.labels)
            graph = stages.scene_graph(dataset, plan, cloud.points, seg.labels)
            thumbs[artifacts.GRAPH] = artifacts.encode_graph(graph)
            self.store.put_artifacts(scene_id, thumbs, expect=SceneStatus.running)
            stats.update(
                n_objects=len(geometry),
                n_edges=len(graph.edges),
                n_objects_with_view=sum(1 for s in selected if s.view is not None),
                seconds_finalizing=round(time.perf_counter() - t, 3),
                model=self.encoder.info().name,
            )
            return stats
        except SceneCancelled as e:
            if e.resume is None:  # handed back before selection held anything of it
                self.drop_selection_state(scene_id)
            raise
        except BaseException:
            self.drop_selection_state(scene_id)
            raise

    def drop_selection_state(self, scene_id: str) -> None:
        try:
            self.selection.drop_scene(scene_id)
        except Exception:  # best effort: selection also expires idle scenes on its own
            log.warning("could not drop selection state of scene %s", scene_id, exc_info=True)

    def _encode(
        self,
        scene_id: str,
        dataset: RGBDDataset,
        plan: FramePlan,
        cloud: FusedCloud,
        seg: Segmentation,
        params: SceneParams,
        progress: Progress,
        resume: ResumePoint | None,
    ) -> tuple[ViewTable, int]:
        """Encode the scene's views into selection; returns (the views after the budget, views
        kept from ``resume``)."""
        info = self.encoder.info()
        # Pass 1 (depth only matters): which segments each frame sees, and the crop boxes.
        table = stages.find_views(
            dataset, plan, cloud, seg.labels, params, progress=lambda f: progress.update(0.3 * f)
        )
        n_batches = len(stages.batch_sizes(len(table), self.config.encode_batch))
        entropy = params.entropy_prompts or default_entropy_prompts(info.name)
        labels = params.label_prompts or default_label_prompts(info.name)
        skip: set[int] = set()
        if resume is not None:
            held = self.selection.begin_scene(scene_id, entropy, labels, params.selection, resume=True)
            same_plan = (resume.n_views, resume.n_batches) == (len(table), n_batches)
            if held == resume.views_done and same_plan:
                skip = set(resume.batches_done)
            else:  # selection lost the scene, or the views differ (another version): start over
                log.warning(
                    "scene %s: cannot resume (selection holds %d views, expected %d)",
                    scene_id,
                    held,
                    resume.views_done,
                )
                self.selection.begin_scene(scene_id, entropy, labels, params.selection)
        else:
            self.selection.begin_scene(scene_id, entropy, labels, params.selection)
        if len(table) == 0:
            return table, 0
        # Pass 2: crops frame by frame, encoded in fixed-size batches with bounded concurrency,
        # each batch's features handed to selection as soon as they arrive.
        held_batches = set(skip)  # batches whose views selection has accepted
        sizes = stages.batch_sizes(len(table), self.config.encode_batch)
        kept = sum(sizes[k] for k in skip)
        done = kept
        lock = threading.Lock()

        def submit_batch(index: int, crops: np.ndarray, views: list[ViewRef]) -> None:
            nonlocal done
            progress.check_cancelled()  # a batch queued before a cancel is not encoded any more
            features = self.encoder.encode_images(crops)
            self.selection.add_views(scene_id, views, features)
            with lock:
                held_batches.add(index)
                done += len(views)
            progress.update(0.3 + 0.7 * done / len(table))

        try:
            with ThreadPoolExecutor(max_workers=self.config.max_in_flight) as pool:
                pending: list[Future] = []
                batches = stages.crop_batches(dataset, plan, table, info.input_size, self.config.encode_batch)
                for index, (crops, views) in enumerate(batches):
                    if index in skip:
                        continue
                    pending.append(pool.submit(submit_batch, index, crops, views))
                    if len(pending) >= 2 * self.config.max_in_flight:
                        pending.pop(0).result()
                for f in pending:
                    f.result()
        except SceneCancelled as e:
            # Every batch in flight has finished (the pool's exit waits): held_batches is exact.
            with lock:
                views_done = done
                batches_done = sorted(held_batches)
            e.resume = ResumePoint(
                n_views=len(table), n_batches=n_batches, batches_done=batches_done, views_done=views_done
            )
            raise
        return table, kept

    def _thumbnails(
        self, dataset: RGBDDataset, plan: FramePlan, cloud: FusedCloud, selected: list[SelectedView]
    ) -> dict[str, bytes]:
        by_frame: dict[int, list[SelectedView]] = {}
        for s in selected:
            if s.view is not None:
                by_frame.setdefault(s.view.frame, []).append(s)
        # ViewRef.frame is the frame's own index; map it back to its position in the dataset.
        dataset_position = {index: plan.positions[p] for p, index in enumerate(cloud.frame_ids)}
        out: dict[str, bytes] = {}
        for frame_index, items in by_frame.items():
            frame: Frame = dataset.load(dataset_position[frame_index])
            for s in items:
                assert s.view is not None
                out[artifacts.thumbnail(s.object_id)] = thumbnail_jpeg(frame.color, s.view.bbox)
        return out
