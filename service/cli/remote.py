"""What the job-server commands (``submit``, ``jobs``, ``status``, ``result``,
``dismiss``) share: the ``--server`` and ``--api-key`` options and printing a job."""

from __future__ import annotations

import argparse
import json
import os

from ..client import Client, JobStatus

__all__ = ["add_server_arguments", "client_from_args", "print_status"]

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


def client_from_args(args: argparse.Namespace) -> Client:
    url = args.server or os.environ.get("MRPCA_SERVER") or DEFAULT_SERVER
    key = args.api_key or os.environ.get("MRPCA_API_KEY") or None
    return Client(url, api_key=key, timeout=args.timeout)


def print_status(st: JobStatus, as_json: bool = False) -> None:
    """One line per job (or its statusInfo as JSON)."""
    if as_json:
        print(json.dumps({"jobID": st.id, "status": st.status, "progress": st.progress,
                          "message": st.message, "created": st.created,
                          "started": st.started, "finished": st.finished,
                          "updated": st.updated}, indent=2))
    else:
        print(f"{st.id}  {st.status:<10} {st.progress:>3}%  {st.created or '':<27} "
              f"{st.message}")
