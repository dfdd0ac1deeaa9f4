"""Merge: the owned points of every tile's last stage, back in the input's order.

Each tile's output is sorted by global id, so the points of an id range are one slice
of each tile's file: :func:`iter_merged` yields the cloud in id order, one range at a
time, holding only that range (and one row index per tile and range).
:func:`merge_arrays` assembles a whole in-memory result from it.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
from mrpca.core.errors import CorruptInput

from .errors import check_cancel
from .storage import RowReader, RunDir

__all__ = ["iter_merged", "merge_arrays", "merge_file"]


def iter_merged(run: RunDir, finals: dict[int, dict], n: int, origin,
                chunk: int) -> Iterator[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
    """Yield ``(start, positions, normals, outlier_score)`` for consecutive id ranges
    of ``chunk`` points; positions are back in the input's frame (``+ origin``)."""
    origin = np.asarray(origin, dtype=np.float64)
    edges = np.arange(0, n + chunk, chunk).clip(max=n)
    # each tile's row cuts from the first to the last range it has points in only, and
    # for each range a read of the tiles that have points there (found by review: every
    # tile's cuts of every range were kept, and every tile read for every range; an
    # input in scan order still has most tiles in most ranges)
    outs, spans, first, last = [], [], [], []
    for t in sorted(finals):
        o = RowReader(run.root / finals[t]["out"])
        cuts = o.column_cuts("id", edges, chunk)
        has = np.flatnonzero(np.diff(cuts) > 0)
        if not len(has):
            continue
        lo, hi = int(has[0]), int(has[-1])
        outs.append(o)
        spans.append(cuts[lo:hi + 2].copy())
        first.append(lo)
        last.append(hi)
    first_a, last_a = np.asarray(first, dtype=np.int64), np.asarray(last, dtype=np.int64)
    # every span in one array: tile i's cut of range b at flat[base[i] + b]
    flat = np.concatenate(spans) if spans else np.zeros(0, dtype=np.int64)
    sizes = np.array([len(s) for s in spans], dtype=np.int64)
    base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) - first_a \
        if spans else np.zeros(0, dtype=np.int64)
    del spans
    for b in range(len(edges) - 1):
        start, stop = int(edges[b]), int(edges[b + 1])
        if stop <= start:
            continue
        pos = np.empty((stop - start, 3))
        nrm = np.empty((stop - start, 3))
        score = np.empty(stop - start)
        filled = 0
        active = np.flatnonzero((first_a <= b) & (last_a >= b))
        lo_cut, hi_cut = flat[base[active] + b], flat[base[active] + b + 1]
        held = hi_cut > lo_cut
        for i, a, z in zip(active[held].tolist(), lo_cut[held].tolist(), hi_cut[held].tolist(),
                           strict=True):
            part = outs[i].read(a, z)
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


def merge_file(run: RunDir, finals: dict[int, dict], n: int, origin, src, dst, *,
               chunk: int, normals: bool = False, outlier_score: bool = False,
               orient: str = "none", viewpoint=None, cancel=None,
               classes: tuple[int, ...] | None = None) -> tuple[float, float]:
    """Write ``dst``: ``src`` with new X/Y/Z (and the optional normal / outlier-score
    dimensions), every other attribute copied, points in the input's order, streamed a
    chunk at a time; the file appears (atomically) only when complete.

    ``orient`` 'up', 'viewpoint' or 'input' (the writer's, from the source's own
    normals) is applied chunk by chunk (it is per point); 'mst' needs the whole cloud at
    once, so the caller allows it only for a one-tile cloud (``chunk >= n``).

    With ``classes`` the run's ``n`` points are those of ``src`` of these
    classifications (:mod:`mrpca.core.io.select`); every other point is written as it
    was, with normal (0, 0, 0) and outlier score 0.

    Returns the mean distance of the ``n`` denoised points from where they were in
    ``src``, and the largest.
    """
    from mrpca.core.io import open_writer
    from mrpca.core.orient import orient_normals

    origin = np.asarray(origin, dtype=np.float64)
    boxes = np.array([finals[t]["box_next"] for t in sorted(finals)])
    lo, hi = boxes[:, :3].min(axis=0) + origin, boxes[:, 3:].max(axis=0) + origin
    if classes is not None:
        from mrpca.core.io.select import SelectedReader

        with SelectedReader(src, classes) as sel:
            if sel.count != n:
                raise CorruptInput(f"{Path(src).name}: the file changed while it was "
                                   f"denoised")
            if sel.rest_bounds is not None:
                lo, hi = np.minimum(lo, sel.rest_bounds[0]), np.maximum(hi, sel.rest_bounds[1])

    def denoised():
        for _, pos, nrm, score in iter_merged(run, finals, n, origin, chunk):
            if normals and orient not in ("none", "input"):  # 'input': by the writer
                nrm = orient_normals(pos, nrm, orient, viewpoint=viewpoint)
            yield pos, nrm, score

    chunks = denoised() if classes is None else _with_the_rest(denoised(), src, classes, chunk)
    with open_writer(dst, src, normals=normals, outlier_score=outlier_score,
                     bounds=(lo, hi), orient_input=orient == "input") as w:
        for pos, nrm, score in chunks:
            check_cancel(cancel, f"while writing {Path(dst).name}")  # nothing written: atomic
            w.write(pos, normals=nrm if normals else None,
                    outlier_score=score if outlier_score else None)
    return w.moved_sum / max(n, 1), w.moved_max


def _with_the_rest(parts, src, classes: tuple[int, ...], chunk: int):
    """The whole file's chunks, in its order: the denoised points of ``classes`` (from
    ``parts``, in their order) where they are, every other point as it was (normal
    (0, 0, 0), outlier score 0)."""
    from mrpca.core.io.select import selection_chunks

    p = q = s = np.zeros((0, 3))
    at = 0  # rows of the denoised piece p, q, s already given out
    for xyz, chosen in selection_chunks(src, classes, chunk):
        pos, nrm, score = xyz, np.zeros_like(xyz), np.zeros(len(xyz))
        put = np.flatnonzero(chosen)
        while len(put):
            if at == len(p):
                p, q, s = next(parts)
                at = 0
            take = min(len(put), len(p) - at)
            rows, put = put[:take], put[take:]
            pos[rows], nrm[rows], score[rows] = p[at:at + take], q[at:at + take], s[at:at + take]
            at += take
        yield pos, nrm, score
