"""A one-line text progress bar for the terminal (no dependency)."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["ProgressBar"]


class ProgressBar:
    """Redraws one line on ``stream``: ``[#####-----] 2/5 label  detail  12.3 s``; on a
    stream that is not a terminal (a log file) it writes that line once per step
    instead, without the terminal's redraw codes.

    Parameters
    ----------
    label : str
        what is counted ("iterations").
    stream : text stream
        default ``sys.stderr``.
    width : int
        characters of the bar itself.
    """

    def __init__(self, label: str, stream: TextIO | None = None, width: int = 30):
        self.label, self.width = label, width
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.perf_counter()
        self.drawn = False
        isatty = getattr(self.stream, "isatty", None)
        self.tty = bool(isatty and isatty())
        self.last = None

    def update(self, done: int, total: int, detail: str = "") -> None:
        """Draw the bar at ``done`` of ``total``."""
        frac = 0.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        full = int(round(frac * self.width))
        bar = "#" * full + "-" * (self.width - full)
        secs = time.perf_counter() - self.start
        text = f"[{bar}] {done}/{total} {self.label}"
        if detail:
            text += f"  {detail}"
        if not self.tty:
            if (done, total) != self.last:
                self.stream.write(f"{text}  {secs:.1f} s\n")
                self.stream.flush()
                self.last = (done, total)
            return
        self.stream.write(f"\r{text}  {secs:.1f} s\x1b[K")
        self.stream.flush()
        self.drawn = True

    def note(self, text: str) -> None:
        """Show ``text`` in the bar's place until the first step (what runs before it)."""
        secs = time.perf_counter() - self.start
        if not self.tty:
            self.stream.write(f"{text}  {secs:.1f} s\n")
        else:
            self.stream.write(f"\r{text}  {secs:.1f} s\x1b[K")
            self.drawn = True
        self.stream.flush()

    def close(self) -> None:
        """End the line (if anything was drawn)."""
        if self.drawn:
            self.stream.write("\n")
            self.stream.flush()
            self.drawn = False

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
