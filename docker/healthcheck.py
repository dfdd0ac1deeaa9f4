#!/usr/bin/env python3
"""Container health check: GET one URL, exit 0 on HTTP 200 and 1 otherwise.

The image installs it as ``mrpca-healthcheck`` (standard library only, so it runs in
every container of the image: the api, the Dask scheduler and the workers)::

    mrpca-healthcheck                                 # the api: /healthz on MRPCA_PORT
    mrpca-healthcheck http://localhost:8787/health    # a Dask scheduler or worker

It prints one line saying what failed, which ``docker inspect`` shows as the last
health log.
"""

from __future__ import annotations

import os
import sys
import urllib.error
import urllib.request

TIMEOUT_S = 5.0


def default_url() -> str:
    """The api's liveness route on this container's port (``MRPCA_PORT``, else 8080)."""
    return f"http://127.0.0.1:{os.environ.get('MRPCA_PORT') or 8080}/healthz"


def check(url: str, timeout: float = TIMEOUT_S) -> str | None:
    """None when ``url`` answers 200, else why not (one line)."""
    try:
        with urllib.request.urlopen(url, timeout=timeout) as r:
            if r.status == 200:
                return None
            return f"{url}: HTTP {r.status}"
    except urllib.error.HTTPError as exc:
        return f"{url}: HTTP {exc.code}"
    except (urllib.error.URLError, OSError) as exc:
        return f"{url}: {getattr(exc, 'reason', exc)}"


def main(argv: list[str]) -> int:
    if len(argv) > 1 or (argv and argv[0].startswith("-")):
        print("usage: mrpca-healthcheck [URL]", file=sys.stderr)
        return 2
    url = argv[0] if argv else default_url()
    problem = check(url)
    if problem is not None:
        print(f"unhealthy: {problem}", file=sys.stderr)
        return 1
    print(f"healthy: {url}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
