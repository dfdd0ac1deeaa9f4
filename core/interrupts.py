"""Ctrl-C and SIGTERM held off while native code runs in threads of its own.

scipy's ``cKDTree.query(..., workers=N)`` runs the query in N Python threads that the
calling thread joins. An interrupt raised in the caller during that join unwinds the call
and frees the arrays the threads are still writing into: the process then dies of a
segmentation fault instead of ending with the interrupt (``mrpca denoise`` interrupted:
exit -11 in about one interrupt in three, where 130 or 143 is due). :func:`tree_query`
holds SIGINT and SIGTERM for the length of such a call, on the main thread (signals
reach only it), and raises what was held once the threads have ended; elsewhere it is the
call itself. A query lasts well under a second per chunk, so an interrupt still takes
effect at once.
"""

from __future__ import annotations

import contextlib
import signal
import threading

__all__ = ["held_signals", "tree_query"]

_HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def held_signals():
    """Hold SIGINT and SIGTERM in the block (on the main thread; elsewhere a no-op), then
    deliver them to the handlers they had, in the order they came."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = {s: signal.getsignal(s) for s in _HELD}
    before = {s: h for s, h in before.items() if h is not None}  # not set from Python
    got: list[int] = []
    try:
        for s in before:
            signal.signal(s, lambda signum, frame: got.append(signum))
    except ValueError:  # not the main interpreter
        for s, h in before.items():
            signal.signal(s, h)
        yield
        return
    try:
        yield
    finally:
        for s, h in before.items():
            signal.signal(s, h)
        for s in dict.fromkeys(got):
            h = before[s]
            if callable(h):
                h(s, None)  # KeyboardInterrupt, the CLI's Terminated
            elif h == signal.SIG_DFL:
                signal.raise_signal(s)  # its default action, as if it came now


def tree_query(tree, x, **kw):
    """``tree.query(x, **kw)`` with SIGINT and SIGTERM held (:func:`held_signals`)."""
    with held_signals():
        return tree.query(x, **kw)
