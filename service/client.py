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
is :class:`~mrpca.service.errors.ServerUnavailable`; an answer that is not what an mrpca
server sends (not JSON, missing fields) is :class:`~mrpca.service.errors.InvalidResponse`;
a URL without http(s)://, an API key with a control character and the like are
``InvalidParameters`` before anything is sent.
"""

from __future__ import annotations

import contextlib
import email.message
import math
import os
import re
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import quote, urlsplit

import httpx
from mrpca.core.errors import InvalidInput, InvalidParameters, MRPCAError
from mrpca.core.io import check_output
from mrpca.core.io.atomic import AtomicFile

from .errors import (
    InvalidResponse,
    JobDismissed,
    JobFailed,
    JobNotFound,
    JobTimeout,
    NotFound,
    ServerUnavailable,
    ServiceError,
    UploadNotFound,
    error_from_problem,
    shown,
)

__all__ = ["Client", "Job", "JobPage", "JobStatus", "Upload"]

STATES = ("accepted", "running", "successful", "failed", "dismissed")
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
    def from_doc(cls, doc: Any) -> JobStatus:
        """The status of an OGC statusInfo document; InvalidResponse when ``doc`` is not
        one (no ``jobID``, an unknown ``status``, a ``progress`` that is not 0-100 ...)."""
        if not isinstance(doc, dict):
            raise _malformed(f"a statusInfo must be a JSON object, got {_kind(doc)}")
        job_id, status = doc.get("jobID"), doc.get("status")
        if not isinstance(job_id, str) or not job_id:
            raise _malformed(f"a statusInfo needs a jobID string, got {shown(repr(job_id))}")
        if status not in STATES:
            raise _malformed(f"statusInfo status must be one of {', '.join(STATES)}, got "
                             f"{shown(repr(status))}")
        progress = doc.get("progress")
        if progress is None:
            progress = 0
        elif isinstance(progress, float) and progress.is_integer():
            progress = int(progress)
        if isinstance(progress, bool) or not isinstance(progress, int) or \
                not 0 <= progress <= 100:
            raise _malformed(f"statusInfo progress must be an integer 0-100, got "
                             f"{shown(repr(progress))}")
        text = {k: doc.get(k) for k in ("message", "created", "started", "finished",
                                        "updated")}
        for k, v in text.items():
            if v is not None and not isinstance(v, str):
                raise _malformed(f"statusInfo {k} must be a string, got {shown(repr(v))}")
        links = doc.get("links") or []
        if not isinstance(links, list):
            raise _malformed(f"statusInfo links must be a list, got {_kind(links)}")
        return cls(id=job_id, status=status, progress=progress,
                   message=text["message"] or "", created=text["created"],
                   started=text["started"], finished=text["finished"],
                   updated=text["updated"], links=links)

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

    @classmethod
    def from_doc(cls, doc: Any) -> Upload:
        """The upload of a ``POST /uploads`` answer; InvalidResponse when it is not one."""
        types = {"id": str, "href": str, "name": str, "size": int, "format": str,
                 "points": int}
        if not isinstance(doc, dict):
            raise _malformed(f"an upload must be a JSON object, got {_kind(doc)}")
        for k, t in types.items():
            if not isinstance(doc.get(k), t) or isinstance(doc.get(k), bool):
                raise _malformed(f"an upload needs {k} ({t.__name__}), got "
                                 f"{shown(repr(doc.get(k)))}")
        return cls(**{k: doc[k] for k in types})


class JobPage(list):
    """One page of :meth:`Client.jobs`: a list of :class:`Job`, with ``total`` (how many
    jobs match on the server: more than ``offset + len(page)`` means more pages) and the
    ``offset`` it starts at."""

    def __init__(self, jobs: list[Job], total: int, offset: int):
        super().__init__(jobs)
        self.total, self.offset = total, offset

    @property
    def more(self) -> bool:
        """Whether the server has jobs after this page."""
        return self.offset + len(self) < self.total


def _kind(value: Any) -> str:
    return {dict: "an object", list: "a list", str: "a string"}.get(
        type(value), type(value).__name__)


def _malformed(reason: str) -> InvalidResponse:
    return InvalidResponse(f"the server's answer is not what an mrpca server sends: {reason}")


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
        self.last = self.client._json("GET", self._path(), parse=JobStatus.from_doc)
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
            give up after this many seconds (raises :class:`JobTimeout`, a
            ``TimeoutError`` too).

        Raises
        ------
        JobFailed
            the job failed (the message is the server's reason).
        JobDismissed
            the job was dismissed.
        JobTimeout
            ``timeout`` seconds passed first (the job goes on).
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
                    raise JobTimeout(f"job {self.id} is still {st.status} after {timeout} s")
                time.sleep(poll)
        finally:
            if bar is not None:
                bar.close()
        if st.status == "failed":
            raise JobFailed(f"job {self.id} failed: {st.message.removeprefix('failed: ')}")
        if st.status == "dismissed":
            raise JobDismissed(f"job {self.id} was dismissed")
        return st

    def download(self, dest: str | os.PathLike, *, wait: bool = False,
                 timeout: float | None = None) -> Path:
        """Stream the denoised cloud to ``dest`` (written to a temporary name, then
        renamed); return its path. With ``wait``, wait for the job first (:meth:`wait`,
        ``timeout``), once ``dest`` is known to be writable."""
        dest = Path(dest)
        if dest.is_dir():  # as the writers say it (check_output)
            raise MRPCAError(f"cannot write {dest}: it is a folder; give a file name in it, "
                             "with the extension of the format the job writes")
        check_output(dest)  # a missing folder, a format mrpca cannot write: before asking
        if wait:
            self.wait(timeout=timeout)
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
        return self.client._json("GET", self._path("/results/report"), parse=_object)

    def dismiss(self) -> JobStatus:
        """Dismiss the job: a running one is cancelled, its files removed."""
        self.last = self.client._json("DELETE", self._path(), parse=JobStatus.from_doc)
        return self.last


class Client:
    """A connection to a job server.

    Parameters
    ----------
    url : str
        the server's base URL (``http://host:port``).
    api_key : str, optional
        sent as ``Authorization: Bearer <key>`` (printable ASCII: a key with a newline or
        another control character is InvalidParameters).
    timeout : float
        seconds for each request (uploads and downloads: between two chunks).
    """

    def __init__(self, url: str, api_key: str | None = None, timeout: float = 30.0):
        if not (isinstance(timeout, (int, float)) and math.isfinite(timeout) and timeout > 0):
            raise InvalidParameters(f"the timeout must be a positive number of seconds, got "
                                    f"{timeout!r}")
        self.url, self.timeout = _check_url(url), float(timeout)
        headers = {"Authorization": f"Bearer {_check_key(api_key)}"} if api_key else {}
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
            raise self._unavailable(exc) from None
        _raise_for(r)
        return r

    def _unavailable(self, exc: httpx.TransportError) -> ServerUnavailable:
        """The error of a request that got no answer: the server not reached, or reached
        and not answering (sending or reading) within the timeout."""
        if isinstance(exc, httpx.TimeoutException) and \
                not isinstance(exc, httpx.ConnectTimeout):
            return ServerUnavailable(
                f"{self.url} took longer than the timeout ({self.timeout:g} s) to take or "
                f"answer a request ({exc}); a large upload needs a longer one (--timeout), "
                "and one that was received is among Client.uploads() (GET /uploads)")
        return ServerUnavailable(f"cannot reach {self.url}: {exc}")

    def _json(self, method: str, path: str, parse=None, **kw) -> Any:
        """The JSON document of a 2xx answer, through ``parse`` when given; an answer
        that is not JSON, or that ``parse`` refuses, is InvalidResponse."""
        r = self._send(method, path, **kw)
        where = f"{method} {self.url}{shown(path)}"
        try:
            doc = r.json()
        except ValueError:
            ctype = r.headers.get("content-type", "no Content-Type")
            reason = _malformed(f"HTTP {r.status_code} with a body that is not JSON "
                                f"({shown(ctype)}: {shown(repr(r.text[:200]))}); is "
                                f"{self.url} an mrpca server?")
            raise InvalidResponse(f"{where}: {reason}") from None
        if parse is None:
            return doc
        try:
            return parse(doc)
        except InvalidResponse as exc:
            raise InvalidResponse(f"{where}: {exc}") from None

    @contextlib.contextmanager
    def _stream(self, method: str, path: str) -> Iterator[httpx.Response]:
        try:
            with self._http.stream(method, path) as r:
                if r.status_code >= 300:
                    r.read()
                    _raise_for(r)
                yield r
        except httpx.TransportError as exc:
            raise self._unavailable(exc) from None

    # -- the API --------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """``GET /healthz``."""
        return self._json("GET", "/healthz", parse=_object)

    def process(self) -> dict[str, Any]:
        """The ``mrpca`` process description (every input, its range and default)."""
        return self._json("GET", "/processes/mrpca", parse=_object)

    def upload(self, path: str | os.PathLike) -> Upload:
        """Stream a local point-cloud file to the server (checked there)."""
        path = Path(path)
        try:
            f = open(path, "rb")  # noqa: SIM115 (closed below)
        except OSError as exc:
            raise InvalidInput(f"{path}: cannot be read ({exc.strerror or exc})") from None
        with f:
            return self._json("POST", "/uploads", params={"filename": path.name}, content=f,
                              headers={"Content-Type": "application/octet-stream"},
                              parse=Upload.from_doc)

    def uploads(self) -> list[Upload]:
        """The caller's uploads on the server, newest first."""
        def listed(doc: Any) -> list[Upload]:
            if not isinstance(doc, dict) or not isinstance(doc.get("uploads"), list):
                raise _malformed("an upload list must be an object with a list 'uploads'")
            return [Upload.from_doc(d) for d in doc["uploads"]]

        return self._json("GET", "/uploads", parse=listed)

    def delete_upload(self, upload: Upload | str) -> None:
        """Delete an upload (jobs made from it keep their input)."""
        uid = upload.id if isinstance(upload, Upload) else upload
        self._send("DELETE", f"/uploads/{_segment(uid, UploadNotFound, 'upload')}")

    def submit(self, source: Upload | str | os.PathLike, *, on_server: bool = False,
               **inputs: Any) -> Job:
        """Start a job on ``source`` with ``inputs`` (MRPCA parameters by name, and the
        output options ``format``, ``normals``, ``outlier_score``, ``orient``,
        ``viewpoint``, ``preset``, and ``classes``: the classifications to denoise, e.g.
        ``[2, 6]``, the other points written as they were).

        ``source`` is an :class:`Upload`, a local file (uploaded, then its upload
        deleted: the job keeps its own copy), or with ``on_server=True`` a path under
        the server's data root.
        """
        given = {k: _json_input(k, v) for k, v in inputs.items() if v is not None}
        temporary = None
        if isinstance(source, Upload):
            href = source.href
        elif on_server:
            href = str(source)
        else:
            temporary = self.upload(source)
            href = temporary.href
        body = {"inputs": {"cloud": {"href": href}, **given}}
        try:
            st = self._json("POST", "/processes/mrpca/execution", json=body,
                            parse=JobStatus.from_doc)
        finally:
            if temporary is not None:
                self.delete_upload(temporary)
        return Job(self, st.id, st)

    def job(self, job_id: str) -> Job:
        """The job of this ID (raises JobNotFound when it is not the caller's)."""
        job = Job(self, job_id)
        job.status()
        return job

    def jobs(self, status: str | Sequence[str] | None = None, limit: int = 100,
             offset: int = 0) -> JobPage:
        """The caller's jobs, newest first (each with its last status): ``limit`` of
        them from ``offset`` on, of the states ``status`` (one or several). The page's
        ``total`` is how many match in all (``page.more``: there are more after it)."""
        params: dict[str, Any] = {"limit": limit, "offset": offset}
        if status:
            params["status"] = [status] if isinstance(status, str) else list(status)

        def page(doc: Any) -> JobPage:
            if not isinstance(doc, dict) or not isinstance(doc.get("jobs"), list):
                raise _malformed("a job list must be an object with a list 'jobs'")
            total = doc.get("numberMatched")
            if isinstance(total, bool) or not isinstance(total, int):
                raise _malformed(f"a job list needs numberMatched (an integer), got "
                                 f"{shown(repr(total))}")
            found = [JobStatus.from_doc(d) for d in doc["jobs"]]
            return JobPage([Job(self, st.id, st) for st in found], total, offset)

        return self._json("GET", "/jobs", params=params, parse=page)


