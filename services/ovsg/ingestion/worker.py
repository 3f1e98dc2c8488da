"""The ingestion worker: takes upload jobs off the bus and runs the scene pipeline.

A job is acknowledged only once its scene is ``ready`` or ``failed``. Transient failures of the
other services (unavailable, overloaded) put the job back with a higher attempt count instead of
failing the scene; anything else fails the scene with a message and leaves only its record. A job
reclaimed from a worker that died counts as an attempt too, so a scene that kills every worker
it reaches fails after ``max_attempts`` instead of looping; the dead runs' scratch folders are
removed at start and at every reclaim.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path

from prometheus_client import Counter, Gauge, Histogram

from ..common.errors import OvsgError
from ..common.jobs import Delivery, JobQueue
from ..common.schemas import IngestJob, ResumePoint, SceneStatus
from ..common.store import Store
from .pipeline import SceneCancelled, ScenePipeline

log = logging.getLogger(__name__)

SCENES = Counter("ovsg_ingestion_scenes_total", "Scenes processed", ["outcome"])
SCENE_SECONDS = Histogram(
    "ovsg_ingestion_scene_seconds", "Wall time per scene", buckets=(1, 5, 15, 30, 60, 120, 300, 600, 1800)
)
BUSY = Gauge("ovsg_ingestion_busy", "1 while a scene is being processed")


class IngestionWorker:
    def __init__(
        self,
        store: Store,
        jobs: JobQueue,
        pipeline: ScenePipeline,
        consumer: str | None = None,
        heartbeat_s: float = 30.0,
        max_attempts: int = 3,
    ):
        self.store, self.jobs, self.pipeline = store, jobs, pipeline
        self.consumer = consumer or f"ingestion-{os.uname().nodename}-{os.getpid()}"
        self.heartbeat_s = heartbeat_s
        self.max_attempts = max_attempts
        self._stop = threading.Event()
        self._cancel = threading.Event()  # set on stop: the scene in progress is handed back
        self._thread: threading.Thread | None = None

    # -- lifecycle ------------------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self.run_forever, name="ingestion-worker", daemon=True)
        self._thread.start()

    def stop(self, timeout: float | None = 30.0) -> None:
        """Stop taking jobs; the scene in progress stops at its next progress report and its job
        goes back on the bus for another worker to take at once (scale-in costs seconds, not a
        reclaim timeout)."""
        self._stop.set()
        self._cancel.set()
        if self._thread is not None:
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def run_forever(self) -> None:
        self._sweep_scratch()  # what runs that died before this process started left behind
        log.info("ingestion worker %s waiting for jobs", self.consumer)
        while not self._stop.is_set():
            try:
                delivery = self.jobs.claim(self.consumer, block_ms=500)
            except Exception:  # the bus is down: wait and try again, do not die
                log.exception("could not read the job bus")
                self._stop.wait(2.0)
                continue
            if delivery is not None:
                self.process(delivery)

    # -- one job --------------------------------------------------------------------------------
    def process(self, delivery: Delivery) -> None:
        job = delivery.job
        record = self.store.get_scene(job.scene_id)
        if record is None:  # deleted before we got to it
            self._discard_upload(job)
            self.jobs.ack(delivery.id)
            return
        if delivery.reclaimed_from is not None:
            log.warning(
                "scene %s: worker %s stopped without finishing it (attempt %d of %d)",
                job.scene_id,
                delivery.reclaimed_from,
                job.attempt,
                self.max_attempts,
            )
            SCENES.labels("reclaimed").inc()
            self._sweep_scratch()
            if job.attempt >= self.max_attempts:
                self._fail(
                    job,
                    f"gave up after {self.max_attempts} attempts: the ingestion worker building the "
                    "scene stopped without finishing it (killed, out of memory or crashed) each time",
                )
                self.pipeline.drop_selection_state(job.scene_id)  # the dead run's
                self.jobs.ack(delivery.id)
                return
        self.store.update_scene(job.scene_id, status=SceneStatus.running, error=None, progress=0.0)
        resuming = f", resuming at {job.resume.views_done} views" if job.resume else ""
        log.info(
            "scene %s started by %s (attempt %d%s)", job.scene_id, self.consumer, job.attempt + 1, resuming
        )
        beat = threading.Event()
        heart = threading.Thread(target=self._heartbeat, args=(delivery.id, beat), daemon=True)
        heart.start()
        BUSY.set(1)
        started = time.perf_counter()
        handed_back = False
        try:
            stats = self.pipeline.run(
                job.scene_id,
                Path(job.upload_path),
                record.format,
                record.params,
                cancel=self._cancel,
                resume=job.resume,
            )
        except SceneCancelled as e:
            self._hand_back(delivery, e.resume)
            handed_back = True
        except OvsgError as e:
            if e.transient:  # another service is down or busy: try the scene again later
                self._retry_or_fail(delivery, e)
            else:
                self._fail(job, e.message)
        except Exception as e:  # a bug or an unreadable input we did not anticipate
            log.exception("scene %s failed", job.scene_id)
            self._fail(job, f"internal error: {type(e).__name__}: {e}")
        else:
            stats["seconds_total"] = round(time.perf_counter() - started, 3)
            if self.store.get_scene(job.scene_id) is None:  # deleted while we worked
                self.store.delete_artifacts(job.scene_id)
            else:
                self.store.update_scene(
                    job.scene_id, status=SceneStatus.ready, stage=None, progress=1.0, stats=stats
                )
                SCENES.labels("ready").inc()
            self._discard_upload(job)
        finally:
            beat.set()
            BUSY.set(0)
            SCENE_SECONDS.observe(time.perf_counter() - started)
        if not handed_back:
            self.jobs.ack(delivery.id)

    def _sweep_scratch(self) -> None:
        try:
            self.pipeline.scratch.remove_dead()
        except OSError:  # housekeeping: never a reason to stop taking jobs
            log.warning("could not sweep the scratch folder", exc_info=True)

    def _heartbeat(self, delivery_id: str, done: threading.Event) -> None:
        while not done.wait(self.heartbeat_s):
            try:
                self.jobs.touch(delivery_id, self.consumer)
            except Exception:
                log.warning("heartbeat for job %s failed", delivery_id, exc_info=True)

    def _hand_back(self, delivery: Delivery, resume: ResumePoint | None) -> None:
        """Put the job back for another worker, with where encoding stopped (if it had begun)."""
        job = delivery.job
        self.store.delete_artifacts(job.scene_id)
        if self.store.get_scene(job.scene_id) is not None:
            self.store.update_scene(job.scene_id, status=SceneStatus.queued, stage=None, progress=0.0)
        new_id = self.jobs.release(delivery, job.model_copy(update={"resume": resume}))
        held = f"{resume.views_done} of {resume.n_views} views encoded" if resume else "before encoding"
        log.info(
            "scene %s handed back (worker %s stopping, %s): job %s", job.scene_id, self.consumer, held, new_id
        )
        SCENES.labels("handed_back").inc()

    def _fail(self, job: IngestJob, message: str) -> None:
        log.warning("scene %s failed: %s", job.scene_id, message)
        self.store.delete_artifacts(job.scene_id)
        if self.store.get_scene(job.scene_id) is not None:
            self.store.update_scene(job.scene_id, status=SceneStatus.failed, stage=None, error=message)
        SCENES.labels("failed").inc()
        self._discard_upload(job)

    def _retry_or_fail(self, delivery: Delivery, err: OvsgError) -> None:
        job = delivery.job
        if job.attempt + 1 >= self.max_attempts:
            self._fail(job, f"gave up after {self.max_attempts} attempts: {err.message}")
            return
        log.warning("scene %s: %s; retrying (attempt %d)", job.scene_id, err.message, job.attempt + 2)
        self.store.delete_artifacts(job.scene_id)
        self.store.update_scene(
            job.scene_id,
            status=SceneStatus.queued,
            stage=None,
            progress=0.0,
            error=f"retrying: {err.message}",
        )
        # From the start: the failure dropped the scene's selection state.
        self.jobs.submit(job.model_copy(update={"attempt": job.attempt + 1, "resume": None}))
        SCENES.labels("retried").inc()

    @staticmethod
    def _discard_upload(job: IngestJob) -> None:
        try:
            Path(job.upload_path).unlink()
        except FileNotFoundError:
            pass
