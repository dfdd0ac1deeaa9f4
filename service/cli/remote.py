"""What the job-server commands (``submit``, ``jobs``, ``status``, ``result``,
``dismiss``) share: the ``--server`` and ``--api-key`` options and printing a job.

A server's "an API key is required" (401) is said in the command line's terms: give
``--api-key`` or set ``MRPCA_API_KEY``."""

from __future__ import annotations

import argparse
import json
import os
import sys

from ..client import Client, JobStatus
from ..errors import AuthError

__all__ = ["add_server_arguments", "client_from_args", "print_status", "print_warnings",
           "status_fields"]

DEFAULT_SERVER = "http://127.0.0.1:8080"


def add_server_arguments(p: argparse.ArgumentParser) -> None:
    """``--server`` (MRPCA_SERVER), ``--api-key`` (MRPCA_API_KEY), ``--timeout``."""
    g = p.add_argument_group("server")
    g.add_argument("--server", metavar="URL", default=None,
                   help=f"the job server [MRPCA_SERVER; default: {DEFAULT_SERVER}]")
    g.add_argument("--api-key", metavar="KEY", default=None,
                   help="API key (sent as a Bearer token) [MRPCA_API_KEY]")
    g.add_argument("--timeout", type=float, default=30.0, metavar="SECONDS",
                   help="seconds for each request [default: 30]")


class CommandClient(Client):
    """A :class:`Client` whose auth errors name the command's options."""

    def __init__(self, url: str, api_key: str | None, timeout: float, key_from: str):
        super().__init__(url, api_key=api_key, timeout=timeout)
        self.key_from = key_from

    def __exit__(self, kind, exc, tb) -> None:
        self.close()
        if isinstance(exc, AuthError):
            if self.key_from:
                raise AuthError(f"the server does not accept the API key of {self.key_from}: "
                                f"give a key it has with --api-key KEY or MRPCA_API_KEY "
                                f"({exc})") from None
            raise AuthError("an API key is required by this server: give --api-key KEY or "
                            "set MRPCA_API_KEY") from None


def client_from_args(args: argparse.Namespace) -> Client:
    url = args.server or os.environ.get("MRPCA_SERVER") or DEFAULT_SERVER
    key, key_from = args.api_key, "--api-key"
    if not key:
        key, key_from = os.environ.get("MRPCA_API_KEY") or None, "MRPCA_API_KEY"
    return CommandClient(url, api_key=key, timeout=args.timeout,
                         key_from=key_from if key else "")


def status_fields(st: JobStatus) -> dict:
    """A job's statusInfo without its links (what ``--json`` prints)."""
    return {"jobID": st.id, "status": st.status, "progress": st.progress,
            "message": st.message, "created": st.created, "started": st.started,
            "finished": st.finished, "updated": st.updated}


def print_warnings(report: dict) -> None:
    """What the job's output format dropped or changed (the report's ``warnings``), on
    stderr as ``mrpca denoise`` prints it."""
    for said in report.get("warnings") or []:
        print(f"mrpca: warning: {said}", file=sys.stderr)


def print_status(st: JobStatus, as_json: bool = False, one_line: bool = False) -> None:
    """One line per job (or its statusInfo as JSON: indented, or with ``one_line`` on
    one line, so that a list of them is JSON Lines)."""
    if as_json:
        print(json.dumps(status_fields(st), indent=None if one_line else 2))
    else:
        print(f"{st.id}  {st.status:<10} {st.progress:>3}%  {st.created or '':<27} "
              f"{st.message}")
