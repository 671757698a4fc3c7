"""The job runner: claims jobs from the queue, runs them, reports progress and failures."""

from __future__ import annotations

import importlib.util
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

from app.config import Settings
from app.errors import NotFound, VNPSError
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.jobs import LeaseLost
from app.store.models import Job, Region
from workers.adapt import discard_partial_adapt, run_adapt
from workers.generation import discard_generation
from workers.ingest import run_ingest

log = logging.getLogger("vnps.worker")

Handler = Callable[[Job, Settings, Stores, Encoders, Callable[[float, str], None]], dict[str, Any] | None]
Cleanup = Callable[[Settings, Stores, Job, int], None]
HANDLERS: dict[str, Handler] = {"ingest": run_ingest, "adapt": run_adapt}
CLEANUP: dict[str, Cleanup] = {"ingest": discard_generation, "adapt": discard_partial_adapt}
WHAT_FAILED = {"ingest": "re-ingest", "adapt": "adaptation"}


def available_kinds() -> tuple[str, ...]:
    """The job kinds this process can run: adaptation only where torch is installed."""
    return ("ingest", "adapt") if importlib.util.find_spec("torch") is not None else ("ingest",)


class Worker:
    """Runs jobs one at a time until stopped; claims only the kinds it can run (`kinds`)."""

    def __init__(
        self, settings: Settings, stores: Stores, encoders: Encoders,
        on_progress: Callable[[Job, float, str], None] | None = None, kinds: tuple[str, ...] | None = None,
    ) -> None:
        self.on_progress = on_progress
        self.kinds = kinds if kinds is not None else available_kinds()
        self.settings = settings
        self.stores = stores
        self.encoders = encoders
        self.worker_id = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.stop_event = threading.Event()

    def run_once(self) -> Job | None:
        """Claim and run one job; returns it (finished or failed), or None when the queue is empty."""
        job = self.stores.jobs.claim(self.worker_id, self.kinds)
        if job is None:
            return None
        log.info("job %s (%s) claimed by %s, attempt %d", job.id, job.kind, self.worker_id, job.attempts)
        state = {"fraction": 0.0, "beat": 0.0}
        lost = threading.Event()
        done = threading.Event()

        def beat(fraction: float, message: str | None) -> None:
            try:
                self.stores.jobs.heartbeat(job.id, self.worker_id, fraction, message)
            except LeaseLost:
                lost.set()
                raise
            state["beat"] = time.monotonic()

        quiet_s = self.settings.job_timeout_s / 4

        def keep_alive() -> None:  # long steps without progress (validation, export) must not look dead
            while not done.wait(quiet_s / 4):
                if time.monotonic() - state["beat"] >= quiet_s:
                    try:
                        beat(state["fraction"], None)
                    except LeaseLost:
                        return
                    except Exception:  # a transient database error: the next beat retries
                        log.exception("heartbeat of job %s failed", job.id)

        def progress(fraction: float, message: str) -> None:
            if lost.is_set():
                raise LeaseLost(f"job {job.id} is no longer held by {self.worker_id}")
            if self.on_progress is not None:
                self.on_progress(job, fraction, message)
            state["fraction"] = fraction
            now = time.monotonic()
            if now - state["beat"] >= min(1.0, self.settings.job_heartbeat_s) or fraction >= 1.0:
                beat(fraction, message)

        pulse = threading.Thread(target=keep_alive, name=f"vnps-heartbeat-{job.id}", daemon=True)
        pulse.start()
        try:
            result = HANDLERS[job.kind](job, self.settings, self.stores, self.encoders, progress)
            done.set()
            self.stores.jobs.finish(job.id, self.worker_id, result)
        except LeaseLost:
            log.warning("job %s was taken over by another worker (or its region deleted); stopping it here", job.id)
            self._after_region_deleted(job)
        except VNPSError as exc:
            self._fail(job, str(exc))
        except Exception as exc:  # an unexpected bug: record it so the job does not hang
            log.exception("job %s crashed", job.id)
            self._fail(job, f"internal error: {type(exc).__name__}: {exc}")
        finally:
            done.set()
            pulse.join()
        try:
            return self.stores.jobs.get_job(job.id)
        except NotFound:  # its region (and with it the job) was deleted while it ran
            return job

    def _after_region_deleted(self, job: Job) -> None:
        """A job whose region was deleted under it: remove what it wrote outside the database."""
        if job.region_id is None:
            return
        try:
            self.stores.regions.get_region(job.region_id)
        except NotFound:
            self.settings.files.remove_region(job.region_id, job_ids=[job.id])

    def _fail(self, job: Job, error: str) -> None:
        try:
            self.stores.jobs.fail(job.id, self.worker_id, error)
        except LeaseLost:
            self._after_region_deleted(job)
            return
        if job.region_id is None:
            return
        try:
            region = self.stores.regions.get_region(job.region_id)
        except VNPSError:  # deleted meanwhile
            return
        if job.kind in CLEANUP:
            CLEANUP[job.kind](self.settings, self.stores, job, region.generation)
        if region.generation == 0:
            self.stores.regions.set_region_state(job.region_id, "failed", error)
        else:  # a re-ingest or adaptation failed: the published data stays in service
            what = WHAT_FAILED.get(job.kind, job.kind)
            self.stores.regions.set_region_state(job.region_id, "ready", f"{what} failed: {error}")

    def run_forever(self) -> None:
        """Poll the queue until `stop_event` is set."""
        while not self.stop_event.is_set():
            try:
                job = self.run_once()
            except Exception:
                log.exception("worker loop error")
                job = None
            if job is None:
                self.stop_event.wait(self.settings.worker_poll_s)

    def run_until(self, job: Job) -> tuple[Region, Job]:
        """Run queued jobs here until `job` has ended; returns its region and the job afterwards."""
        while (done := self.run_once()) is not None and done.id != job.id:
            pass
        job = self.stores.jobs.get_job(job.id)
        return self.stores.regions.get_region(str(job.region_id)), job

    def start_thread(self) -> threading.Thread:
        """Run the loop in a daemon thread."""
        thread = threading.Thread(target=self.run_forever, name="vnps-worker", daemon=True)
        thread.start()
        return thread
