"""All-or-nothing output files: write to a temporary file beside the destination, rename.

The temporary file lives in the destination's folder (a rename across file systems is
not atomic), is named ``.<name>.<random>.part`` so that it is recognisably ours, and is
removed on any failure, so a destination either holds the complete new file or is
untouched.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from ..errors import MRPCAError

__all__ = ["AtomicFile"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _temporary(dst: Path) -> Path:
    """A new empty ``.<name>.<random>.part`` file in ``dst``'s folder."""
    fd, name = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".part")
    os.close(fd)
    return Path(name)


class AtomicFile:
    """A temporary file that becomes ``dst`` on :meth:`commit` and vanishes on :meth:`discard`.

    Parameters
    ----------
    dst : path
        the final destination; its folder must exist.
    """

    def __init__(self, dst: str | os.PathLike) -> None:
        self.dst = Path(dst)
        try:
            self.path = _temporary(self.dst)
        except OSError as exc:
            raise MRPCAError(f"cannot write {self.dst}: {exc.strerror or exc}") from None
        self.done = False

    @staticmethod
    def probe(dst: str | os.PathLike) -> None:
        """Make and remove a temporary file beside ``dst``: an OSError if its folder does
        not take new files (read-only file systems and the like, whatever the
        permission bits say; root passes every ``os.access`` check)."""
        _temporary(Path(dst)).unlink()

    def commit(self) -> None:
        """Move the finished temporary file into place (with the usual file permissions)."""
        try:
            # mkstemp creates the file 0600; give it what a plain open() would have
            os.chmod(self.path, 0o666 & ~_umask())
            os.replace(self.path, self.dst)
        except OSError as exc:
            self.discard()
            raise MRPCAError(f"cannot write {self.dst}: {exc.strerror or exc}") from None
        self.done = True

    def discard(self) -> None:
        """Remove the temporary file (idempotent)."""
        if not self.done:
            self.done = True
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
