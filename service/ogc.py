"""The documents of OGC API - Processes - Part 1: Core (1.0) that the server answers
with: landing page, conformance, process list and description, statusInfo, job list,
and the exception shape. Their pydantic models give the OpenAPI schema at ``/docs``.

The process description is generated from :data:`mrpca.core.params.PARAMETERS` (every
parameter's type, range, default and the paper's symbol), so the service cannot
describe a parameter differently from how it validates it.
"""

from __future__ import annotations

from datetime import datetime, timezone
from typing import Any, Literal

from mrpca.core.orient import METHODS
from mrpca.core.params import PARAMETERS, PRESETS, ParamSpec
from pydantic import BaseModel, ConfigDict, Field, model_serializer

from .inputs import formats, media_type
from .store import JobRecord, UploadRecord

__all__ = ["CONFORMANCE", "PROCESS_ID", "PRESETS", "ExceptionDoc", "JobList", "LandingPage",
           "Link", "ProcessList", "StatusInfo", "UploadInfo", "Conformance",
           "job_links", "landing", "option_schemas", "param_schema", "process_description",
           "process_summary", "status_info", "upload_info"]

PROCESS_ID = "mrpca"
_SPEC = "http://www.opengis.net/spec/ogcapi-processes-1/1.0/conf/"
_REL = "http://www.opengis.net/def/rel/ogc/1.0/"

CONFORMANCE = tuple(_SPEC + c for c in (
    "core", "ogc-process-description", "json", "job-list", "dismiss"))


# -- models -----------------------------------------------------------------------------

class Link(BaseModel):
    href: str
    rel: str
    type: str | None = None
    title: str | None = None

    @model_serializer(mode="wrap")
    def _without_unset(self, handler):
        """A link without a type or title leaves the field out (``"title": null`` is
        not a title), on every document, as the job routes' links always did."""
        return {k: v for k, v in handler(self).items() if v is not None}


class ExceptionDoc(BaseModel):
    """The one error shape (OGC exception, RFC 7807 fields)."""

    type: str
    title: str
    status: int
    detail: str


class LandingPage(BaseModel):
    title: str
    description: str
    links: list[Link]


class Conformance(BaseModel):
    conformsTo: list[str]


class ProcessSummary(BaseModel):
    model_config = ConfigDict(extra="allow")
    id: str
    title: str
    description: str
    version: str
    jobControlOptions: list[str]
    outputTransmission: list[str]
    links: list[Link]


class ProcessList(BaseModel):
    processes: list[ProcessSummary]
    links: list[Link]


class ProcessDescription(ProcessSummary):
    inputs: dict[str, dict[str, Any]]
    outputs: dict[str, dict[str, Any]]


class StatusInfo(BaseModel):
    jobID: str
    processID: str | None = None
    type: Literal["process"] = "process"
    status: Literal["accepted", "running", "successful", "failed", "dismissed"]
    message: str | None = None
    created: datetime | None = None
    started: datetime | None = None
    finished: datetime | None = None
    updated: datetime | None = None
    progress: int | None = Field(default=None, ge=0, le=100)
    links: list[Link] = []


class JobList(BaseModel):
    jobs: list[StatusInfo]
    links: list[Link]
    numberMatched: int


class UploadInfo(BaseModel):
    id: str
    href: str = Field(description="what an execution request gives as inputs.cloud.href")
    name: str
    size: int
    format: str
    points: int
    created: datetime


class UploadList(BaseModel):
    uploads: list[UploadInfo] = Field(description="the caller's uploads, newest first")


class Health(BaseModel):
    status: Literal["ok"]
    workers: int


# -- documents --------------------------------------------------------------------------

def _time(t: float | None) -> datetime | None:
    return None if t is None else datetime.fromtimestamp(t, tz=timezone.utc)


def _url(base: str, path: str) -> str:
    return base.rstrip("/") + path


def landing(base: str) -> LandingPage:
    return LandingPage(
        title="mrpca job server",
        description="Moving Robust PCA point-cloud denoising as an OGC API - Processes "
                    "service: upload a cloud, run the 'mrpca' process, fetch the result.",
        links=[
            Link(href=_url(base, "/"), rel="self", type="application/json"),
            Link(href=_url(base, "/openapi.json"), rel="service-desc",
                 type="application/vnd.oai.openapi+json;version=3.1", title="OpenAPI"),
            Link(href=_url(base, "/docs"), rel="service-doc", type="text/html"),
            Link(href=_url(base, "/conformance"), rel=_REL + "conformance",
                 type="application/json"),
            Link(href=_url(base, "/processes"), rel=_REL + "processes",
                 type="application/json"),
            Link(href=_url(base, "/jobs"), rel=_REL + "job-list", type="application/json"),
        ])


def param_schema(spec: ParamSpec) -> dict[str, Any]:
    """The JSON schema of one MRPCA parameter (type, range, choices, default)."""
    if spec.choices:
        s: dict[str, Any] = {"type": "string", "enum": list(spec.choices)}
    else:
        s = {"type": "integer" if spec.type is int else "number"}
        if spec.minimum is not None:
            s["exclusiveMinimum" if spec.exclusive_minimum else "minimum"] = spec.minimum
        if spec.maximum is not None:
            s["maximum"] = spec.maximum
        if spec.auto:
            s = {"anyOf": [s, {"type": "string", "enum": ["auto"]}]}
    return {**s, "default": spec.default}


