"""A Python client of the job server (httpx).

>>> from mrpca.service.client import Client                  # doctest: +SKIP
>>> with Client("http://127.0.0.1:8080", api_key="...") as c:  # doctest: +SKIP
...     job = c.submit("scan.laz", k=30, iterations=4)
...     job.wait(progress=True)
...     job.download("scan-denoised.laz")

Every error the server answers with comes back as the exception of
:mod:`mrpca.service.errors` its type names (``JobFailed``, ``AuthError``,
``NotFound`` ...), or the core's (``InvalidParameters``, ``CorruptInput`` ...): one
tree, rooted at :class:`~mrpca.core.errors.MRPCAError`. A server that cannot be reached
is :class:`~mrpca.service.errors.ServerUnavailable`.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote

import httpx
from mrpca.core.errors import InvalidInput, InvalidParameters
from mrpca.core.io.atomic import AtomicFile

from .errors import (
    JobDismissed,
    JobFailed,
    JobNotFound,
    NotFound,
    ServerUnavailable,
    ServiceError,
    UploadNotFound,
    error_from_problem,
)

__all__ = ["Client", "Job", "JobStatus", "Upload"]

TERMINAL = ("successful", "failed", "dismissed")
_CHUNK = 1 << 20


@dataclass(frozen=True)
class JobStatus:
    """A job's statusInfo (times are ISO 8601 strings, as the server sent them)."""

    id: str
    status: str
    progress: int = 0
    message: str = ""
    created: str | None = None
    started: str | None = None
    finished: str | None = None
    updated: str | None = None
    links: list[dict] = field(default_factory=list, repr=False)

    @classmethod
    def from_doc(cls, doc: dict) -> JobStatus:
        return cls(id=doc["jobID"], status=doc["status"], progress=int(doc.get("progress") or 0),
                   message=doc.get("message") or "", created=doc.get("created"),
                   started=doc.get("started"), finished=doc.get("finished"),
                   updated=doc.get("updated"), links=doc.get("links", []))

    @property
    def done(self) -> bool:
        """True once the job is successful, failed or dismissed."""
        return self.status in TERMINAL


@dataclass(frozen=True)
class Upload:
    """A file uploaded to the server (``href`` goes into an execution request)."""

    id: str
    href: str
    name: str
    size: int
    format: str
    points: int


class Job:
    """A job on the server."""

    def __init__(self, client: Client, job_id: str, last: JobStatus | None = None):
        self.client, self.id, self.last = client, job_id, last

    def __repr__(self) -> str:
        state = f" {self.last.status}" if self.last else ""
        return f"<Job {self.id}{state}>"

    def _path(self, tail: str = "") -> str:
        return f"/jobs/{_segment(self.id, JobNotFound, 'job')}{tail}"

    def status(self) -> JobStatus:
        """The job's current statusInfo."""
        self.last = JobStatus.from_doc(self.client._json("GET", self._path()))
        return self.last

    def wait(self, progress: bool = False, poll: float = 0.5,
             timeout: float | None = None) -> JobStatus:
        """Poll until the job finishes; return its status when successful.

        Parameters
        ----------
        progress : bool
            draw a progress bar on stderr.
        poll : float
            seconds between polls.
        timeout : float, optional
            give up after this many seconds (raises ``TimeoutError``).

        Raises
        ------
        JobFailed
            the job failed (the message is the server's reason).
        JobDismissed
            the job was dismissed.
        """
        from .cli.progress import ProgressBar

        bar = ProgressBar("%") if progress else None
        t0 = time.monotonic()
        try:
            while True:
                st = self.status()
                if bar is not None:
                    bar.update(st.progress, 100, st.status if st.done else st.message)
                if st.done:
                    break
                if timeout is not None and time.monotonic() - t0 > timeout:
                    raise TimeoutError(f"job {self.id} is still {st.status} after {timeout} s")
                time.sleep(poll)
        finally:
            if bar is not None:
                bar.close()
        if st.status == "failed":
            raise JobFailed(f"job {self.id} failed: {st.message.removeprefix('failed: ')}")
        if st.status == "dismissed":
            raise JobDismissed(f"job {self.id} was dismissed")
        return st

    def download(self, dest: str | os.PathLike) -> Path:
        """Stream the denoised cloud to ``dest`` (written to a temporary name, then
        renamed); return its path."""
        dest = Path(dest)
        with self.client._stream("GET", self._path("/results/cloud")) as r:
            _check_extension(dest, r.headers.get("content-disposition", ""))
            out = AtomicFile(dest)  # the writers' all-or-nothing file: "cannot write ..."
            try:
                with open(out.path, "wb") as f:
                    for block in r.iter_bytes(_CHUNK):
                        f.write(block)
                out.commit()
            finally:
                out.discard()
        return dest

    def report(self) -> dict[str, Any]:
        """The run's statistics (per iteration, tiles, tile-stages reused)."""
        return self.client._json("GET", self._path("/results/report"))

    def dismiss(self) -> JobStatus:
        """Dismiss the job: a running one is cancelled, its files removed."""
        self.last = JobStatus.from_doc(self.client._json("DELETE", self._path()))
        return self.last


