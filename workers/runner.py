"""The job runner: claims jobs from the queue, runs them, reports progress and failures."""

from __future__ import annotations

import errno
import importlib.util
import logging
import os
import socket
import threading
import time
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.config import Settings
from app.errors import NotFound, VNPSError
from app.localize.engine import Engine
from app.runtime.encoder import Encoders
from app.store import Stores
from app.store.jobs import LeaseLost
from app.store.models import Chunk, Job, Region
from workers.adapt import discard_partial_adapt, run_adapt
from workers.chunks import HandedOver, work_chunks
from workers.dated_localizability import run_dated_localizability
from workers.generation import Progress, discard_generation
from workers.ingest import finalize_ingest, run_ingest

log = logging.getLogger("vnps.worker")

Handler = Callable[[Job, Settings, Stores, Encoders, Callable[[float, str], None]], dict[str, Any] | None]
Cleanup = Callable[[Settings, Stores, Job, int], None]
HANDLERS: dict[str, Handler] = {"ingest": run_ingest, "adapt": run_adapt}
EngineHandler = Callable[[Job, Stores, Engine, Callable[[float, str], None]], dict[str, Any] | None]
ENGINE_HANDLERS: dict[str, EngineHandler] = {"localizability": run_dated_localizability}  # need the worker's engine
CLEANUP: dict[str, Cleanup] = {"ingest": discard_generation, "adapt": discard_partial_adapt}
WHAT_FAILED = {"ingest": "re-ingest", "adapt": "adaptation"}
MAX_BACKOFF_S = 60.0


def io_error_text(exc: OSError) -> str:
    """What a job's error says about an I/O error: its reason, never the server path it happened on."""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"the disk is full ({exc.strerror}); free space and try again"
    if exc.errno == errno.EFBIG:
        return f"a file grew over the size limit ({exc.strerror})"
    return f"I/O error: {exc.strerror or type(exc).__name__}"


def scrub_paths(text: str, roots: list[str]) -> str:
    """`text` without the server-side directories in `roots` (longest first)."""
    for root in sorted({r for r in roots if r and r != "."}, key=len, reverse=True):
        text = text.replace(root + os.sep, "").replace(root, "")
    return text


def available_kinds() -> tuple[str, ...]:
    """The job kinds this process can run: adaptation only where torch is installed (a Worker also needs an
    engine for those of ENGINE_HANDLERS)."""
    kinds = ("ingest", "adapt") if importlib.util.find_spec("torch") is not None else ("ingest",)
    return kinds + tuple(ENGINE_HANDLERS)


