"""Errors of the job service and its client, and the one table that maps every
:class:`~mrpca.core.errors.MRPCAError` to an HTTP status and an OGC exception type.

::

    MRPCAError
    ├── InvalidParameters, InvalidInput, CorruptInput  (mrpca.core)  422
    ├── UnsupportedFormat                               (mrpca.core)  415
    ├── ClusterUnavailable                              (mrpca.worker) 503
    └── ServiceError            anything the job service reports; the client raises these
        ├── BadRequest          400 the request is malformed (not JSON, wrong shape)
        ├── AuthError           401 no API key, or one the server does not know
        ├── Forbidden           403 a path outside the server's data root
        ├── NotFound            404 no such route, job or upload (or another key's)
        │   ├── JobNotFound     404 no such job (OGC no-such-job)
        │   ├── ProcessNotFound 404 no such process (OGC no-such-process)
        │   ├── UploadNotFound  404 no such upload
        │   └── ResultNotReady  404 the job has not finished (OGC result-not-ready)
        ├── MethodNotAllowed    405
        ├── Conflict            409 the job's state does not allow the request
        │   ├── JobFailed       409 the job failed: there are no results (the reason says why)
        │   └── JobDismissed    409 the job was dismissed: its results were removed
        ├── PayloadTooLarge     413 an upload above the server's size limit
        ├── UnsupportedMediaType 415 a request body of the wrong Content-Type
        ├── ServerUnavailable   the server cannot be reached, or failed (5xx)
        ├── InvalidResponse     (client only) the server's answer is not what an mrpca
        │                       server sends: not JSON, or a document of the wrong shape
        └── JobTimeout          (client only) Job.wait(timeout=...) gave up; also a
                                builtin TimeoutError

The server turns an exception into ``{"type", "title", "status", "detail"}`` with
:func:`problem_of`; the client turns such a response back into the same exception with
:func:`error_from_problem`, so ``except JobFailed`` works on either side of the wire.
"""

from __future__ import annotations

from dataclasses import dataclass

from mrpca.core.errors import (
    CorruptInput,
    InvalidInput,
    InvalidParameters,
    MRPCAError,
    UnsupportedFormat,
)
from mrpca.worker import ClusterUnavailable

__all__ = [
    "AuthError",
    "BadRequest",
    "Conflict",
    "Forbidden",
    "JobDismissed",
    "JobFailed",
    "JobNotFound",
    "MethodNotAllowed",
    "NotFound",
    "PayloadTooLarge",
    "ProcessNotFound",
    "ResultNotReady",
    "ServerUnavailable",
    "ServiceError",
    "UnsupportedMediaType",
    "UploadNotFound",
    "InvalidResponse",
    "JobTimeout",
    "ErrorKind",
    "SHOWN_CHARS",
    "shown",
    "error_from_problem",
    "kind_of",
    "problem_of",
]


class ServiceError(MRPCAError):
    """Base of every error of the job service (raised by the server and by the client)."""

    exit_code = 7


class BadRequest(ServiceError):
    """The request is malformed: a body that is not JSON, or not of the expected shape."""


class AuthError(ServiceError):
    """No API key was given, or the server does not know it."""

    exit_code = 8


class Forbidden(ServiceError):
    """The request names something the server will not touch (a path outside its data
    root)."""


class NotFound(ServiceError):
    """No such route, job or upload (another key's job is not found either)."""

    exit_code = 9


class JobNotFound(NotFound):
    """No job of this ID belongs to the caller."""


class ProcessNotFound(NotFound):
    """The server has no process of this ID."""


class UploadNotFound(NotFound):
    """No upload of this ID belongs to the caller."""


class ResultNotReady(NotFound):
    """The job has not finished yet: ask again later."""


class MethodNotAllowed(ServiceError):
    """The route does not accept this HTTP method."""


class Conflict(ServiceError):
    """The job's state does not allow the request."""


class JobFailed(Conflict):
    """The job failed; the message is the reason."""

    exit_code = 10


class JobDismissed(Conflict):
    """The job was dismissed: its work stopped and its files were removed."""

    exit_code = 11


class PayloadTooLarge(ServiceError):
    """An upload larger than the server accepts."""


class UnsupportedMediaType(ServiceError):
    """A request body of a Content-Type the route does not take."""


class ServerUnavailable(ServiceError):
    """The server cannot be reached, or it failed while answering."""

    exit_code = 12


class InvalidResponse(ServiceError):
    """(Client side) the server answered, but not as an mrpca server does: a body that is
    not JSON, or a document without the fields it should have (another program on that
    port, a proxy's error page)."""