class Client:
    """A connection to a job server.

    Parameters
    ----------
    url : str
        the server's base URL (``http://host:port``).
    api_key : str, optional
        sent as ``Authorization: Bearer <key>``.
    timeout : float
        seconds for each request (uploads and downloads: between two chunks).
    """

    def __init__(self, url: str, api_key: str | None = None, timeout: float = 30.0):
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise InvalidParameters(f"the timeout must be a positive number of seconds, got "
                                    f"{timeout!r}")
        self.url = url.rstrip("/")
        headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- transport ------------------------------------------------------------------------
    def _send(self, method: str, path: str, **kw) -> httpx.Response:
        try:
            r = self._http.request(method, path, **kw)
        except httpx.TransportError as exc:
            raise ServerUnavailable(f"cannot reach {self.url}: {exc}") from None
        _raise_for(r)
        return r

    def _json(self, method: str, path: str, **kw) -> Any:
        return self._send(method, path, **kw).json()

    @contextlib.contextmanager
    def _stream(self, method: str, path: str) -> Iterator[httpx.Response]:
        try:
            with self._http.stream(method, path) as r:
                if r.status_code >= 300:
                    r.read()
                    _raise_for(r)
                yield r
        except httpx.TransportError as exc:
            raise ServerUnavailable(f"cannot reach {self.url}: {exc}") from None

    # -- the API --------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """``GET /healthz``."""
        return self._json("GET", "/healthz")

    def process(self) -> dict[str, Any]:
        """The ``mrpca`` process description (every input, its range and default)."""
        return self._json("GET", "/processes/mrpca")

    def upload(self, path: str | os.PathLike) -> Upload:
        """Stream a local point-cloud file to the server (checked there)."""
        path = Path(path)
        try:
            f = open(path, "rb")  # noqa: SIM115 (closed below)
        except OSError as exc:
            raise InvalidInput(f"{path}: cannot be read ({exc.strerror or exc})") from None
        with f:
            doc = self._json("POST", "/uploads", params={"filename": path.name}, content=f,
                             headers={"Content-Type": "application/octet-stream"})
        return Upload(**{k: doc[k] for k in Upload.__dataclass_fields__})

    def delete_upload(self, upload: Upload | str) -> None:
        """Delete an upload (jobs made from it keep their input)."""
        uid = upload.id if isinstance(upload, Upload) else upload
        self._send("DELETE", f"/uploads/{_segment(uid, UploadNotFound, 'upload')}")

    def submit(self, source: Upload | str | os.PathLike, *, on_server: bool = False,
               **inputs: Any) -> Job:
        """Start a job on ``source`` with ``inputs`` (MRPCA parameters by name, and the
        output options ``format``, ``normals``, ``outlier_score``, ``orient``,
        ``viewpoint``, ``preset``).

        ``source`` is an :class:`Upload`, a local file (uploaded, then its upload
        deleted: the job keeps its own copy), or with ``on_server=True`` a path under
        the server's data root.
        """
        temporary = None
        if isinstance(source, Upload):
            href = source.href
        elif on_server:
            href = str(source)
        else:
            temporary = self.upload(source)
            href = temporary.href
        body = {"inputs": {"cloud": {"href": href},
                           **{k: v for k, v in inputs.items() if v is not None}}}
        try:
            doc = self._json("POST", "/processes/mrpca/execution", json=body)
        finally:
            if temporary is not None:
                self.delete_upload(temporary)
        st = JobStatus.from_doc(doc)
        return Job(self, st.id, st)

    def job(self, job_id: str) -> Job:
        """The job of this ID (raises JobNotFound when it is not the caller's)."""
        job = Job(self, job_id)
        job.status()
        return job

    def jobs(self, status: str | None = None, limit: int = 100) -> list[Job]:
        """The caller's jobs, newest first (each with its last status)."""
        params: dict[str, Any] = {"limit": limit}
        if status:
            params["status"] = status
        doc = self._json("GET", "/jobs", params=params)
        return [Job(self, d["jobID"], JobStatus.from_doc(d)) for d in doc["jobs"]]


def _check_extension(dest: Path, disposition: str) -> None:
    """Refuse to write a cloud under an extension of another format (the server sends
    the job's own file name, whose extension is the format it wrote)."""
    sent = re.search(r'filename="([^"]*)"', disposition)
    ext = Path(sent.group(1)).suffix.lower() if sent else ""
    same = {".xyz": ".txt", ".txt": ".xyz"}
    mine = dest.suffix.lower()
    if ext and mine != ext and same.get(mine) != ext:
        raise InvalidInput(f"{dest}: the job wrote a {ext[1:]} cloud; give the output the "
                           f"extension {ext} (the server converts nothing after the run)")


def _segment(ident: str, missing: type[NotFound], what: str) -> str:
    """``ident`` as one path segment of a URL: every reserved character escaped, so an ID
    such as ``../uploads/x`` names no other route; an empty one names no job at all."""
    ident = str(ident)
    if not ident:
        raise missing(f"no {what} has an empty ID")
    seg = quote(ident, safe="")
    return seg.replace(".", "%2E") if set(ident) == {"."} else seg


def _raise_for(r: httpx.Response) -> None:
    if r.status_code < 300:
        return
    if r.status_code < 400:  # the API answers no request with a redirect
        raise ServiceError(f"unexpected answer {r.status_code} from the server for "
                           f"{r.request.method} {r.request.url.path}")
    try:
        doc = r.json()
    except ValueError:
        doc = {"detail": r.text[:200]}
    raise error_from_problem(r.status_code, doc)
