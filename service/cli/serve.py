"""``mrpca serve``: run the OGC API - Processes job server (uvicorn).

Every option is also an environment variable (:data:`mrpca.service.settings.SETTINGS`);
the option wins. The store, the cluster and the resumed jobs are started before the
server binds its port, so a server that cannot work (no scheduler, keys missing on a
public address) stops at once with one line saying why.
"""

from __future__ import annotations

import argparse
import logging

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
            kw["metavar"] = s.name.split("_")[-1].upper()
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
    service.start()
    mode = "API keys" if service.auth.enabled else "no auth"
    logging.getLogger("mrpca.service").info(
        "data dir %s, %s, %s", settings.data_dir,
        f"scheduler {settings.scheduler}" if settings.scheduler else "embedded LocalCluster",
        mode)
    try:
        uvicorn.run(app, host=settings.host, port=settings.port, log_level=args.log_level,
                    lifespan="on")
    finally:
        service.close()
    return 0