class JobTimeout(ServiceError, TimeoutError):
    """(Client side) :meth:`~mrpca.service.client.Job.wait` gave up before the job
    finished; also a builtin ``TimeoutError``, as it was before."""


#: The most characters of a client's ID, name or path an error message repeats.
SHOWN_CHARS = 80


def shown(text: object) -> str:
    """``text`` as an error message repeats it: whole, or its start and its length."""
    text = str(text)
    if len(text) <= SHOWN_CHARS:
        return text
    return f"{text[:SHOWN_CHARS]}... ({len(text)} characters)"


_OGC = "http://www.opengis.net/def/exceptions/ogcapi-processes-1/1.0/"
_OWN = "urn:mrpca:error:"


@dataclass(frozen=True)
class ErrorKind:
    """One row of the table: an exception class, its HTTP status, type URI and title."""

    error: type[MRPCAError]
    status: int
    type: str
    title: str


#: The one mapping of exceptions to HTTP statuses (most specific first).
ERRORS: tuple[ErrorKind, ...] = (
    ErrorKind(BadRequest, 400, _OWN + "bad-request", "Bad request"),
    ErrorKind(AuthError, 401, _OWN + "unauthorized", "Unauthorized"),
    ErrorKind(Forbidden, 403, _OWN + "forbidden", "Forbidden"),
    ErrorKind(JobNotFound, 404, _OGC + "no-such-job", "No such job"),
    ErrorKind(ProcessNotFound, 404, _OGC + "no-such-process", "No such process"),
    ErrorKind(UploadNotFound, 404, _OWN + "no-such-upload", "No such upload"),
    ErrorKind(ResultNotReady, 404, _OGC + "result-not-ready", "Result not ready"),
    ErrorKind(NotFound, 404, _OWN + "not-found", "Not found"),
    ErrorKind(MethodNotAllowed, 405, _OWN + "method-not-allowed", "Method not allowed"),
    ErrorKind(JobFailed, 409, _OWN + "job-failed", "Job failed"),
    ErrorKind(JobDismissed, 409, _OWN + "job-dismissed", "Job dismissed"),
    ErrorKind(Conflict, 409, _OWN + "conflict", "Conflict"),
    ErrorKind(PayloadTooLarge, 413, _OWN + "payload-too-large", "Payload too large"),
    ErrorKind(UnsupportedMediaType, 415, _OWN + "unsupported-media-type",
              "Unsupported media type"),
    ErrorKind(UnsupportedFormat, 415, _OWN + "unsupported-format", "Unsupported format"),
    ErrorKind(InvalidParameters, 422, _OWN + "invalid-parameter", "Invalid parameter"),
    ErrorKind(CorruptInput, 422, _OWN + "corrupt-input", "Corrupt input"),
    ErrorKind(InvalidInput, 422, _OWN + "invalid-input", "Invalid input"),
    ErrorKind(ClusterUnavailable, 503, _OWN + "cluster-unavailable", "Cluster unavailable"),
    ErrorKind(ServerUnavailable, 503, _OWN + "server-unavailable", "Server unavailable"),
)

_BY_TYPE = {k.type: k for k in ERRORS}
_BY_STATUS: dict[int, ErrorKind] = {}
for _k in ERRORS:  # the most general kind of each status (listed last) wins
    _BY_STATUS[_k.status] = _k


def kind_of(exc: MRPCAError) -> ErrorKind | None:
    """The table row of ``exc`` (its class or nearest base), or None."""
    for cls in type(exc).__mro__:
        for k in ERRORS:
            if k.error is cls:
                return k
    return None


def problem_of(exc: MRPCAError) -> dict:
    """The OGC exception document of ``exc``: ``type``, ``title``, ``status``, ``detail``
    (an unlisted MRPCAError is a 422: something about the request could not be done)."""
    k = kind_of(exc) or ErrorKind(MRPCAError, 422, _OWN + "unprocessable", "Unprocessable")
    detail = " ".join(str(exc).split()) or k.title
    return {"type": k.type, "title": k.title, "status": k.status, "detail": detail}


def error_from_problem(status: int, problem: dict | None) -> MRPCAError:
    """The exception a response of ``status`` with body ``problem`` stands for: by the
    problem's ``type`` when it is one of the table's, else by the status."""
    problem = problem if isinstance(problem, dict) else {}
    detail = problem.get("detail") or problem.get("title") or f"HTTP {status}"
    k = _BY_TYPE.get(problem.get("type", ""))
    if k is None:
        k = _BY_STATUS.get(status)
    if k is None:
        cls: type[MRPCAError] = ServerUnavailable if status >= 500 else ServiceError
        return cls(f"HTTP {status}: {detail}")
    return k.error(str(detail))
