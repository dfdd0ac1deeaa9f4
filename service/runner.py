"""Running jobs: a small thread pool of the server, each job one call of
:func:`mrpca.worker.denoise_file` on the server's one Dask client.

Every job has its folder under the data directory::

    <data_dir>/jobs/<id>/input.<ext>     its own link to an uploaded input
    <data_dir>/jobs/<id>/work/           the worker's tile shards and stage outputs
    <data_dir>/jobs/<id>/result.<ext>    the denoised cloud (written atomically)

Progress: the worker calls back after each finished tile-stage (in the job's thread);
each call is one small transaction of the store (the tile-stage's record and the job's
progress), so a poll sees the work within a fraction of a second.

Warnings: what the output format drops or changes (a PLY's extra element, intensities
rounded to LAS's integers; :class:`mrpca.core.io.FormatWarning`) and every other warning
mrpca gives of a run (:class:`mrpca.core.MRPCAWarning`: a noise width far above the
measured noise, tiles whose halos cost more than they own), which ``mrpca denoise``
prints, is collected per job, in the job's thread, and kept in the report's
``warnings`` and the finished job's status message; the server's log has them too.

Resume: a job is restarted with the same work folder, where the worker finds every
tile-stage it had finished and reuses it. The report's ``tile_stages_by_start`` counts
the tile-stages of the result by the start of the job that computed them (this start's
from its own callbacks, the reused ones from the store's records), and
``tile_stages_unrecorded`` those reused stages that no start recorded (finished while a
start was being stopped); together they are every tile-stage of the run. On start
the runner requeues the jobs a stop left ``accepted`` or ``running``; a shutdown stops
running jobs (their state stays unfinished) so that the next start resumes them. A job
whose scheduler (given by address) is lost, or does not answer, waits for it
(``settings.scheduler_wait`` seconds, its status saying so; tries 1 s apart, then twice
as far each time up to 30 s) and resumes in the same start. Dismiss sets the job's cancel event:
the worker cancels its Dask tasks and returns once none is still executing (a task
never recreates a removed work folder), and the job's folder is removed once its
thread has stopped.
"""

from __future__ import annotations

import contextlib
import logging
import math
import re
import shutil
import threading
import time
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

from mrpca.core import Params
from mrpca.core.errors import MRPCAError, MRPCAWarning
from mrpca.worker import Cancelled, ClusterUnavailable, RunBusy, denoise_file
from mrpca.worker.graph import KEPT, stage_name

from .settings import Settings
from .store import JobRecord, JobStore

__all__ = ["JobRunner"]

log = logging.getLogger("mrpca.service")

#: the MRPCAWarnings of the job running in this thread (``sink``: a list, or absent)
_job_warnings = threading.local()
_shown = [warnings.showwarning]  # what shows every other warning (as installed over)
_routed = threading.Lock()


def _route_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """``warnings.showwarning`` of the server: an MRPCAWarning raised in a job's thread
    goes to that job (and the log); anything else is shown as before."""
    sink = getattr(_job_warnings, "sink", None)
    if sink is not None and issubclass(category, MRPCAWarning):
        text = " ".join(str(message).split())
        sink.append(text)
        log.warning("%s", text)
        return
    _shown[0](message, category, filename, lineno, file, line)


def _install_routing() -> None:
    """Route the jobs' MRPCAWarnings (once per process), each of them every time: a
    second job's conversion warns as the first's did."""
    with _routed:
        if warnings.showwarning is not _route_warning:
            warnings.filterwarnings("always", category=MRPCAWarning)
            _shown[0] = warnings.showwarning
            warnings.showwarning = _route_warning


@contextlib.contextmanager
def collected_warnings():
    """The MRPCAWarnings this thread raises inside the block, in a list."""
    _install_routing()
    sink: list[str] = []
    _job_warnings.sink = sink
    try:
        yield sink
    finally:
        _job_warnings.sink = None


