"""Merge: the owned points of every tile's last stage, back in the input's order.

Each tile's output is sorted by global id, so the points of an id range are one slice
of each tile's (memory-mapped) file: :func:`iter_merged` yields the cloud in id order,
one range at a time, holding only that range. :func:`merge_arrays` assembles a whole
in-memory result from it.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from .storage import RunDir, load_array

__all__ = ["iter_merged", "merge_arrays"]


def iter_merged(run: RunDir, finals: dict[int, dict], n: int, origin,
                chunk: int) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield ``(start, positions, normals, outlier_score)`` for consecutive id ranges
    of ``chunk`` points; positions are back in the input's frame (``+ origin``)."""
    origin = np.asarray(origin, dtype=np.float64)
    outs = [load_array(run.root / finals[t]["out"]) for t in sorted(finals)]
    edges = np.arange(0, n + chunk, chunk).clip(max=n)
    cuts = [np.searchsorted(o["id"], edges) for o in outs]
    for b in range(len(edges) - 1):
        start, stop = int(edges[b]), int(edges[b + 1])
        if stop <= start:
            continue
        pos = np.empty((stop - start, 3))
        nrm = np.empty((stop - start, 3))
        score = np.empty(stop - start)
        filled = 0
        for o, c in zip(outs, cuts, strict=True):
            part = o[c[b]:c[b + 1]]
            if not len(part):
                continue
            j = part["id"] - start
            pos[j] = part["xyz"] + origin
            nrm[j] = part["normal"]
            score[j] = part["score"]
            filled += len(part)
        if filled != stop - start:
            raise RuntimeError(f"internal error: points {start}..{stop - 1} are owned "
                               f"{filled} times in total, not once each")
        yield start, pos, nrm, score


def merge_arrays(run: RunDir, finals: dict[int, dict], n: int, origin):
    """The whole result as arrays: (positions (N, 3), normals (N, 3), score (N,))."""
    parts = list(iter_merged(run, finals, n, origin, chunk=max(n, 1)))
    (_, pos, nrm, score), = parts
    return pos, nrm, score
