"""``POST /uploads``: a point-cloud file streamed to disk, checked, and kept for jobs.

The body is the file itself (``application/octet-stream`` or the media type of the
format its name says: ``application/vnd.laszip`` for a ``.laz``, ``text/plain`` for a
``.xyz`` ...; any other Content-Type is a 415), its name in ``?filename=`` or
``Content-Disposition``; the name's extension gives the format, refused (415, naming the
file as given) before a byte is read. The body is written chunk by chunk as it
arrives, never held whole in memory; past ``max_upload_bytes`` (or a larger
``Content-Length``) the upload stops with 413 and its bytes are deleted. The spooled
file is then read (header, every point finite) so that a job never starts from a file
that cannot be denoised: 422 with the reason otherwise.
"""

from __future__ import annotations

import email.message
import logging
import shutil
import uuid
from pathlib import Path, PurePosixPath

from mrpca.core.errors import UnsupportedFormat
from mrpca.core.io import codec_for
from starlette.concurrency import run_in_threadpool
from starlette.requests import ClientDisconnect, Request

from .errors import BadRequest, PayloadTooLarge, UnsupportedMediaType, shown
from .inputs import inspect_cloud, media_type, safe_name
from .settings import Settings
from .store import JobStore, UploadRecord

#: formats whose files are text
TEXT_FORMATS = ("xyz", "txt", "csv", "off")

log = logging.getLogger("mrpca.service")

__all__ = ["receive_upload", "remove_upload"]

def _disposition_name(header: str | None) -> str | None:
    if not header:
        return None
    msg = email.message.Message()
    msg["content-disposition"] = header
    return msg.get_filename()


def _declared_length(request: Request) -> int | None:
    try:
        return int(request.headers["content-length"])
    except (KeyError, ValueError):
        return None


def _too_large(limit: int) -> PayloadTooLarge:
    return PayloadTooLarge(f"the upload is larger than this server accepts ({limit} bytes)")


async def receive_upload(request: Request, owner: str, settings: Settings,
                         store: JobStore) -> UploadRecord:
    """Spool the request's body to ``<data_dir>/uploads/<id>/<name>``, check it and
    record it for ``owner``."""
    given = request.query_params.get("filename") or \
        _disposition_name(request.headers.get("content-disposition"))
    if not given:
        raise BadRequest("name the file: POST /uploads?filename=cloud.laz (its extension "
                         "gives the format)")
    base = PurePosixPath(str(given).replace("\\", "/")).name or str(given)
    try:  # an unknown format is refused before the body is read
        codec_for(base)
    except UnsupportedFormat as exc:
        reason = str(exc).partition(": ")[2] or str(exc)
        raise UnsupportedFormat(f"{shown(given)}: {reason}") from None
    name = safe_name(given)
    ext = Path(name).suffix.lower().lstrip(".")
    # a text format may also come as text/plain (what clients send for .csv and .off)
    accepted = tuple(dict.fromkeys(("application/octet-stream", media_type(ext),
                                    *(("text/plain",) if ext in TEXT_FORMATS else ()))))
    ctype = request.headers.get("content-type", "application/octet-stream")
    ctype = ctype.split(";", 1)[0].strip().lower()
    if ctype not in accepted:
        raise UnsupportedMediaType(
            f"the body must be the file itself, as application/octet-stream or "
            f"{' or '.join(accepted[1:])} (the media type of .{ext}), not "
            f"{shown(ctype or repr(ctype))}")
    limit = settings.max_upload_bytes
    declared = _declared_length(request)
    if declared is not None and declared > limit:
        raise _too_large(limit)
    upload_id = uuid.uuid4().hex
    folder = Path(settings.data_dir) / "uploads" / upload_id
    folder.mkdir(parents=True)
    path = folder / name
    size = 0
    try:
        with open(path, "wb") as f:
            async for chunk in request.stream():
                size += len(chunk)
                if size > limit:
                    raise _too_large(limit)
                f.write(chunk)
        info = await run_in_threadpool(inspect_cloud, path, name, True)
    except ClientDisconnect:
        # the client went away mid-file: nothing to answer, nothing kept, one log line
        shutil.rmtree(folder, ignore_errors=True)
        log.warning("upload %s: the client disconnected after %d bytes", name, size)
        raise BadRequest(f"the upload of {name} was cut off after {size} bytes") from None
    except BaseException:
        shutil.rmtree(folder, ignore_errors=True)
        raise
    # a text cloud is read by one reader ('xyz'); the reply names the format the caller
    # uploaded (.txt, .csv), the one a job's result keeps
    fmt = ext if info.format == "xyz" else info.format
    record = UploadRecord(id=upload_id, owner=owner, name=name, path=str(path), size=size,
                          format=fmt, points=info.points)
    store.add_upload(record)
    return record


def remove_upload(record: UploadRecord, store: JobStore) -> None:
    """Forget an upload and delete its file (jobs made from it keep their own link)."""
    store.delete_upload(record.id)
    shutil.rmtree(Path(record.path).parent, ignore_errors=True)
