"""Errors of the worker layer (subclasses of :class:`mrpca.core.errors.MRPCAError`).

::

    MRPCAError
    ├── Cancelled            the caller's cancel event was set; the work directory keeps
    │                        every finished tile-stage, so a rerun resumes
    └── ClusterUnavailable   the Dask scheduler named by ``scheduler=`` cannot be reached
"""

from __future__ import annotations

from mrpca.core.errors import MRPCAError

__all__ = ["Cancelled", "ClusterUnavailable"]


class Cancelled(MRPCAError):
    """The run was cancelled (``cancel`` event set) before it finished."""

    exit_code = 130


class ClusterUnavailable(MRPCAError):
    """The Dask scheduler given by address cannot be reached, or has no workers."""

    exit_code = 6
