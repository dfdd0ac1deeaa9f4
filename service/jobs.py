"""An execution request turned into an accepted job, checked before it is accepted.

``{"inputs": {"cloud": {"href": ...}, <MRPCA parameters>, <output options>},
"outputs": {...}, "response": "raw" | "document"}``: parameters go by their
:data:`~mrpca.core.params.PARAMETERS` names (plain values or ``{"value": ...}``) and are
validated by :class:`~mrpca.core.Params` (422 naming the parameter, its value and the
range). Words are case-insensitive: every choice (``"solver": "IRLS"``, ``"format":
"LAZ"``, ``"orient": "Up"``) and ``"auto"``; an integer parameter takes a whole number
(``10`` or ``10.0``), never ``1.5`` nor a float too large to be one exactly (``1e30``).
The cloud is resolved (:mod:`.inputs`), opened and counted; the output format
and options are checked as the writer would check them, and orient 'input' against the
cloud's own normals (as ``mrpca denoise`` checks them before the work). Only then is the
job recorded and queued.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import uuid
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Annotated, Any, Literal

from mrpca.core import Params
from mrpca.core.errors import InvalidParameters, UnsupportedFormat
from mrpca.core.io import codec_for
from mrpca.core.io.base import WriteOptions
from mrpca.core.io.select import check_classes, require_classification
from mrpca.core.orient import METHODS, written_normals
from mrpca.core.params import PARAMETERS
from pydantic import BaseModel, ConfigDict, Field, WithJsonSchema, create_model

from .errors import UploadNotFound
from .inputs import (
    MEDIA_TYPES,
    check_count,
    check_own_normals,
    formats,
    inspect_cloud,
    resolve_href,
)
from .ogc import PRESETS, PROCESS_ID, option_schemas, param_schema
from .runner import JobRunner
from .settings import Settings
from .store import JobRecord, JobStore

__all__ = ["ExecuteRequest", "Href", "create_job"]

_OUTPUTS = ("cloud", "report")
_PARAM_NAMES = tuple(s.name for s in PARAMETERS)


class Href(BaseModel):
    """A reference to a cloud: ``/uploads/<id>`` or a path under the data root."""

    href: str
    type: str | None = None


def _described(schema: dict, description: str) -> Any:
    # validated by Params and the option checks below (their messages name the value
    # and the range); the schema only describes it
    return (Annotated[Any, WithJsonSchema({**schema, "description": description})], None)


_Inputs = create_model(
    "ExecuteInputs",
    # unknown inputs are collected and refused by parse() with the list of the known
    # ones (a 422); the schema says that no other property is allowed
    __config__=ConfigDict(extra="allow", json_schema_extra={"additionalProperties": False}),
    cloud=(Href, ...),
    **{s.name: _described(param_schema(s), s.help) for s in PARAMETERS},
    **{name: _described(doc["schema"], doc["description"])
       for name, doc in option_schemas().items()},
)


class ExecuteRequest(BaseModel):
    """An OGC API - Processes execution request for the ``mrpca`` process (a field it
    does not know, a misspelt ``response`` say, is refused rather than ignored)."""

    model_config = ConfigDict(extra="forbid")

    inputs: _Inputs  # type: ignore[valid-type]
    outputs: dict[str, Any] | None = Field(
        default=None, description="'cloud' and/or 'report'; cloud.format.mediaType "
                                  "chooses the output format")
    response: Literal["raw", "document"] = Field(
        default="raw", description="what GET /jobs/{id}/results returns: the cloud "
                                   "itself (raw) or a JSON document of both outputs")
    # the other fields of the standard's request, which older clients still send
    mode: Literal["async", "auto", "sync"] | None = Field(
        default=None, description="accepted for clients of the 1.0 drafts: the execution "
                                  "is always asynchronous ('sync' is refused)")
    subscriber: dict[str, Any] | None = Field(
        default=None, description="not supported (refused): poll GET /jobs/{id} instead")


def _plain(value: Any) -> Any:
    """An OGC qualified value ``{"value": v}`` or a plain one."""
    if isinstance(value, dict) and set(value) <= {"value", "mediaType"} and "value" in value:
        return value["value"]
    return value


#: the largest float that is an exact integer of every smaller magnitude (2**53)
_EXACT = 2 ** 53
_SPECS = {s.name: s for s in PARAMETERS}


def _param(name: str, value: Any) -> Any:
    """A parameter's value in the form Params checks: a choice or 'auto' in lower case,
    an integer parameter's whole float as an int (InvalidParameters for 1.5 or 1e30)."""
    spec = _SPECS.get(name)
    if spec is None:
        return value
    if isinstance(value, str) and (spec.choices or spec.auto):
        low = value.strip().lower()
        if low in (spec.choices or ()) or (spec.auto and low == "auto"):
            return low
    if spec.type is int and isinstance(value, float):
        label = f"{name} ({spec.symbol})" if spec.symbol else name
        if not math.isfinite(value) or not value.is_integer():
            raise InvalidParameters(f"{label} must be {spec.range_text()}, got {value!r}: "
                                    f"not a whole number")
        if abs(value) > _EXACT:
            raise InvalidParameters(f"{label} must be {spec.range_text()}, got {value!r}: "
                                    f"a float that large is not an exact integer")
        return int(value)
    return value