def option_schemas() -> dict[str, dict[str, Any]]:
    """Title, description and schema of every input that is not an MRPCA parameter."""
    fmts = list(formats())
    return {
        "preset": dict(title="preset", description=(
            "starting values of the parameters: 'default', 'paper' (the paper's "
            "recommended values), 'faithful' (the paper's algorithm exactly) or a Table 1 "
            "model; parameters given beside it override it"),
            schema={"type": "string", "enum": list(PRESETS), "default": "default"}),
        "format": dict(title="output format", description=(
            "format of the denoised cloud (default: the input's)"),
            schema={"type": "string", "enum": fmts}),
        "normals": dict(title="write normals", description=(
            "add the unit normals (normal_x/y/z in LAS, nx/ny/nz elsewhere); default: "
            "only when orient is set"), schema={"type": "boolean"}),
        "outlier_score": dict(title="write the outlier score", description=(
            "add the outlier score (mrpca_outlier, 0..1)"),
            schema={"type": "boolean", "default": False}),
        "orient": dict(title="normal orientation", description=(
            "sign of the written normals: 'up' (n_z >= 0), 'viewpoint' (toward "
            "viewpoint), 'mst' (propagation; clouds of one tile only), 'input' (each to "
            "the side of the input's own normal; inputs with normals only) or 'none'"),
            schema={"type": "string", "enum": list(METHODS), "default": "none"}),
        "viewpoint": dict(title="viewpoint", description=(
            "X, Y, Z the normals point toward (implies orient 'viewpoint')"),
            schema={"type": "array", "items": {"type": "number"}, "minItems": 3,
                    "maxItems": 3}),
        "classes": dict(title="classes to denoise", description=(
            "denoise only the points of these classifications (LAS codes, e.g. [2, 6]: "
            "ground and buildings, leaving vegetation as it is); the others are written "
            "unchanged, with normal (0, 0, 0) and outlier score 0; default: every point"),
            schema={"type": "array", "items": {"type": "integer", "minimum": 0,
                                               "maximum": 255}, "minItems": 1,
                    "uniqueItems": True}),
    }


def process_summary(base: str) -> ProcessSummary:
    return ProcessSummary(
        id=PROCESS_ID, title="Moving Robust PCA denoising", version="1.0.0",
        description="Denoise a point cloud (LAS/LAZ, PLY, XYZ/TXT/CSV, OFF): each point "
                    "is moved onto the surface that robust local PCA fits around it; the "
                    "output keeps every attribute and the input's point order.",
        jobControlOptions=["async-execute", "dismiss"],
        outputTransmission=["value", "reference"],
        links=[Link(href=_url(base, f"/processes/{PROCESS_ID}"), rel="self",
                    type="application/json")])


def process_description(base: str) -> ProcessDescription:
    """Every input (the cloud, each MRPCA parameter with its symbol, the output
    options) and both outputs."""
    fmts = formats()
    types = sorted({media_type(f) for f in fmts})
    inputs: dict[str, dict[str, Any]] = {
        "cloud": dict(title="point cloud", description=(
            "the cloud to denoise, by reference: {\"href\": \"/uploads/<id>\"} (POST "
            "/uploads first) or a path under the server's data root; formats: "
            + ", ".join(fmts)), minOccurs=1, maxOccurs=1,
            schema={"type": "object", "required": ["href"],
                    "properties": {"href": {"type": "string"}}},
            formats=[{"mediaType": t} for t in types]),
    }
    for spec in PARAMETERS:
        inputs[spec.name] = dict(title=spec.symbol or spec.name, description=spec.help,
                                 symbol=spec.symbol or None, minOccurs=0, maxOccurs=1,
                                 schema=param_schema(spec), range=spec.range_text())
    for name, doc in option_schemas().items():
        inputs[name] = dict(doc, minOccurs=0, maxOccurs=1)
    outputs = {
        "cloud": dict(title="denoised cloud", description=(
            "the input's points with new positions, every other attribute kept, in the "
            "input's order"),
            schema={"type": "string", "contentMediaType": types[0]},
            formats=[{"mediaType": t} for t in types]),
        "report": dict(title="statistics", description=(
            "per-iteration statistics of the run (mean and largest displacement, RPCA "
            "iterations, outlier fraction), the tiles and the tile-stages reused on "
            "resume"), schema={"type": "object", "contentMediaType": "application/json"}),
    }
    return ProcessDescription(**process_summary(base).model_dump(), inputs=inputs,
                              outputs=outputs)


def job_links(base: str, job: JobRecord) -> list[Link]:
    links = [Link(href=_url(base, f"/jobs/{job.id}"), rel="self", type="application/json"),
             Link(href=_url(base, "/jobs"), rel="up", type="application/json")]
    if job.state == "successful":
        fmt = job.options["format"]
        links += [Link(href=_url(base, f"/jobs/{job.id}/results"), rel=_REL + "results",
                       type=media_type(fmt), title="the denoised cloud"),
                  Link(href=_url(base, f"/jobs/{job.id}/results/report"), rel="describedby",
                       type="application/json", title="statistics of the run")]
    return links


def upload_info(up: UploadRecord) -> UploadInfo:
    """What ``POST /uploads`` answers: the upload's href, size, format and points."""
    return UploadInfo(id=up.id, href=f"/uploads/{up.id}", name=up.name, size=up.size,
                      format=up.format, points=up.points, created=_time(up.created))


def status_info(base: str, job: JobRecord) -> StatusInfo:
    """The OGC statusInfo of a job."""
    return StatusInfo(jobID=job.id, processID=job.process, status=job.state,
                      message=job.message or None, created=_time(job.created),
                      started=_time(job.started), finished=_time(job.finished),
                      updated=_time(job.updated), progress=int(job.progress),
                      links=job_links(base, job))
