"""``mrpca jobs``: the caller's jobs on a job server, newest first, a page at a time
(``--limit``, ``--offset``); when the server has more than the page shows, a last line
on stderr says how many and the ``--offset`` of the next page."""

from __future__ import annotations

import argparse
import sys

from .remote import add_server_arguments, client_from_args, print_status

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "jobs"
HELP = "list your jobs on a job server"


def _count(low: int, high: int | None):
    """argparse type: a whole number in [low, high] (the server's own bounds, checked
    before it is asked)."""
    def convert(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            n = None
        if n is None or n < low or (high is not None and n > high):
            bounds = f"{low}-{high}" if high is not None else f"{low} or more"
            raise argparse.ArgumentTypeError(f"expected a whole number {bounds}, "
                                             f"got {text!r}")
        return n
    return convert


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--status", choices=("accepted", "running", "successful", "failed",
                                        "dismissed"), help="only jobs in this state")
    p.add_argument("--limit", type=_count(1, 1000), default=100,
                   help="at most this many (1-1000) [default: 100]")
    p.add_argument("--offset", type=_count(0, None), default=0,
                   help="skip this many of the newest first [default: 0]")
    p.add_argument("--json", action="store_true",
                   help="print each job's status (the fields of `mrpca status --json`) "
                   "as JSON, one a line (JSON Lines)")
    add_server_arguments(p)


def run(args: argparse.Namespace) -> int:
    with client_from_args(args) as client:
        page = client.jobs(status=args.status, limit=args.limit, offset=args.offset)
        for job in page:
            print_status(job.last, as_json=args.json, one_line=True)
    if page.more:
        shown = f"{page.offset + 1}-{page.offset + len(page)}" if page else "none"
        print(f"mrpca: {shown} of {page.total} jobs shown; the next ones: --offset "
              f"{page.offset + len(page)}", file=sys.stderr)
    return 0
