"""Errors of the worker layer (subclasses of :class:`mrpca.core.errors.MRPCAError`).

::

    MRPCAError
    ├── Cancelled            the caller's cancel event was set; the work directory keeps
    │                        every finished tile-stage, so a rerun resumes
    ├── ClusterUnavailable   the Dask scheduler named by ``scheduler=`` cannot be reached
    │                        (``transient``: it may answer again), or its workers differ
    ├── RunBusy              another process is running the same job in the same
    │                        ``work_dir`` (the two would remove each other's files)
    └── WorkerLost           a task's worker died on every try (out of memory?); the work
                             directory keeps every finished tile-stage
"""

from __future__ import annotations

from mrpca.core.errors import MRPCAError

__all__ = ["Cancelled", "ClusterUnavailable", "RunBusy", "WorkerLost", "check_cancel"]


class Cancelled(MRPCAError):
    """The run was cancelled (``cancel`` event set) before it finished."""

    exit_code = 130


def check_cancel(cancel, when: str) -> None:
    """Cancelled, "cancelled ``when``", where ``cancel`` (a threading.Event, or None) is
    set: the driver between tile-stages, the passes over a file each chunk."""
    if cancel is not None and cancel.is_set():
        raise Cancelled(f"cancelled {when}")


class ClusterUnavailable(MRPCAError):
    """The Dask scheduler given by address cannot be reached, or has no workers, or its
    workers would not compute as this process does (other mrpca code; numba on one side
    only).

    ``transient`` says whether the cluster may come back as it is: a scheduler that does
    not answer, that has no workers, or whose connection was lost (a restart), as
    against a cluster whose workers run other code, which waiting does not mend. The job
    server waits out a transient one (``--scheduler-wait``) and resumes the job."""

    exit_code = 6

    def __init__(self, message: str, *, transient: bool = False):
        super().__init__(message)
        self.transient = transient

    def __reduce__(self):  # raised on a worker, it crosses to the client pickled
        return _cluster_unavailable, (str(self), self.transient)


def _cluster_unavailable(message: str, transient: bool) -> ClusterUnavailable:
    return ClusterUnavailable(message, transient=transient)


class RunBusy(MRPCAError):
    """Another process holds the lock of this run's folder in the work directory."""

    exit_code = 13


class WorkerLost(MRPCAError):
    """Dask gave up on a task after its worker died on every allowed try."""

    exit_code = 7