def _bool(name: str, value: Any) -> bool | None:
    if value is None or isinstance(value, bool):
        return value
    raise InvalidParameters(f"{name} must be true or false, got {value!r}")


def _choice(name: str, value: Any, choices: tuple[str, ...]) -> str | None:
    if value is None:
        return None
    if isinstance(value, str) and value.strip().lower().lstrip(".") in choices:
        return value.strip().lower().lstrip(".")
    raise InvalidParameters(f"{name} must be one of {', '.join(choices)}, got {value!r}")


def _viewpoint(value: Any) -> list[float] | None:
    if value is None:
        return None
    ok = isinstance(value, list) and len(value) == 3 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        for v in value)
    if not ok:
        raise InvalidParameters(f"viewpoint must be [X, Y, Z] (three finite numbers), got "
                                f"{value!r}")
    return [float(v) for v in value]


def _output_format(outputs: dict[str, Any] | None) -> str | None:
    """The format asked for by ``outputs.cloud.format.mediaType``, if any."""
    if not outputs:
        return None
    unknown = set(outputs) - set(_OUTPUTS)
    if unknown:
        raise InvalidParameters(f"unknown output(s) {', '.join(sorted(map(str, unknown)))}; "
                                f"the outputs are {', '.join(_OUTPUTS)}")
    for name, value in outputs.items():
        if not isinstance(value, dict):
            raise InvalidParameters(f"outputs.{name} must be an object, e.g. "
                                    f"{{\"format\": {{\"mediaType\": ...}}}}, got {value!r}")
    cloud = outputs.get("cloud")
    fmt = cloud.get("format") if isinstance(cloud, dict) else None
    media = fmt.get("mediaType") if isinstance(fmt, dict) else None
    if media is None:
        return None
    for ext in formats():  # text/plain is .xyz, the first of its extensions
        if MEDIA_TYPES[ext] == media:
            return ext
    raise InvalidParameters(f"outputs.cloud.format.mediaType must be one of "
                            f"{', '.join(sorted({MEDIA_TYPES[f] for f in formats()}))}, got "
                            f"{media!r}")


@dataclass(frozen=True)
class Execution:
    """A parsed request: the cloud's href, the parameters and the output options."""

    href: str
    params: Params
    options: dict[str, Any]


#: the values Python spells otherwise than the JSON the caller sent
_PYTHON_WORDS = re.compile(r"\b(True|False|None)\b")
_JSON_WORDS = {"True": "true", "False": "false", "None": "null"}


def parse(req: ExecuteRequest) -> Execution:
    """Validate everything but the cloud itself; an InvalidParameters names a value as
    the request's JSON spells it (``got true``, not Python's ``got True``)."""
    try:
        return _parse(req)
    except InvalidParameters as exc:
        text = str(exc)
        at = text.find("got ")
        if at >= 0:  # the value refused, in a list too ("got [True, None, 1]")
            text = text[:at] + _PYTHON_WORDS.sub(lambda m: _JSON_WORDS[m.group(1)], text[at:])
        raise InvalidParameters(text) from None


