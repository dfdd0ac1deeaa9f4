"""``mrpca serve``: run the OGC API - Processes job server (uvicorn).

Every option is also an environment variable (:data:`mrpca.service.settings.SETTINGS`);
the option wins. The port is bound first, then the store, the cluster and the resumed
jobs are started, then the server listens on that socket: a server that cannot work (a
port in use, no scheduler, keys missing on a public address) stops at once with one
line saying why, before any worker process is started for nothing; so does one whose
``--data-dir`` another server is using (:func:`mrpca.service.app.hold_data_dir`).
"""

from __future__ import annotations

import argparse
import errno
import logging
import socket

from mrpca.core.errors import InvalidParameters

from ..errors import ServiceError
from ..settings import SETTINGS, Settings

__all__ = ["NAME", "HELP", "add_arguments", "run"]

NAME = "serve"
HELP = "run the job server (OGC API - Processes) over an embedded or given Dask cluster"


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``mrpca serve``: one per setting."""
    for s in SETTINGS:
        default = "" if s.default is None else f"; default: {s.default}"
        kw: dict = dict(dest=s.name, default=None, help=f"{s.help} [{s.env}{default}]")
        if s.name == "no_auth":
            kw["action"] = "store_true"
        else:
            kw["type"] = s.parse
            kw["metavar"] = "SECONDS" if s.parse.__name__ == "number of seconds" else \
                s.name.split("_")[-1].upper()
        p.add_argument(s.flag, **kw)
    p.add_argument("--log-level", default="info",
                   choices=("critical", "error", "warning", "info", "debug"),
                   help="server log level [default: info]")


def run(args: argparse.Namespace) -> int:
    """Check the settings, start the service, serve until interrupted."""
    import uvicorn

    from ..app import create_app

    settings = Settings.load(**{s.name: getattr(args, s.name) for s in SETTINGS})
    app = create_app(settings)
    logging.basicConfig(level=args.log_level.upper(), format="%(levelname)s: %(message)s")
    logging.getLogger("distributed").setLevel(max(logging.WARNING,
                                                  logging.getLogger().level))
    service = app.state.service
    sock = bind(settings.host, settings.port)
    try:
        service.start()
        mode = "API keys" if service.auth.enabled else "no auth"
        logging.getLogger("mrpca.service").info(
            "data dir %s, %s, %s", settings.data_dir,
            f"scheduler {settings.scheduler}" if settings.scheduler
            else "embedded LocalCluster", mode)
        server = uvicorn.Server(uvicorn.Config(app, host=settings.host, port=settings.port,
                                               log_level=args.log_level, lifespan="on"))
        server.run(sockets=[sock])
        if not server.started:
            raise ServiceError(f"the server on {_address(settings.host, settings.port)} "
                               f"stopped before it started (see the log above)")
    finally:
        sock.close()
        service.close()
    return 0


def _address(host: str, port: int) -> str:
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


def bind(host: str, port: int) -> socket.socket:
    """A TCP socket bound to ``host:port`` (not listening yet, so that nothing answers
    before the service has started); InvalidParameters saying why it cannot be."""
    where = _address(host, port)
    # the family uvicorn would bind: IPv6 for an address with a colon
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as uvicorn does
        sock.bind((host.strip("[]"), port))
    except OSError as exc:
        sock.close()
        if isinstance(exc, socket.gaierror):
            why = f"{host!r} is not an address of this machine ({exc.strerror or exc})"
        elif exc.errno == errno.EADDRINUSE:
            why = "the port is in use (another server?): choose another with --port or " \
                  "MRPCA_PORT"
        elif exc.errno == errno.EACCES:
            why = "permission denied (ports below 1024 need privileges)"
        elif exc.errno == errno.EADDRNOTAVAIL:
            why = "not an address of this machine"
        else:
            why = exc.strerror or str(exc)
        raise InvalidParameters(f"cannot serve on {where}: {why}") from None
    return sock
