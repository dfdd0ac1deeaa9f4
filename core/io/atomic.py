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


class AtomicFile:
    """A temporary file that becomes ``dst`` on :meth:`commit` and vanishes on :meth:`discard`.

    Parameters
    ----------
    dst : path
        the final destination; its folder must exist.
    """

    def __init__(self, dst: str | os.PathLike) -> None:
        self.dst = Path(dst)
        folder = self.dst.parent
        try:
            fd, name = tempfile.mkstemp(dir=folder, prefix=f".{self.dst.name}.", suffix=".part")
        except OSError as exc:
            raise MRPCAError(f"cannot write {self.dst}: {exc.strerror or exc}") from None
        os.close(fd)
        self.path = Path(name)
        self.done = False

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
