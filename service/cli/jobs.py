"""``mrpca jobs``: the caller's jobs on a job server, newest first."""

from __future__ import annotations

import argparse

from .remote import add_server_arguments, client_from_args, print_status

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "jobs"
HELP = "list your jobs on a job server"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--status", choices=("accepted", "running", "successful", "failed",
                                        "dismissed"), help="only jobs in this state")
    p.add_argument("--limit", type=int, default=100, help="at most this many [default: 100]")
    p.add_argument("--json", action="store_true", help="print each statusInfo as JSON")
    add_server_arguments(p)


def run(args: argparse.Namespace) -> int:
    with client_from_args(args) as client:
        for job in client.jobs(status=args.status, limit=args.limit):
            print_status(job.last, as_json=args.json)
    return 0
