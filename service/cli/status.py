"""``mrpca status ID``: a job's state, progress and message."""

from __future__ import annotations

import argparse

from .remote import add_server_arguments, client_from_args, print_status

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "status"
HELP = "show a job's status on a job server"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("job_id", metavar="ID", help="the job's ID")
    p.add_argument("--json", action="store_true",
                   help="print the job's status (jobID, status, progress, message and its "
                   "times: created, started, finished, updated) as JSON")
    add_server_arguments(p)


def run(args: argparse.Namespace) -> int:
    with client_from_args(args) as client:
        print_status(client.job(args.job_id).last, as_json=args.json)
    return 0
