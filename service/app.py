"""The FastAPI application: OGC API - Processes routes over the job store and runner.

:func:`create_app` checks the settings (the auth rule, the data root) at once, so a
server that must not start never starts; its lifespan locks the data directory (one
server each: :func:`hold_data_dir`), opens the store, connects to the
Dask scheduler (or starts an embedded ``LocalCluster``, closed at shutdown), and
resumes the jobs a stop left unfinished.

Every error a client can cause is a JSON exception ``{type, title, status, detail}``
with a 4xx status: the service's own errors and the core's through one table
(:mod:`.errors`), FastAPI's validation errors (400 for a body that is not JSON, 422
for one of the wrong shape, 415 for a body that is not JSON at all), unknown routes
(404) and methods (405). A path with an escaped slash (``%2F``) is a 404 before any
route sees it: Starlette routes on the decoded path, where ``/jobs/J%2Fresults`` would
be ``/jobs/J/results``, another route.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import re
import shutil
import socket
import threading
import time
from collections.abc import Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote, unquote, urlencode

from fastapi import Depends, FastAPI, Query, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, StreamingResponse
from mrpca.core.errors import InvalidParameters, MRPCAError
from mrpca.core.io import make_folder
from mrpca.worker.storage import lock_file
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException as StarletteHTTPException

from .auth import Auth
from .errors import (
    ERRORS,
    BadRequest,
    JobDismissed,
    JobFailed,
    JobNotFound,
    MethodNotAllowed,
    NotFound,
    ProcessNotFound,
    ResultNotReady,
    ServiceError,
    UnsupportedMediaType,
    UploadNotFound,
    problem_of,
    shown,
)
from .inputs import formats, media_type, safe_name
from .jobs import ExecuteRequest, create_job
from .ogc import (
    CONFORMANCE,
    PROCESS_ID,
    Conformance,
    ExceptionDoc,
    Health,
    JobList,
    LandingPage,
    Link,
    ProcessDescription,
    ProcessList,
    StatusInfo,
    UploadInfo,
    UploadList,
    landing,
    process_description,
    process_summary,
    status_info,
    upload_info,
)
from .runner import JobRunner, backoff
from .settings import Settings
from .store import STATES, JobRecord, JobStore, UploadRecord
from .uploads import receive_upload, remove_upload

__all__ = ["Service", "create_app"]

log = logging.getLogger("mrpca.service")

_CHUNK = 1 << 20


@dataclass
class Service:
    """What the routes share: settings, auth, the store, the runner and its client."""

    settings: Settings
    auth: Auth
    store: JobStore | None = None
    runner: JobRunner | None = None
    client: Any = None
    _stack: contextlib.ExitStack = field(default_factory=contextlib.ExitStack)
    _connecting: threading.Lock = field(default_factory=threading.Lock)
    _closed: bool = False
    #: after a failed try to connect again: (monotonic time of the next, tries, why)
    _backoff: tuple[float, int, str] | None = None

    def live_client(self):
        """The Dask client, connected again where it closed itself after losing the
        scheduler given by address (found by a user test: every later job failed, and
        /healthz said ok with 0 workers, until the server was restarted);
        ClusterUnavailable (transient) while the scheduler does not answer. After a
        failed try the next waits 1 s, then twice as long each time up to 30 s
        (:data:`~mrpca.service.runner.RETRY_MAX_S`): meanwhile a call is answered at
        once, not after another connect timeout with every other caller queued behind
        it."""
        from mrpca.worker import ClusterUnavailable
        from mrpca.worker.cluster import client_status, connect

        with self._connecting:
            c = self.client
            status = client_status(c)
            if self._closed or self.settings.scheduler is None or status is None:
                return c
            now = time.monotonic()
            if self._backoff is not None and now < self._backoff[0]:
                raise ClusterUnavailable(f"{self._backoff[2]}; the next try to connect is "
                                         f"in {math.ceil(self._backoff[0] - now)} s",
                                         transient=True)
            log.warning("the Dask client is %s (its scheduler was lost): connecting to "
                        "%s again", status, self.settings.scheduler)
            try:
                self.client = self._stack.enter_context(
                    connect(self.settings.scheduler, set_as_default=True))
            except ClusterUnavailable as exc:
                tries = self._backoff[1] if self._backoff else 0
                self._backoff = (time.monotonic() + backoff(tries), tries + 1, str(exc))
                raise
            self._backoff = None
            return self.client

    def start(self) -> None:
        """Open the store, connect the cluster, resume unfinished jobs (once)."""
        if self.runner is not None:
            return
        s = self.settings
        data = Path(s.data_dir)
        # the folders (nearest first) and files this start makes
        dirs = [d for d in (data, *data.parents) if not (d.exists() or d.is_symlink())]
        db = data / "jobs.sqlite"
        made = [] if db.exists() or db.is_symlink() else \
            [f for f in (db, db.with_name(db.name + "-wal"), db.with_name(db.name + "-shm"))
             if not (f.exists() or f.is_symlink())]
        lock = data / LOCK_NAME
        if not (lock.exists() or lock.is_symlink()):
            made.append(lock)
        make_folder(data, "--data-dir")
        # first, so that it is released last, and before the store and the cluster: a
        # second server refused here touches no job and starts no worker
        self._stack.enter_context(hold_data_dir(data))
        self.store = JobStore(db)
        self._stack.callback(self.store.close)
        try:
            self.client = self._stack.enter_context(_dask_client(s))
        except BaseException:
            self._stack.close()
            # a start that cannot connect leaves the data dir as it found it
            with contextlib.suppress(OSError):
                for f in made:
                    f.unlink(missing_ok=True)
                for d in dirs:
                    d.rmdir()
            raise
        self._drop_orphan_uploads()
        self.runner = JobRunner(self.store, s, self.client, live_client=self.live_client)
        self._stack.callback(self.runner.close)
        self.runner.resume()

    def _drop_orphan_uploads(self) -> None:
        """Remove what ``<data_dir>/uploads`` holds that no upload record owns: the
        partial file of an upload a stop cut off (an upload is recorded only once its
        file is whole and checked)."""
        folder = Path(self.settings.data_dir) / "uploads"
        if not folder.is_dir():
            return
        known = self.store.upload_ids()
        orphans = sorted(p for p in folder.iterdir() if p.name not in known)
        for p in orphans:
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    p.unlink()
        if orphans:
            names = ", ".join(p.name for p in orphans[:5]) + (", ..." if len(orphans) > 5
                                                            else "")
            log.info("removed %d upload folder(s) that no upload owns (cut off by a stop "
                     "of the server): %s", len(orphans), names)

    def close(self) -> None:
        with self._connecting:  # no client connected again after this (found by review)
            self._closed = True
        self._stack.close()


#: the file in the data directory that a server holds locked while it runs
LOCK_NAME = "server.lock"


@contextlib.contextmanager
def hold_data_dir(data: Path) -> Iterator[None]:
    """Hold ``<data>/server.lock`` (an exclusive flock) for the block: one data directory
    belongs to one server. A second server on it would resume the first one's running
    jobs (the store says ``running`` for both), fail them on their locked work folders
    and lose the results the first one goes on to write. InvalidParameters (the exit
    status of the other refusals to start) when another process holds it; where the
    file system has no locks (as :meth:`mrpca.worker.storage.RunDir.locked`) the block
    runs unlocked, with a warning. The holder's process ID and host are written in the
    file, for the refusal to name."""
    try:
        fd = lock_file(data / LOCK_NAME, f"--data-dir {data}", "run one server on it: a "
                       "second one would take over this one's running jobs")
    except BlockingIOError:
        with open(data / LOCK_NAME, "rb") as f:
            holder = " ".join(f.read(200).decode("utf-8", "replace").split())
        raise InvalidParameters(
            f"cannot serve from --data-dir {data}: another mrpca serve"
            f"{f' ({holder})' if holder else ''} is using it, and one data directory "
            f"belongs to one server: stop that one, or give another --data-dir "
            f"(MRPCA_DATA_DIR)") from None
    if fd is None:  # no file locks there
        yield
        return
    try:
        with contextlib.suppress(OSError):  # only what the refusal names
            os.ftruncate(fd, 0)
            os.write(fd, f"pid {os.getpid()} on {socket.gethostname()}\n".encode())
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def _in_own_thread(factory) -> Iterator[Any]:
    """Enter ``factory()`` and exit it in one dedicated thread: a ``distributed.Client``
    used as a context manager restores a context variable on exit, which must happen in
    the context it was set in, whichever threads start and stop the service."""
    ready, stop = threading.Event(), threading.Event()
    box: dict[str, Any] = {}

    def hold() -> None:
        try:
            with factory() as value:
                box["value"] = value
                ready.set()
                stop.wait()
        except BaseException as exc:  # reported to the starter, or logged at the stop
            box["error"] = exc
            if ready.is_set():
                log.warning("closing the cluster: %s", exc)
            ready.set()

    t = threading.Thread(target=hold, name="mrpca-cluster", daemon=True)
    t.start()
    ready.wait()
    if "error" in box:
        raise box["error"]
    try:
        yield box["value"]
    finally:
        stop.set()
        t.join()


def _dask_client(s: Settings):
    """The service's one Dask client: connected to ``s.scheduler``, or on an embedded
    LocalCluster of ``s.workers`` processes."""
    from mrpca.worker.cluster import connect, local_client

    if s.scheduler is not None:
        # the process's default client, as the embedded cluster's is (local_client)
        return connect(s.scheduler, set_as_default=True)
    return _in_own_thread(lambda: local_client(s.workers))


# -- errors -----------------------------------------------------------------------------

def _problem(exc: MRPCAError) -> JSONResponse:
    doc = problem_of(exc)
    headers = {"WWW-Authenticate": "Bearer"} if doc["status"] == 401 else None
    return JSONResponse(doc, status_code=doc["status"], headers=headers)


def _validation_message(exc: RequestValidationError) -> str:
    parts = []
    for e in exc.errors():
        loc = ".".join(str(p) for p in e.get("loc", ()) if p != "body")
        parts.append(f"{loc}: {e.get('msg', 'invalid')}" if loc else e.get("msg", "invalid"))
    return "; ".join(parts) or "the request is not valid"


def _is_json(request: Request) -> bool:
    ctype = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    return ctype == "application/json" or ctype.endswith("+json")


#: what a path with an escaped slash under each collection is not found as
_COLLECTIONS = {"jobs": (JobNotFound, "job"), "uploads": (UploadNotFound, "upload"),
                "processes": (ProcessNotFound, "process")}


class _NoEscapedSlash:
    """ASGI middleware: a request whose path holds ``%2F`` (an escaped ``/``) is a 404
    problem document naming the ID as sent: no ID (``J%2Fresults%2Freport``) reaches
    another route through the decoded path the router sees."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        raw = scope.get("raw_path") if scope["type"] == "http" else None
        if raw and b"%2f" in raw.lower():
            text = raw.decode("latin-1")
            parts = text.lstrip("/").split("/")
            kind = _COLLECTIONS.get(parts[0]) if len(parts) > 1 else None
            if kind is not None:
                err: MRPCAError = kind[0](f"no {kind[1]} {shown(unquote(parts[1]))}")
            else:
                err = NotFound(f"no route {shown(unquote(text))}")
            await _problem(err)(scope, receive, send)
            return
        await self.app(scope, receive, send)


