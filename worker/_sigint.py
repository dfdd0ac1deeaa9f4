"""Preloaded into each worker process of :func:`mrpca.worker.cluster.local_client`: the
worker ignores SIGINT. A terminal's Ctrl-C reaches the whole foreground process group,
and each worker's KeyboardInterrupt traceback buried the one line the CLI prints for it;
the process that started the workers gets the Ctrl-C too, and stops them."""

from __future__ import annotations

import signal


def dask_setup(worker) -> None:  # the preload hook (distributed calls it at start)
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the process's main thread: no signal is handled here
        pass
