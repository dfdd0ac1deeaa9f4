"""``mrpca submit IN --server URL``: run a denoising job on a job server.

The algorithm and output options are those of ``mrpca denoise`` (taken from its
parser, validated the same way, before anything is sent); ``-o OUT`` waits for the job
and downloads the result, in OUT's format.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from . import denoise
from .remote import add_server_arguments, client_from_args, print_status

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
    denoise.add_reporting_arguments(p)


def run(args: argparse.Namespace) -> int:
    """Validate like ``mrpca denoise``, submit, and with --wait or -o follow the job."""
    args.output = args.out or Path(f"result{args.input.suffix}")
    job = denoise.job_from_args(args)
    inputs = dict(job.params.to_dict(), normals=job.normals, outlier_score=job.outlier_score,
                  orient=job.orient,
                  viewpoint=list(job.viewpoint) if job.viewpoint is not None else None)
    if args.out is not None:
        inputs["format"] = args.out.suffix.lower().lstrip(".")
    with client_from_args(args) as client:
        remote = client.submit(args.input, on_server=args.on_server, **inputs)
        if not (args.wait or args.out):
            print(remote.id)
            return 0
        show = args.progress if args.progress is not None else sys.stderr.isatty()
        st = remote.wait(progress=show)
        if args.out is not None:
            remote.download(args.out)
        if args.json:
            print_status(st, as_json=True)
        elif not args.quiet:
            where = f" -> {args.out}" if args.out is not None else ""
            print(f"job {remote.id} {st.status}{where}")
    return 0