class Worker:
    """Runs jobs one at a time until stopped; claims only the kinds it can run (`kinds`; those of
    ENGINE_HANDLERS only when given the `engine` they localize frames with)."""

    def __init__(
        self, settings: Settings, stores: Stores, encoders: Encoders,
        on_progress: Callable[[Job, float, str], None] | None = None, kinds: tuple[str, ...] | None = None,
        engine: Engine | None = None,
    ) -> None:
        self.on_progress = on_progress
        self.engine = engine
        self.kinds = tuple(k for k in (kinds if kinds is not None else available_kinds())
                           if k not in ENGINE_HANDLERS or engine is not None)
        self.settings = settings
        self.stores = stores
        self.encoders = encoders
        self.worker_id = f"{socket.gethostname()}:{os.getpid()}:{uuid.uuid4().hex[:6]}"
        self.stop_event = threading.Event()
        self.io_errors = 0  # jobs failed by I/O errors (a full disk), for the back-off

    def run_once(self) -> Job | None:
        """Encode chunks of a running ingestion if any are queued, else claim and run one job; returns the job
        worked on (finished, failed or still running under other workers' chunks), or None when idle."""
        self._reap()
        if "ingest" in self.kinds and (chunk := self.stores.chunks.claim(self.worker_id)) is not None:
            return self._help(chunk)
        job = self.stores.jobs.claim(self.worker_id, self.kinds)
        if job is None:
            return None
        log.info("job %s (%s) claimed by %s, attempt %d", job.id, job.kind, self.worker_id, job.attempts)
        if job.attempts > 1 and job.id in self._reap_chunks():  # chunks of its dead holder(s) are queued again
            return self._current(job)
        return self._hold(job, self._runner(job))

    def _runner(self, job: Job) -> Callable[[Progress], dict[str, Any] | None]:
        """The claimed job's handler, bound to its arguments."""
        engine = self.engine
        if job.kind in ENGINE_HANDLERS and engine is not None:
            run = ENGINE_HANDLERS[job.kind]
            return lambda progress: run(job, self.stores, engine, progress)
        handler = HANDLERS[job.kind]
        return lambda progress: handler(job, self.settings, self.stores, self.encoders, progress)

    def _reap(self) -> None:
        """Requeue the jobs and chunks whose worker died; clean up those out of attempts."""
        for given_up in self.stores.jobs.reap_stale():  # out of attempts: its region and files are cleaned up
            log.warning("job %s gave up after %d attempts", given_up.id, given_up.attempts)
            self._clean_up_failed(given_up, given_up.error or "gave up")
        self._reap_chunks()

    def _reap_chunks(self) -> list[str]:
        """Requeue the chunks (of running jobs) whose worker died; clean up the jobs out of attempts (their ids)."""
        given_up = self.stores.chunks.reap_stale()
        for job_id in given_up:
            try:
                failed = self.stores.jobs.get_job(job_id)
            except NotFound:
                continue
            log.warning("job %s gave up: %s", job_id, failed.error)
            self._clean_up_failed(failed, failed.error or "gave up")
        return given_up

    def _help(self, chunk: Chunk) -> Job | None:
        """Encode chunks of a job another worker prepared; publish it when this worker finishes the last one."""
        try:
            job = self.stores.jobs.get_job(chunk.job_id)
        except NotFound:  # its region was deleted just now
            return None
        log.info("chunk %d of job %s claimed by %s, attempt %d", chunk.index, job.id, self.worker_id, chunk.attempts)

        def report(fraction: float, message: str) -> None:
            if self.on_progress is not None:
                self.on_progress(job, fraction, message)

        scratch = self.settings.files.scratch(job.id)
        try:
            last = work_chunks(self.stores, self.encoders, scratch, job.id, self.worker_id,
                               min(1.0, self.settings.job_heartbeat_s), report, first=chunk)
        except LeaseLost:
            log.warning("a chunk of job %s was taken over (or the job ended); stopping it here", job.id)
            self._release(job)
            self._after_region_deleted(job)
            return job
        except VNPSError as exc:
            return self._fail_chunk(job, scrub_paths(str(exc), self._roots(job)))
        except OSError as exc:
            log.error("job %s: I/O error: %s", job.id, exc.strerror or exc)
            self.io_errors += 1
            return self._fail_chunk(job, io_error_text(exc))
        except Exception as exc:
            log.exception("a chunk of job %s crashed", job.id)
            return self._fail_chunk(job, scrub_paths(f"internal error: {type(exc).__name__}: {exc}", self._roots(job)))
        if not last:
            return self._current(job)
        held = self.stores.jobs.get_job(job.id)  # this worker holds it now
        log.info("job %s: last chunk done by %s; publishing", job.id, self.worker_id)
        return self._hold(held, lambda progress: finalize_ingest(held, self.settings, self.stores, self.encoders,
                                                                 progress))

    def _release(self, job: Job) -> None:
        """Give back the chunks of `job` this worker still holds (it stops working on the job)."""
        try:
            self.stores.chunks.release(job.id, self.worker_id)
        except Exception:  # the database is unreachable: the chunks go stale and are reclaimed
            log.exception("giving back the chunks of job %s failed", job.id)

    def _fail_chunk(self, job: Job, error: str) -> Job:
        try:
            self.stores.chunks.fail(job.id, self.worker_id, error)
        except LeaseLost:
            self._after_region_deleted(job)
            return job
        self._clean_up_failed(job, error)
        return self._current(job)

    def _current(self, job: Job) -> Job:
        try:
            return self.stores.jobs.get_job(job.id)
        except NotFound:  # its region (and with it the job) was deleted while it ran
            return job

    def _hold(self, job: Job, work: Callable[[Progress], dict[str, Any] | None]) -> Job:
        """Run `work` under the job's lease (progress heartbeats, a keep-alive for quiet steps) and finish or
        fail the job by its outcome."""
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
            result = work(progress)
            done.set()
            self.stores.jobs.finish(job.id, self.worker_id, result)
        except HandedOver:
            log.info("job %s goes on under other workers' chunk leases", job.id)
        except LeaseLost:
            log.warning("job %s was taken over by another worker (or its region deleted); stopping it here", job.id)
            self._release(job)
            self._after_region_deleted(job)
        except VNPSError as exc:
            self._fail(job, scrub_paths(str(exc), self._roots(job)))
        except OSError as exc:  # a full disk or an I/O error: the job fails, the process goes on
            log.error("job %s: I/O error: %s", job.id, exc.strerror or exc)
            self.io_errors += 1
            self._fail(job, io_error_text(exc))
        except Exception as exc:  # an unexpected bug: record it so the job does not hang
            log.exception("job %s crashed", job.id)
            self._fail(job, scrub_paths(f"internal error: {type(exc).__name__}: {exc}", self._roots(job)))
        finally:
            done.set()
            pulse.join()
        return self._current(job)

    def _after_region_deleted(self, job: Job) -> None:
        """A job whose region was deleted under it: remove what it wrote outside the database."""
        if job.region_id is None:
            return
        try:
            self.stores.regions.get_region(job.region_id)
        except NotFound:
            self.settings.files.remove_region(job.region_id, job_ids=[job.id])

    def _roots(self, job: Job) -> list[str]:
        """Server paths that must not appear in a job's error (the data and import directories, its source)."""
        roots = [str(self.settings.data_dir.resolve()), str(self.settings.data_dir)]
        if self.settings.import_dir is not None:
            roots += [str(self.settings.import_dir.resolve()), str(self.settings.import_dir)]
        if "source" in job.params:
            roots.append(str(Path(job.params["source"]).parent))
        return roots

    def _fail(self, job: Job, error: str) -> None:
        try:
            self.stores.jobs.fail(job.id, self.worker_id, error)
        except LeaseLost:
            self._after_region_deleted(job)
            return
        self._clean_up_failed(job, error)

    def _clean_up_failed(self, job: Job, error: str) -> None:
        """After a job failed for good: its partial generation and scratch go, an uploaded source goes,
        and its region is failed (never ingested) or back to ready with the error (a published one)."""
        source = job.params.get("source")
        if source and not job.params.get("keep_source", True) and self.settings.files.is_upload(Path(source)):
            Path(source).unlink(missing_ok=True)
        if job.region_id is None:
            return
        try:
            region = self.stores.regions.get_region(job.region_id)
        except VNPSError:  # deleted meanwhile
            return
        if job.kind in CLEANUP:
            CLEANUP[job.kind](self.settings, self.stores, job, region.generation)
        if job.kind in ENGINE_HANDLERS:  # a measurement changed nothing of the region: its job tells the failure
            return
        if region.generation == 0:
            self.stores.regions.set_region_state(job.region_id, "failed", error)
        else:  # a re-ingest or adaptation failed: the published data stays in service
            what = WHAT_FAILED.get(job.kind, job.kind)
            self.stores.regions.set_region_state(job.region_id, "ready", f"{what} failed: {error}")

    def run_forever(self) -> None:
        """Poll the queue until `stop_event` is set; after I/O errors (a full disk) or failures of the loop
        itself it backs off, doubling its wait up to `MAX_BACKOFF_S`, until a job goes through again."""
        failures = 0
        while not self.stop_event.is_set():
            errors_before = self.io_errors
            try:
                job = self.run_once()
                failures = failures + 1 if self.io_errors > errors_before else 0
            except Exception:
                log.exception("worker loop error")
                job, failures = None, failures + 1
            if failures:
                wait = min(MAX_BACKOFF_S, self.settings.worker_poll_s * 2 ** min(failures, 16))
                log.warning("worker backing off for %.2f s after %d failure(s)", wait, failures)
                self.stop_event.wait(wait)
            elif job is None:
                self.stop_event.wait(self.settings.worker_poll_s)

    def run_until(self, job: Job) -> tuple[Region, Job]:
        """Run queued jobs (and chunks) here until `job` has ended, or is queued with nothing left here to run;
        returns its region and the job afterwards."""
        while True:
            current = self.stores.jobs.get_job(job.id)
            if current.state in ("succeeded", "failed"):
                break
            if self.run_once() is None:
                if current.state == "queued":  # no worker here can take it
                    break
                self.stop_event.wait(self.settings.worker_poll_s)  # its last chunks run in other workers
        job = self.stores.jobs.get_job(job.id)
        return self.stores.regions.get_region(str(job.region_id)), job

    def start_thread(self) -> threading.Thread:
        """Run the loop in a daemon thread."""
        thread = threading.Thread(target=self.run_forever, name="vnps-worker", daemon=True)
        thread.start()
        return thread