def _json_input(name: str, value: Any) -> Any:
    """An input as JSON sends it: numpy scalars and arrays as numbers and lists, a
    tuple as a list; a NaN or infinite number, or a value JSON has no form for, is
    InvalidParameters naming the input (before anything is uploaded)."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()  # numpy: np.int64(20), np.array([0, 0, 10.0])
    if isinstance(value, (list, tuple)):
        return [_json_input(name, v) for v in value]
    if isinstance(value, dict):  # {"value": ...}, as OGC inputs may be written
        return {str(k): _json_input(name, v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        raise InvalidParameters(f"{name}: {value} is not a finite number")
    if value is None or isinstance(value, (str, bool, int, float)):
        return value
    raise InvalidParameters(f"{name}: a {type(value).__name__} is not a value JSON can "
                            "send (give a number, a string, a boolean or a list)")


def _object(doc: Any) -> dict[str, Any]:
    if not isinstance(doc, dict):
        raise _malformed(f"expected a JSON object, got {_kind(doc)}")
    return doc


def _check_url(url: Any) -> str:
    """The server's base URL, without its trailing slash; InvalidParameters unless it
    is http(s)://host[:port][/path]."""
    text = url if isinstance(url, str) else repr(url)
    parts = urlsplit(text.strip()) if isinstance(url, str) else None
    if parts is None or parts.scheme.lower() not in ("http", "https") or not parts.netloc:
        bare = text.strip().split("://", 1)[-1] or "127.0.0.1:8080"
        raise InvalidParameters(f"the server URL needs http:// or https://, such as "
                                f"http://{shown(bare)}; got {shown(repr(text))}")
    return text.strip().rstrip("/")


