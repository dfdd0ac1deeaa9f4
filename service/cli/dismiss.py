"""``mrpca dismiss ID``: cancel a job (if it runs) and remove its files."""

from __future__ import annotations

import argparse

from .remote import add_server_arguments, client_from_args, print_status

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "dismiss"
HELP = "dismiss a job on a job server (cancels it, removes its files)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("job_id", metavar="ID", help="the job's ID")
    add_server_arguments(p)


def run(args: argparse.Namespace) -> int:
    with client_from_args(args) as client:
        print_status(client.job(args.job_id).dismiss())
    return 0
