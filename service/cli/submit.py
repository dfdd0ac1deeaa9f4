"""``mrpca submit IN --server URL``: run a denoising job on a job server.

The algorithm and output options are those of ``mrpca denoise`` (taken from its
parser, validated the same way, before anything is sent); ``-o OUT`` waits for the job
and downloads the result, in OUT's format. Without ``-o`` the result keeps IN's format,
so IN is checked first (an unsupported format is named as IN), then the output options
against that format.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

from mrpca.core.errors import UnsupportedFormat
from mrpca.core.io import check_source, codec_for, require_file_normals

from . import denoise
from .remote import (
    add_server_arguments,
    client_from_args,
    print_status,
    print_warnings,
    status_fields,
)

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "submit"
HELP = "submit a denoising job to a job server (mrpca serve)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mrpca submit``."""
    p.add_argument("input", type=Path, metavar="IN",
                   help="a local point cloud (uploaded), or with --on-server a path under "
                        "the server's data root")
    p.add_argument("-o", "--output", dest="out", type=Path, metavar="OUT",
                   help="wait, then download the result here (its extension chooses the "
                        "format) [default: the input's format, not downloaded]")
    p.add_argument("--wait", action="store_true",
                   help="wait for the job to finish (implied by -o)")
    p.add_argument("--on-server", action="store_true",
                   help="IN is a path under the server's data root, not a local file")
    add_server_arguments(p)
    denoise.add_algorithm_arguments(p)
    denoise.add_reporting_arguments(
        p, json_help="print the job's status as JSON; with --wait or -o, once it has "
                     "finished, with the run's report (its per-iteration statistics)")


def _job(args: argparse.Namespace) -> denoise.DenoiseJob:
    """``mrpca denoise``'s checks; without -o, of IN and of a stand-in output of IN's
    name and format in a temporary folder (nothing is written where the user is)."""
    if args.out is not None:
        args.output = args.out
        return denoise.job_from_args(args)
    try:  # the result is in IN's format: say so in IN's name, not a stand-in's
        codec_for(args.input) if args.on_server else check_source(args.input)
    except UnsupportedFormat as exc:
        reason = str(exc).partition(": ")[2] or str(exc)
        raise UnsupportedFormat(f"{args.input}: {reason}") from None
    with tempfile.TemporaryDirectory(prefix="mrpca-submit-") as tmp:
        args.output = Path(tmp) / args.input.name
        return denoise.job_from_args(args)


def _check_own_normals(job: denoise.DenoiseJob, on_server: bool) -> None:
    """--orient input keeps the sides of IN's own normals: an IN here without them is
    refused before the upload, as ``mrpca denoise`` refuses it before the work (the
    server checks a path of its own)."""
    if job.orient == "input" and not on_server:
        require_file_normals(job.src)


def run(args: argparse.Namespace) -> int:
    """Validate like ``mrpca denoise``, submit, and with --wait or -o follow the job."""
    job = _job(args)
    _check_own_normals(job, args.on_server)
    # what was given only: the server's own defaults for the rest (and a server of
    # another version takes every parameter this one does not know it has)
    preset, inputs = denoise.given_params(args)
    if preset != "default":
        inputs["preset"] = preset
    if job.normals:
        inputs["normals"] = True
    if job.outlier_score:
        inputs["outlier_score"] = True
    if job.orient != "none":
        inputs["orient"] = job.orient
    if job.viewpoint is not None:
        inputs["viewpoint"] = list(job.viewpoint)
    if job.classes is not None:
        inputs["classes"] = list(job.classes)
    if args.out is not None:
        inputs["format"] = args.out.suffix.lower().lstrip(".")
    with client_from_args(args) as client:
        remote = client.submit(args.input, on_server=args.on_server, **inputs)
        if not (args.wait or args.out):
            if args.json:
                print_status(remote.last or remote.status(), as_json=True)
            else:
                print(remote.id)
            return 0
        show = args.progress if args.progress is not None else sys.stderr.isatty()
        st = remote.wait(progress=show)  # JobFailed, JobDismissed unless it succeeded
        if args.out is not None:
            remote.download(args.out)
        report = remote.report()
        print_warnings(report)
        if args.json:
            print(json.dumps({**status_fields(st), "report": report}, indent=2))
        elif not args.quiet:
            where = f" -> {args.out}" if args.out is not None else ""
            print(f"job {remote.id} {st.status}{where}")
        elif args.out is None:  # the job's ID is the one way to its result: as without --wait
            print(remote.id)
    return 0