def _check_key(key: Any) -> str:
    """An API key that can go into a header (the key itself is never repeated)."""
    if not isinstance(key, str):
        raise InvalidParameters(f"the API key must be a string, got {type(key).__name__}")
    for ch in key:
        if not " " <= ch <= "~":
            what = {"\n": "a newline", "\r": "a carriage return", "\t": "a tab"}.get(
                ch, f"the character {ch!r}")
            raise InvalidParameters(f"the API key holds {what}: a key is printable ASCII "
                                    f"(was it read from a file with its line end?)")
    return key


def _check_extension(dest: Path, disposition: str) -> None:
    """Refuse to write a cloud under an extension of another format (the server sends
    the job's own file name, whose extension is the format it wrote)."""
    msg = email.message.Message()  # RFC 6266: filename="..." and filename*=UTF-8''...
    msg["content-disposition"] = disposition
    sent = msg.get_filename() if disposition else None
    ext = Path(sent).suffix.lower() if sent else ""
    same = {".xyz": ".txt", ".txt": ".xyz"}
    mine = dest.suffix.lower()
    if ext and mine != ext and same.get(mine) != ext:
        raise InvalidParameters(f"{dest}: the job wrote a {ext[1:]} cloud; give the output "
                                f"the extension {ext} (the server converts nothing after "
                                "the run)")