def _install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(MRPCAError)
    async def mrpca_error(request: Request, exc: MRPCAError) -> JSONResponse:
        return _problem(exc)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> JSONResponse:
        if any(e.get("type") == "json_invalid" for e in exc.errors()):
            return _problem(BadRequest(f"the body is not valid JSON: "
                                       f"{_validation_message(exc)}"))
        if request.method in ("POST", "PUT") and not _is_json(request):
            return _problem(UnsupportedMediaType(
                "the body must be JSON (Content-Type: application/json)"))
        if any(e.get("type") == "missing" and tuple(e.get("loc", ())) == ("body",)
               for e in exc.errors()):
            return _problem(BadRequest("the body is empty: it must be a JSON execution "
                                       "request, {\"inputs\": {\"cloud\": {\"href\": ...}}}"))
        return _problem(InvalidParameters(_validation_message(exc)))

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        if exc.status_code == 404:
            return _problem(NotFound(f"no route {shown(request.url.path)}"))
        if exc.status_code == 405:
            return _problem(MethodNotAllowed(f"{request.method} is not allowed on "
                                             f"{shown(request.url.path)}"))
        kind = next((k for k in ERRORS if k.status == exc.status_code), None)
        err = kind.error(str(exc.detail)) if kind else ServiceError(str(exc.detail))
        doc = problem_of(err) | {"status": exc.status_code}
        return JSONResponse(doc, status_code=exc.status_code)

    @app.exception_handler(Exception)
    async def unexpected(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error on %s %s", request.method, request.url.path)
        return JSONResponse({"type": "urn:mrpca:error:internal", "title": "Internal error",
                             "status": 500, "detail": "internal error (see the server's "
                                                      "log)"}, status_code=500)


def _errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for the error statuses a route may answer."""
    out: dict[int | str, dict[str, Any]] = {
        c: {"model": ExceptionDoc, "description": next(k.title for k in ERRORS
                                                       if k.status == c)}
        for c in codes}
    out["4XX"] = {"model": ExceptionDoc, "description": "any other client error"}
    return out


# -- the application --------------------------------------------------------------------

def _base(request: Request) -> str:
    return str(request.base_url)


def _owner(request: Request) -> str:
    return request.app.state.service.auth.owner(request)


# module-level: the routes' annotations are resolved in this module's namespace
Owner = Annotated[str, Depends(_owner)]
Base = Annotated[str, Depends(_base)]


def create_app(settings: Settings) -> FastAPI:
    """The job server's application for ``settings`` (checked now: InvalidParameters
    says what is wrong)."""
    svc = Service(settings=settings, auth=Auth(settings.check()))

    @asynccontextmanager
    async def lifespan(app: FastAPI):
        await run_in_threadpool(svc.start)
        try:
            yield
        finally:
            await run_in_threadpool(svc.close)

    app = FastAPI(title="mrpca job server", version="1.0.0", lifespan=lifespan,
                  description="OGC API - Processes - Part 1 (1.0) for Moving Robust PCA "
                              "point-cloud denoising. Job routes need an API key "
                              "(Authorization: Bearer KEY or X-API-Key) when the server "
                              "has keys.")
    app.state.service = svc
    app.add_middleware(_NoEscapedSlash)
    _install_error_handlers(app)

    def own_job(job_id: str, who: str) -> JobRecord:
        job = svc.store.get_job(job_id, owner=who)
        if job is None:
            raise JobNotFound(f"no job {shown(job_id)}")
        return job

    def own_upload(upload_id: str, who: str) -> UploadRecord:
        up = svc.store.get_upload(upload_id, who)
        if up is None:
            raise UploadNotFound(f"no upload {shown(upload_id)}")
        return up

    def check_process(process_id: str) -> None:
        if process_id != PROCESS_ID:
            raise ProcessNotFound(f"no process {shown(process_id)}; this server has {PROCESS_ID}")

    @app.get("/", response_model=LandingPage, tags=["discovery"])
    def landing_page(b: Base) -> LandingPage:
        """Landing page: links to the API description, conformance, processes, jobs."""
        return landing(b)

    @app.get("/conformance", response_model=Conformance, tags=["discovery"])
    def conformance() -> Conformance:
        """The OGC conformance classes this server implements."""
        return Conformance(conformsTo=list(CONFORMANCE))

    @app.get("/healthz", response_model=Health, tags=["discovery"])
    def healthz() -> Health:
        """Liveness: the store answers and the cluster's worker count."""
        svc.store.unfinished()
        client = svc.live_client()
        status = getattr(client, "status", "running")
        if status != "running":  # a client trying to get its lost scheduler back
            from mrpca.worker import ClusterUnavailable

            raise ClusterUnavailable(f"the Dask client is {status}: the connection to its "
                                     f"scheduler was lost", transient=True)
        workers = len(client.scheduler_info().get("workers", {}))
        return Health(status="ok", workers=workers)

    @app.get("/processes", response_model=ProcessList, tags=["processes"])
    def processes(b: Base) -> ProcessList:
        """The processes offered (one: mrpca)."""
        return ProcessList(processes=[process_summary(b)],
                           links=[Link(href=b.rstrip("/") + "/processes", rel="self",
                                       type="application/json")])

    @app.get("/processes/{processID}", response_model=ProcessDescription,
             responses=_errors(404), tags=["processes"])
    def process(processID: str, b: Base) -> ProcessDescription:
        """The process description: every input with its type, range, default and the
        paper's symbol; both outputs."""
        check_process(processID)
        return process_description(b)

    @app.post("/processes/{processID}/execution", status_code=201, response_model=StatusInfo,
              response_model_exclude_none=True,
              responses=_errors(400, 401, 403, 404, 415, 422), tags=["processes"])
    def execute(processID: str, body: ExecuteRequest, who: Owner, b: Base,
                response: Response) -> StatusInfo:
        """Run the process asynchronously: 201 and ``Location: /jobs/{jobID}``. The
        cloud, the parameters and the output options are checked first (415 for an
        unknown format, 422 for an unreadable cloud or invalid parameters, 403 for a
        path outside the data root)."""
        check_process(processID)
        job = create_job(body, who, svc.store, svc.runner, svc.settings)
        response.headers["Location"] = b.rstrip("/") + f"/jobs/{job.id}"
        return status_info(b, job)

    @app.get("/jobs", response_model=JobList, response_model_exclude_none=True,
             responses=_errors(401), tags=["jobs"])
    def jobs(request: Request, who: Owner, b: Base,
             status: Annotated[list[str] | None, Query(description="keep these states")]
             = None,
             limit: Annotated[int, Query(ge=1, le=1000)] = 100,
             offset: Annotated[int, Query(ge=0, le=10**9)] = 0) -> JobList:
        """The caller's jobs, newest first."""
        states = tuple(status or ())
        bad = [s for s in states if s not in STATES]
        if bad:
            raise InvalidParameters(f"status must be among {', '.join(STATES)}, got "
                                    f"{', '.join(map(repr, bad))}")
        found, total = svc.store.list_jobs(who, states=states, limit=limit, offset=offset)
        root = b.rstrip("/") + "/jobs"
        query = request.url.query
        # every parameter of the request (the status filter ...) stays in each link
        kept = [(k, v) for k, v in request.query_params.multi_items()
                if k not in ("limit", "offset")]

        def page(at: int) -> str:
            return f"{root}?{urlencode([*kept, ('limit', limit), ('offset', at)])}"

        links = [Link(href=f"{root}?{query}" if query else root, rel="self",
                      type="application/json")]
        if offset + len(found) < total:
            links.append(Link(href=page(offset + limit), rel="next", type="application/json"))
        if offset > 0:
            # past the end, the last page of this paging that has jobs (or the first),
            # not the page before, which would be empty too
            back = 1 if offset < total else (offset - total) // limit + 1
            links.append(Link(href=page(max(0, offset - back * limit)), rel="prev",
                              type="application/json"))
        return JobList(jobs=[status_info(b, j) for j in found], links=links,
                       numberMatched=total)

    @app.get("/jobs/{jobID}", response_model=StatusInfo, response_model_exclude_none=True,
             responses=_errors(401, 404), tags=["jobs"])
    def job_status(jobID: str, who: Owner, b: Base) -> StatusInfo:
        """A job's statusInfo: status, message, progress 0-100, timings, links."""
        return status_info(b, own_job(jobID, who))

    @app.delete("/jobs/{jobID}", response_model=StatusInfo, response_model_exclude_none=True,
                responses=_errors(401, 404), tags=["jobs"])
    def dismiss(jobID: str, who: Owner, b: Base) -> StatusInfo:
        """Dismiss a job: a running one is cancelled (its Dask tasks stop); its files are
        removed."""
        own_job(jobID, who)
        svc.runner.dismiss(jobID)
        return status_info(b, own_job(jobID, who))

    def finished(jobID: str, who: str) -> JobRecord:
        job = own_job(jobID, who)
        name = shown(job.id)
        if job.state == "failed":
            raise JobFailed(f"job {name} failed: {job.error}")
        if job.state == "dismissed":
            raise JobDismissed(f"job {name} was dismissed: its results were removed")
        if job.state != "successful" or not job.result_path:
            raise ResultNotReady(f"job {name} is {job.state}: its results are not ready")
        return job

    def stream_cloud(job: JobRecord) -> StreamingResponse:
        try:  # an open file stays readable even if a dismiss removes it meanwhile
            f = open(job.result_path, "rb")  # noqa: SIM115 (closed by the generator)
        except OSError:
            raise JobDismissed(f"job {shown(job.id)}: its results were removed") from None
        size = os.fstat(f.fileno()).st_size

        def chunks():
            with f:
                while block := f.read(_CHUNK):
                    yield block

        fmt = job.options["format"]
        name = f"{Path(job.input_name).stem}-denoised.{fmt}"
        # a header is Latin-1 and a quoted string ends at '"': the name as ASCII letters,
        # digits and ._- (an upload's name keeps letters of any script), and where that
        # changes it, the name itself in RFC 6266's filename* (été-denoised.xyz, 雪.laz)
        plain = re.sub(r"[^A-Za-z0-9._-]", "_", safe_name(name))
        disposition = f'attachment; filename="{plain}"'
        if plain != name:
            disposition += f"; filename*=UTF-8''{quote(name, safe='')}"
        headers = {"Content-Disposition": disposition,
                   "Link": f'</jobs/{job.id}/results/report>; rel="describedby"',
                   "Content-Length": str(size)}
        return StreamingResponse(chunks(), media_type=media_type(fmt), headers=headers)

    cloud_types = {media_type(f): {"schema": {"type": "string", "format": "binary"}}
                   for f in formats()}
    results_doc = {"application/json": {"schema": {"type": "object"}}}

    @app.get("/jobs/{jobID}/results", responses={
        200: {"description": "the denoised cloud (or, for response 'document', a JSON "
                             "document of both outputs)",
              "content": {**cloud_types, **results_doc}}, **_errors(401, 404, 409)},
        response_class=Response, tags=["jobs"])
    def results(jobID: str, who: Owner, b: Base) -> Response:
        """The denoised cloud, streamed, in the input's format unless the request chose
        another; its statistics are at ``results/report``."""
        job = finished(jobID, who)
        if job.options.get("response") == "document":
            root = b.rstrip("/") + f"/jobs/{jobID}/results"
            return JSONResponse({
                "cloud": {"href": root + "/cloud", "type": media_type(job.options["format"])},
                "report": {"value": job.report, "mediaType": "application/json"}})
        return stream_cloud(job)

    @app.get("/jobs/{jobID}/results/cloud", responses={
        200: {"description": "the denoised cloud", "content": cloud_types},
        **_errors(401, 404, 409)}, response_class=Response, tags=["jobs"])
    def result_cloud(jobID: str, who: Owner) -> Response:
        """The denoised cloud, streamed."""
        return stream_cloud(finished(jobID, who))

    @app.get("/jobs/{jobID}/results/report", response_model=dict[str, Any],
             responses=_errors(401, 404, 409), tags=["jobs"])
    def result_report(jobID: str, who: Owner) -> dict[str, Any]:
        """Statistics of the run: per-iteration figures, tiles, tile-stages reused."""
        return finished(jobID, who).report or {}

    @app.post("/uploads", status_code=201, response_model=UploadInfo,
              responses=_errors(400, 401, 413, 415, 422), tags=["uploads"],
              openapi_extra={"requestBody": {"required": True, "content": {
                  t: {"schema": {"type": "string", "format": "binary"}}
                  for t in ("application/octet-stream", *cloud_types)}}})
    async def upload(request: Request, who: Owner, b: Base, response: Response,
                     filename: Annotated[str | None, Query(
                         description="the file's name; its extension gives the format")]
                     = None) -> UploadInfo:
        """Upload a cloud (the body is the file), streamed to disk and checked; give the
        returned ``href`` as ``inputs.cloud.href``."""
        up = await receive_upload(request, who, svc.settings, svc.store)
        response.headers["Location"] = b.rstrip("/") + f"/uploads/{up.id}"
        return upload_info(up)

    @app.get("/uploads", response_model=UploadList, responses=_errors(401),
             tags=["uploads"])
    def list_uploads(who: Owner) -> UploadList:
        """The caller's uploads, newest first (one a timed-out upload left among them)."""
        return UploadList(uploads=[upload_info(u) for u in svc.store.list_uploads(who)])

    @app.get("/uploads/{uploadID}", response_model=UploadInfo,
             responses=_errors(401, 404), tags=["uploads"])
    def get_upload(uploadID: str, who: Owner) -> UploadInfo:
        """An upload's size, format and point count."""
        return upload_info(own_upload(uploadID, who))

    @app.delete("/uploads/{uploadID}", status_code=204, response_class=Response,
                responses=_errors(401, 404), tags=["uploads"])
    def delete_upload(uploadID: str, who: Owner) -> Response:
        """Delete an upload (jobs made from it keep their input)."""
        remove_upload(own_upload(uploadID, who), svc.store)
        return Response(status_code=204)

    return app

