"""``mrpca result ID OUT``: download a finished job's denoised cloud."""

from __future__ import annotations

import argparse
from pathlib import Path

from .remote import add_server_arguments, client_from_args, print_warnings

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "result"
HELP = "download a finished job's result from a job server"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("job_id", metavar="ID", help="the job's ID")
    p.add_argument("output", type=Path, metavar="OUT",
                   help="where to write the cloud (in the format the job wrote)")
    p.add_argument("--wait", action="store_true", help="wait for the job to finish first")
    add_server_arguments(p)


def run(args: argparse.Namespace) -> int:
    with client_from_args(args) as client:
        job = client.job(args.job_id)
        job.download(args.output, wait=args.wait)  # OUT checked before the wait
        print_warnings(job.report())
    print(f"job {args.job_id} -> {args.output}")
    return 0