#: the characters of every job and upload ID (the server's are 32 hex digits)
_ID = re.compile(r"[A-Za-z0-9_-]+")


def _segment(ident: str, missing: type[NotFound], what: str) -> str:
    """``ident`` as one path segment of a URL. An ID with a character that no ID has
    (``/``, ``.``, ``?`` ...: ``../uploads/x``, ``J/results``) is refused here, as a
    ``missing`` naming it, so it never reaches another route; an empty one names no job
    at all."""
    ident = str(ident)
    if not ident:
        raise missing(f"no {what} has an empty ID")
    if not _ID.fullmatch(ident):
        raise missing(f"no {what} {shown(ident)}: {what} IDs are letters, digits, '-' "
                      f"and '_' only (such as 8f3c0d...), not {_odd_char(ident)}")
    return quote(ident, safe="")


def _odd_char(ident: str) -> str:
    ch = next(c for c in ident if not _ID.fullmatch(c))
    return {" ": "a space", "/": "'/'"}.get(ch, repr(ch))


def _raise_for(r: httpx.Response) -> None:
    if r.status_code < 300:
        return
    if r.status_code < 400:  # the API answers no request with a redirect
        raise ServiceError(f"unexpected answer {r.status_code} from the server for "
                           f"{r.request.method} {r.request.url.path}")
    try:
        doc = r.json()
    except ValueError:  # an mrpca server's errors are JSON problem documents
        code, ctype = r.status_code, r.headers.get("content-type", "no Content-Type")
        where = f"{r.request.method} {r.request.url}: HTTP {code} with a body that is not " \
            f"JSON ({shown(ctype)}: {shown(repr(r.text[:200]))})"
        # a 5xx is ServerUnavailable, as a JSON one is (error_from_problem): a crash
        # page (500) too; 501 is another program's answer to a method it does not know
        if code == 500:
            raise ServerUnavailable(f"{where}: the server failed on the request") from None
        if code >= 500 and code != 501:
            raise ServerUnavailable(f"{where}: the server, or a proxy in front of it, "
                                    "cannot answer now") from None
        raise InvalidResponse(f"{where}; is {r.request.url.scheme}://"
                              f"{r.request.url.netloc.decode()} an mrpca server?") from None
    raise error_from_problem(r.status_code, doc)
