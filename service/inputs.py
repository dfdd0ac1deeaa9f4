"""What a job reads: an upload of the caller's, or a file under the server's data root;
checked before the job is accepted.

An execution request names its cloud by ``{"href": ...}``: ``/uploads/<id>`` (or a URL
whose path is that: the server fetches nothing from anywhere) or a path, relative to
the data root or absolute inside it. A path that resolves outside the root (``..``, an
absolute path elsewhere, a symlink out) is :class:`~.errors.Forbidden`. The file is
opened (format and header) and, up to ``scan_points`` points, read whole to refuse
NaN/Inf coordinates now rather than in the job. Messages name the file as the caller
named it (its first 80 characters when longer), never by the server's own paths.
The checks are the worker's
(:func:`mrpca.worker.check_input`, :func:`mrpca.core.mrpca.check_point_count`): a file
accepted here passes the job's own.
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlsplit

from mrpca.core import Params
from mrpca.core.errors import InvalidInput, MRPCAError
from mrpca.core.io import codec_for, require_file_normals
from mrpca.core.mrpca import check_point_count
from mrpca.worker import check_input

from .errors import BadRequest, Forbidden, UploadNotFound, shown
from .settings import Settings
from .store import JobStore, UploadRecord

__all__ = ["MEDIA_TYPES", "CloudInfo", "Resolved", "check_count", "check_own_normals",
           "formats", "inspect_cloud", "media_type", "resolve_href", "safe_name"]

#: media type of each point-cloud extension the service names
MEDIA_TYPES = {
    "las": "application/vnd.las",
    "laz": "application/vnd.laszip",
    "ply": "application/x-ply",
    "xyz": "text/plain",
    "txt": "text/plain",
    "csv": "text/csv",
    "off": "application/x-off",
}

_UPLOAD_PATH = re.compile(r"^/?uploads/([A-Za-z0-9_-]{1,64})/?$")


def formats() -> tuple[str, ...]:
    """The extensions (without the dot) that mrpca reads and writes."""
    out = []
    for ext in MEDIA_TYPES:
        try:
            codec_for(f"x.{ext}")
        except MRPCAError:
            continue
        out.append(ext)
    return tuple(out)


def media_type(fmt: str) -> str:
    return MEDIA_TYPES.get(fmt.lower().lstrip("."), "application/octet-stream")


def safe_name(name: str) -> str:
    """A file name safe to create (the last part of ``name``, in NFC, with every
    character but letters and digits of any script, ``.``, ``_`` and ``-`` replaced by
    ``_``, at most 120 characters and 240 bytes of UTF-8), keeping the extension that
    gives the format: a name cut short or without a stem (``..laz``) keeps its
    extension. ``été.xyz`` stays ``été.xyz`` (it was ``_t_.xyz``)."""
    base = PurePosixPath(unicodedata.normalize("NFC", str(name)).replace("\\", "/")).name
    base = re.sub(r"[^\w.-]", "_", base)
    suffix = re.sub(r"[^A-Za-z0-9._-]", "_", PurePosixPath(base).suffix[:16])
    stem = (base[:-len(PurePosixPath(base).suffix)] if suffix else base).lstrip(".")
    stem = stem[:120 - len(suffix)]
    while len((stem + suffix).encode()) > 240:  # file systems count bytes (255 at most)
        stem = stem[:-1]
    return (stem or "cloud") + suffix


@dataclass(frozen=True)
class CloudInfo:
    """What a check of a cloud file found."""

    format: str
    points: int
    scanned: bool  # every point was read and is finite


def _restate(exc: MRPCAError, path: Path, shown: str) -> MRPCAError:
    """The same error in the caller's terms (their name for the file, not our path)."""
    text = str(exc).replace(str(path), shown)
    if text.startswith(f"{path.name}: "):  # the worker's messages start with the name
        text = shown + text[len(path.name):]
    text = text.replace(path.name, PurePosixPath(shown).name)
    return type(exc)(text)


def inspect_cloud(path: Path, shown: str, scan: bool) -> CloudInfo:
    """Open ``path`` (format, header, point count) and, if ``scan``, read every point
    and refuse NaN/Inf coordinates (:func:`mrpca.worker.check_input`). Raises
    UnsupportedFormat, CorruptInput or InvalidInput naming the file as ``shown``."""
    try:
        info = check_input(path, scan=scan)
    except MRPCAError as exc:
        raise _restate(exc, path, shown) from None
    return CloudInfo(info.format, info.count, info.scanned)


def check_count(points: int, params: Params, shown: str) -> None:
    """Refuse a cloud too small for the neighbourhood size (the core's rule)."""
    check_point_count(points, params, shown)


def check_own_normals(path: Path, shown: str) -> None:
    """Refuse a cloud without normals of its own for orient 'input' (which keeps their
    sides): the worker's check (:func:`mrpca.core.io.require_file_normals`, as ``mrpca
    denoise --orient input`` refuses at once), now rather than in the job."""
    try:
        require_file_normals(path)
    except MRPCAError as exc:
        raise _restate(exc, path, shown) from None


@dataclass(frozen=True)
class Resolved:
    """The file a job will read, and the name shown to its owner."""

    path: Path
    shown: str  # as messages name it (cut to 80 characters)
    upload: UploadRecord | None = None
    name: str = ""  # the file's name as the caller gave it (names the result)


def resolve_href(href: object, owner: str, store: JobStore, settings: Settings) -> Resolved:
    """The file ``href`` names for ``owner`` (see the module docstring)."""
    if not isinstance(href, str) or not href.strip():
        raise BadRequest("inputs.cloud.href must be a non-empty string: /uploads/<id> or a "
                         "path under the server's data root")
    if "\x00" in href:
        raise BadRequest("inputs.cloud.href must not contain NUL characters")
    cut = shown(href)
    upload = _UPLOAD_PATH.match(href)
    path = href
    if upload is None and "://" in href:
        parts = urlsplit(href)
        if parts.scheme == "file":
            path = unquote(parts.path)
        elif parts.scheme in ("http", "https"):
            upload = _UPLOAD_PATH.match(unquote(parts.path))
            if upload is None:
                raise BadRequest(f"{cut}: this server fetches nothing from other addresses: "
                                 f"upload the file (POST /uploads) and give its href")
        else:
            raise BadRequest(f"{cut}: unsupported scheme {shown(parts.scheme)!r}: give "
                             f"/uploads/<id> or a path under the server's data root")
    if upload is not None:
        up = store.get_upload(upload.group(1), owner)
        if up is None or not Path(up.path).is_file():
            raise UploadNotFound(f"no upload {upload.group(1)}")
        return Resolved(Path(up.path), shown(up.name), up, up.name)
    return Resolved(_under_root(path, settings), cut, None, PurePosixPath(href).name)


def _under_root(path: str, settings: Settings) -> Path:
    text = shown(path)
    if settings.data_root is None:
        raise Forbidden(f"{text}: this server has no data root: upload the file "
                        f"(POST /uploads) and give its href")
    root = Path(settings.data_root).resolve()
    try:
        p = Path(path)
        resolved = (p if p.is_absolute() else root / p).resolve()
    except (OSError, ValueError, RuntimeError):  # RuntimeError: a symlink loop
        raise Forbidden(f"{text}: not a path under the data root") from None
    if not resolved.is_relative_to(root):
        raise Forbidden(f"{text}: outside the server's data root")
    if resolved == root:  # inside it, and a folder (as any other folder under it is)
        raise InvalidInput(f"{text}: is the data root itself, a folder, not a point-cloud "
                           f"file: give the path of a file under it")
    return resolved