class JobRunner:
    """Runs the store's jobs on ``client`` (a ``distributed.Client``), ``settings.jobs``
    at a time.

    Parameters
    ----------
    store : JobStore
    settings : Settings
    client : distributed.Client
    live_client : callable, optional
        returns the client to run a job on, connected again where it was lost (the
        service's :meth:`Service.live_client`); default: ``client`` always.
    """

    def __init__(self, store: JobStore, settings: Settings, client, live_client=None):
        self.store, self.settings, self.client = store, settings, client
        self._live_client = live_client or (lambda: self.client)
        self.jobs_dir = Path(settings.data_dir) / "jobs"
        self._pool = ThreadPoolExecutor(max_workers=settings.jobs,
                                        thread_name_prefix="mrpca-job")
        self._lock = threading.RLock()
        self._active: dict[str, threading.Event] = {}
        self._closing = False

    # -- paths ----------------------------------------------------------------------------
    def job_dir(self, job_id: str) -> Path:
        return self.jobs_dir / job_id

    def result_path(self, job: JobRecord) -> Path:
        return self.job_dir(job.id) / f"result.{job.options['format']}"

    # -- lifecycle ------------------------------------------------------------------------
    def resume(self) -> int:
        """Queue every job a stop left unfinished; return how many were queued."""
        jobs = self.store.unfinished()
        for job in jobs:
            self.store.requeue(job.id, "resumed after a server restart" if job.runs else
                               "queued")
            self.submit(job.id)
        if jobs:
            log.info("resuming %d unfinished job(s)", len(jobs))
        return len(jobs)

    def submit(self, job_id: str) -> None:
        """Queue an ``accepted`` job."""
        self._pool.submit(self._run, job_id)

    def close(self) -> None:
        """Stop: running jobs are interrupted and stay unfinished (the next start resumes
        them); queued ones stay ``accepted``."""
        with self._lock:
            self._closing = True
            for ev in self._active.values():
                ev.set()
        self._pool.shutdown(wait=True, cancel_futures=True)

    def dismiss(self, job_id: str) -> None:
        """Dismiss a job: cancel its run if it has one, remove its files."""
        with self._lock:
            self.store.dismiss(job_id)
            ev = self._active.get(job_id)
            if ev is not None:
                ev.set()  # its thread removes the files once the worker has stopped
                return
        self._remove(job_id)

    def _remove(self, job_id: str) -> None:
        """Remove a dismissed job's folder."""
        shutil.rmtree(self.job_dir(job_id), ignore_errors=True)

    # -- one job --------------------------------------------------------------------------
    def _run(self, job_id: str) -> None:
        with self._lock:
            if self._closing or not self.store.begin(job_id):
                return  # dismissed while queued, or the server is stopping
            cancel = threading.Event()
            self._active[job_id] = cancel
        try:
            self._execute(job_id, cancel)
        finally:
            with self._lock:
                self._active.pop(job_id, None)
                job = self.store.get_job(job_id)
                if job is not None and job.state == "dismissed":
                    self._remove(job_id)

    def _execute(self, job_id: str, cancel: threading.Event) -> None:
        job = self.store.get_job(job_id)
        assert job is not None
        src = Path(job.input_path)
        if not src.is_file():
            self._drop_work(job)  # what an earlier start left
            self.store.fail(job_id, f"the input {job.input_ref} is gone: it was removed "
                                    f"before the job could finish")
            return
        opts = job.options
        tally = StageTally(job.runs)

        def progress(done: int, total: int, info: dict) -> None:
            if info.get("rerun"):
                return
            stage = int(info["stage"])
            tally.add(stage, int(info["tile"]), bool(info["reused"]))
            self.store.record_stage(
                job_id, stage=stage, tile=int(info["tile"]), reused=bool(info["reused"]),
                done=done, total=total,
                message=f"{stage_name(info)}: {done}/{total} tile-stages")

        dst = self.result_path(job)
        loss: _Loss | None = None  # the cluster's transient loss this start waits out
        while True:
            try:
                if loss is not None:
                    self._wait_for_cluster(job_id, loss, cancel)
                    loss.done = tally.seen
                with collected_warnings() as said:
                    result = denoise_file(
                        src, dst, Params.from_dict(job.params), client=self._live_client(),
                        tile_points=self.settings.tile_points,
                        work_dir=self.job_dir(job_id) / "work", progress=progress,
                        cancel=cancel, normals=opts["normals"],
                        outlier_score=opts["outlier_score"], orient=opts["orient"],
                        viewpoint=opts.get("viewpoint"), classes=opts.get("classes"))
                break
            except Cancelled:
                if self._closing and self.store.get_job(job_id).state != "dismissed":
                    self.store.requeue(job_id, "interrupted by a server shutdown; resumes "
                                               "at the next start")
                return
            except RunBusy as exc:
                # another process holds the job's work folder (a server that does not
                # lock the data dir, a `mrpca denoise --work-dir` given it): its files are
                # not ours to remove. The caller gets the reason, not the server's paths;
                # the log has them.
                log.warning("job %s: %s", job_id, " ".join(str(exc).split()))
                self.store.fail(job_id, "another process is running this job (a second "
                                        "server on the same data directory?): run one "
                                        "server per data directory, and submit the job "
                                        "again")
                return
            except ClusterUnavailable as exc:
                if loss is None or loss.done < tally.seen:  # lost anew (the last try ran)
                    loss = _Loss(time.monotonic(), done=tally.seen)
                loss.reason = _plain(exc)
                if self._waits_out(exc, loss):
                    continue
                failure = loss.reason + (f" (waited {loss.waited():.0f} s for the "
                                         f"cluster to answer again)" if loss.tries else "")
            except MRPCAError as exc:
                failure = _plain(exc)
            except Exception as exc:  # a bug, not the input: keep the traceback in the log
                log.exception("job %s failed", job_id)
                # its files too (found by review: a disk-full job kept ~190 bytes a point)
                self._drop_work(job)
                self.store.fail(job_id, f"internal error: {type(exc).__name__}: {exc}")
                return
            self._drop_work(job)  # first: a poll that sees it failed sees its files gone
            self.store.fail(job_id, _callers_words(failure, src, job.input_name, dst))
            return
        self._drop_work(job)
        report = _report(result, tally.counts(self.store.stage_runs(job_id)))
        # each once, in order, in the caller's words (not the job folder's file names)
        report["warnings"] = list(dict.fromkeys(
            _callers_words(w, src, job.input_name, dst) for w in said))
        self.store.succeed(job_id, str(dst), report)

    def _waits_out(self, exc: ClusterUnavailable, loss: _Loss) -> bool:
        """Whether a job waits for the cluster to answer again after ``exc``: a loss
        that may mend itself (a scheduler given by address restarted, or without
        workers for a while; not workers that run other code), for up to
        ``settings.scheduler_wait`` seconds from when it was first seen."""
        return (exc.transient and self.settings.scheduler is not None
                and loss.waited() < self.settings.scheduler_wait)

    def _wait_for_cluster(self, job_id: str, loss: _Loss, cancel: threading.Event) -> None:
        """Wait the next back-off of ``loss`` (the job's status says why and how long),
        then let the job try again; Cancelled where it is dismissed or the server stops
        meanwhile."""
        left = self.settings.scheduler_wait - loss.waited()
        delay = max(0.0, min(backoff(loss.tries), left))
        loss.tries += 1
        text = (f"waiting for the Dask cluster ({loss.reason}): try {loss.tries} in "
                f"{delay:.0f} s, the job resumes at its finished tile-stages "
                f"(waited {loss.waited():.0f} of {self.settings.scheduler_wait:g} s)")
        log.warning("job %s: %s", job_id, text)
        self.store.set_message(job_id, text)
        if cancel.wait(delay):
            raise Cancelled("cancelled while waiting for the Dask cluster")

    def _drop_work(self, job: JobRecord) -> None:
        """Free what a finished job no longer needs: its work files and its own link to
        an uploaded input (the result stays), and the job's folder once that leaves it
        empty (a failed job's: it has no result)."""
        folder = self.job_dir(job.id)
        shutil.rmtree(folder / "work", ignore_errors=True)
        if Path(job.input_path).parent == folder:
            Path(job.input_path).unlink(missing_ok=True)
        with contextlib.suppress(OSError):  # not empty: it holds the result
            folder.rmdir()


