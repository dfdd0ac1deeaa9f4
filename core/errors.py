"""The exception tree shared by every layer of mrpca.

::

    MRPCAError              base of everything mrpca raises on purpose
    ├── InvalidParameters   a parameter outside its range (names it, its value, the range)
    ├── InvalidInput        the points cannot be denoised (too few, NaN, on one line)
    ├── UnsupportedFormat   a file extension or format variant mrpca cannot read or write
    └── CorruptInput        a file that claims a format but cannot be read (truncated...)

    MRPCAWarning            base of every warning mrpca gives on purpose: the run goes on,
    │                       and the user should know (the CLI prints it as one line, the
    │                       service puts it on the job)
    └── FormatWarning       something of a file changed or dropped to write it (mrpca.core.io)

Higher layers add their own subclasses (the service's ``JobNotFound``, ``AuthError`` ...),
always under :class:`MRPCAError`, so that one ``except MRPCAError`` catches every
expected failure; the CLI maps each to an exit code and one line, the service to an
HTTP status.
"""

from __future__ import annotations

__all__ = [
    "MRPCAError",
    "InvalidParameters",
    "InvalidInput",
    "UnsupportedFormat",
    "CorruptInput",
    "TooFewPoints",
    "MRPCAWarning",
]


class MRPCAError(Exception):
    """Base class of every error mrpca raises deliberately."""

    #: exit status used by the CLI for this kind of error
    exit_code: int = 1


class InvalidParameters(MRPCAError, ValueError):
    """A parameter is outside its allowed range."""

    exit_code = 2


class InvalidInput(MRPCAError, ValueError):
    """The point cloud itself cannot be denoised (too few points, NaN/Inf, all identical or
    on one line)."""

    exit_code = 3


class UnsupportedFormat(MRPCAError, ValueError):
    """A file format (by extension or by variant) that mrpca does not read or write."""

    exit_code = 4


class CorruptInput(MRPCAError, ValueError):
    """A file that claims a supported format but cannot be read."""

    exit_code = 5


class MRPCAWarning(UserWarning):
    """Base class of every warning mrpca gives deliberately: the run goes on, and its user
    should know (a noise width far above the measured noise, tiles whose halos cost more
    than they own, a file's attribute dropped to write it)."""


class TooFewPoints(Exception):
    """Not a failure: a tile and its halo hold fewer points than a query of the whole
    cloud's count needs (``needed`` of them; ``held``). The tiled stage answers it by
    widening the halo and running again (``mrpca.worker.stages``), never by solving
    with fewer points than the untiled run; an untiled run, which holds every point,
    never raises it."""

    def __init__(self, needed: int, held: int):
        super().__init__(f"a tile and its halo hold {held} points, fewer than the {needed} "
                         f"nearest a query needs")
        self.needed, self.held = int(needed), int(held)