def _parse(req: ExecuteRequest) -> Execution:
    if req.mode == "sync":
        raise InvalidParameters("mode 'sync' is not offered: the execution is always "
                                "asynchronous (poll GET /jobs/{id})")
    if req.subscriber is not None:
        raise InvalidParameters("subscriber callbacks are not offered: poll GET /jobs/{id}")
    given = {k: _plain(v) for k, v in req.inputs.model_dump(exclude={"cloud"}).items()
             if v is not None}
    given.update({k: _plain(v) for k, v in (req.inputs.model_extra or {}).items()})
    preset = _choice("preset", given.pop("preset", None), PRESETS) or "default"
    fmt = _choice("format", given.pop("format", None), formats())
    media_fmt = _output_format(req.outputs)
    if fmt and media_fmt and fmt != media_fmt:
        raise InvalidParameters(f"format {fmt!r} and outputs.cloud.format ({media_fmt!r}) "
                                f"disagree: give one")
    normals = _bool("normals", given.pop("normals", None))
    outlier = _bool("outlier_score", given.pop("outlier_score", None)) or False
    viewpoint = _viewpoint(given.pop("viewpoint", None))
    orient = _choice("orient", given.pop("orient", None), METHODS) or \
        ("viewpoint" if viewpoint is not None else "none")
    if viewpoint is not None and orient != "viewpoint":
        raise InvalidParameters(f"viewpoint goes with orient 'viewpoint', not {orient!r}")
    if orient == "viewpoint" and viewpoint is None:
        raise InvalidParameters("orient 'viewpoint' needs viewpoint [X, Y, Z]")
    normals = written_normals(orient, normals, f"orient {orient!r}", "normals false")
    classes = check_classes(given.pop("classes", None))
    unknown = set(given) - set(_PARAM_NAMES)
    if unknown:
        raise InvalidParameters(f"unknown input(s) {', '.join(sorted(unknown))}; the inputs "
                                f"are cloud, {', '.join(_PARAM_NAMES)}, "
                                f"{', '.join(option_schemas())}")
    params = Params.preset(preset, **{k: _param(k, v) for k, v in given.items()})
    return Execution(href=req.inputs.cloud.href, params=params,
                     options=dict(format=fmt or media_fmt, normals=normals,
                                  outlier_score=outlier, orient=orient, viewpoint=viewpoint,
                                  classes=None if classes is None else list(classes),
                                  response=req.response))


def _own_link(upload: Path, folder: Path, suffix: str, upload_id: str) -> Path:
    """The job's own link to (or copy of) an uploaded file, in its new ``folder``;
    UploadNotFound, and the folder removed, where the upload was deleted since it was
    checked (found by review: a 500 and an empty job folder)."""
    path = folder / f"input{suffix.lower()}"
    try:
        _link_or_copy(upload, path)
    except FileNotFoundError:
        shutil.rmtree(folder, ignore_errors=True)
        raise UploadNotFound(f"no upload {upload_id}: it was deleted while the job was "
                             f"being created") from None
    return path


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)


def create_job(req: ExecuteRequest, owner: str, store: JobStore, runner: JobRunner,
               settings: Settings) -> JobRecord:
    """Check the request and its cloud; record and queue the job (state ``accepted``)."""
    ex = parse(req)
    src = resolve_href(ex.href, owner, store, settings)
    if src.upload is not None:
        points, suffix = src.upload.points, Path(src.upload.name).suffix
    else:
        info = inspect_cloud(src.path, src.shown, scan=False)
        if info.points <= settings.scan_points:
            inspect_cloud(src.path, src.shown, scan=True)
        points, suffix = info.points, src.path.suffix
    check_count(points, ex.params, src.shown)
    options = dict(ex.options, format=ex.options["format"] or suffix.lower().lstrip("."))
    try:
        # the format only: the result is written in the job's folder, not here
        result = Path(f"result.{options['format']}")
        codec_for(result).check(WriteOptions(result, normals=options["normals"],
                                             outlier_score=options["outlier_score"]))
    except (UnsupportedFormat, InvalidParameters) as exc:
        raise InvalidParameters(f"format {options['format']!r}: "
                                f"{str(exc).partition(': ')[2] or exc}") from None
    # with classes the run is of their points alone, which its own check counts
    if options["orient"] == "mst" and points > settings.tile_points and \
            options["classes"] is None:
        raise InvalidParameters(
            f"orient 'mst' propagates signs across the whole cloud and needs a cloud of one "
            f"tile ({settings.tile_points} points on this server); this one has {points}: "
            f"use orient 'up' or 'viewpoint'")
    if options["orient"] == "input":
        check_own_normals(src.path, src.shown)
    if options["classes"] is not None:
        require_classification(src.path, src.shown)
    job_id = uuid.uuid4().hex
    folder = runner.job_dir(job_id)
    folder.mkdir(parents=True)
    path = src.path
    if src.upload is not None:  # the job keeps its own link: the upload may go
        path = _own_link(src.path, folder, suffix, src.upload.id)
    job = JobRecord(id=job_id, owner=owner, process=PROCESS_ID, params=ex.params.to_dict(),
                    options=options, input_ref=ex.href, input_path=str(path),
                    input_name=PurePosixPath(src.name or src.shown).name, message="queued")
    store.add_job(job)
    runner.submit(job_id)
    return job