#: the first wait for a lost cluster, in seconds; each later one twice the last, at most
#: RETRY_MAX_S (and never past ``scheduler_wait``)
RETRY_FIRST_S = 1.0
RETRY_MAX_S = 30.0


def backoff(tries: int) -> float:
    """Seconds to wait before the try after ``tries`` failed ones (0: the first wait)."""
    return min(RETRY_FIRST_S * 2 ** tries, RETRY_MAX_S)


@dataclass
class _Loss:
    """A loss of the cluster that a job waits out: since when (monotonic), the tries
    waited for so far, the reason, and the job's tile-stages seen when it last tried
    (a try that gets further ends this loss: a later one starts its own wait)."""

    since: float
    done: int = 0
    tries: int = 0
    reason: str = ""

    def waited(self) -> float:
        return time.monotonic() - self.since


def _plain(exc: MRPCAError) -> str:
    """A failed run's message on one line, without "kept for a rerun": a failed job's
    files are gone with it (found by review)."""
    return " ".join(str(exc).replace(KEPT, "").split())


class StageTally:
    """The tile-stages one start of a job saw: those it computed, those it reused
    (``seen``: how many reports, every try of the start)."""

    def __init__(self, run: int):
        self.run = run
        self.computed: set[tuple[int, int]] = set()
        self.reused: set[tuple[int, int]] = set()
        self.seen = 0

    def add(self, stage: int, tile: int, reused: bool) -> None:
        (self.reused if reused else self.computed).add((stage, tile))
        if not reused:
            self.seen += 1

    def counts(self, recorded: dict[tuple[int, int], int]) -> tuple[dict[int, int], int]:
        """Tile-stages of this run per start that computed them (this start: what it
        computed; an earlier one: its records of the stages reused now), and how many
        reused stages no earlier start recorded."""
        by_start: dict[int, int] = {}
        unrecorded = 0
        if self.computed:
            by_start[self.run] = len(self.computed)
        for key in self.reused - self.computed:
            run = recorded.get(key)
            if run is None or run >= self.run:
                unrecorded += 1
            else:
                by_start[run] = by_start.get(run, 0) + 1
        return by_start, unrecorded


def _jsonable(obj):
    """``obj`` with numpy scalars made plain and non-finite floats made None (strict
    JSON)."""
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if hasattr(obj, "item") and not isinstance(obj, (str, bytes)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _report(result, counts: tuple[dict[int, int], int]) -> dict:
    """The job's statistics: what :class:`mrpca.worker.FileResult` says, less the
    server's paths, and the run's tile-stages by the start of the job that computed them
    (:meth:`StageTally.counts`)."""
    by_start, unrecorded = counts
    d = result.to_dict()
    for private in ("src", "dst"):
        d.pop(private, None)
    d["tile_stages_by_start"] = {str(k): v for k, v in sorted(by_start.items())}
    d["tile_stages_unrecorded"] = unrecorded
    return _jsonable(d)


def _callers_words(message: str, held: Path, given: str, result: Path) -> str:
    """A warning's or a failure's message in the caller's words: the job's input
    (``held``: the job folder's link to an upload, ``input.laz``, or a data-root file)
    by the name the caller gave it, the result file (``result.laz``, which the caller
    downloads under a name of its own) as "the result"; each wherever the message names
    it, by its path or its name alone (one function for both: a failure once kept the
    link's name where it did not open the message)."""
    # the result's first: an input the caller named like it (result.xyz) stays their name
    for path, words in ((result, "the result"), (held, given)):
        message = message.replace(str(path), words)
        message = re.sub(rf"(?<![\w.]){re.escape(path.name)}(?![\w.])", words, message)
    return message
