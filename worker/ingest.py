"""Ingest: cut a cloud into tile shards in the work directory.

Global ids are the points' indices in the input (the order the output is written in and
the kNN tie-break). Coordinates are stored in the cloud's local frame (minus the
bounding-box centre of :class:`mrpca.core.CloudFrame`), computed exactly as
:func:`mrpca.core.denoise` computes them, so a tile holds the same bits the untiled run
works on.

:func:`ingest_array` takes an in-memory cloud. :func:`ingest_file` streams a file in two
passes and never holds more than a chunk, a planning sample and the noise subsample
(about ``mrpca.core.noise.MAX_SAMPLE`` positions): pass 1 reads bounds,
count and a planning sample (:func:`planning_rows`; the tile plan is made from it; past
``mrpca.core.noise.MAX_SAMPLE`` points also the positions the noise subsample's cells
are read off); pass 2 computes the
moments for lambda (and the noise subsample an automatic K is chosen from) and appends
each chunk's points to their tiles' shards. :func:`check_input` is pass 1's checks alone
(readable, count, finite coordinates, enough points), for a caller that refuses a bad
file before it starts a job.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
from pathlib import Path

import numpy as np
from mrpca.core import CloudFrame
from mrpca.core.errors import CorruptInput, InvalidInput
from mrpca.core.moments import CloudMoments
from mrpca.core.mrpca import check_extent, check_point_count, check_spread
from mrpca.core.noise import (
    cell_every,
    distinct_positions,
    in_sample,
    patch_cells,
    sample_stride,
)
from mrpca.core.params import as_params

from .bounds import Bounds
from .errors import Cancelled, check_cancel
from .storage import (
    TILE_DTYPE,
    RunDir,
    append_raw,
    read_json,
    read_pickle,
    save_raw,
    write_json,
    write_pickle,
)
from .tiling import TilePlan, plan_tiles

__all__ = ["Ingested", "InputSummary", "check_input", "ingest_array", "ingest_file",
           "load_ingested", "bin_points", "chunk_points"]

# absolute tie margin of the exactness checks, relative to the cloud's size
_EPS_REL = 1e-12


@dataclasses.dataclass(frozen=True)
class Ingested:
    """A cloud cut into tiles: what the stages and the merge need to know."""

    n: int
    frame: CloudFrame
    plan: TilePlan
    counts: tuple[int, ...]
    eps: float

    @property
    def n_tiles(self) -> int:
        return len(self.plan)


def _eps(frame: CloudFrame) -> float:
    return _EPS_REL * max(frame.bbox_diagonal, math.ulp(1.0))


def _finish(run: RunDir, n: int, frame: CloudFrame, plan: TilePlan, counts) -> Ingested:
    ing = Ingested(n=n, frame=frame, plan=plan, counts=tuple(int(c) for c in counts),
                   eps=_eps(frame))
    write_pickle(run.frame, frame)
    write_json(run.manifest, {"complete": True, "n": n, "plan": plan.to_dict(),
                              "counts": list(ing.counts), "eps": ing.eps})
    return ing


def load_ingested(run: RunDir) -> Ingested | None:
    """The ingest recorded in ``run`` when it completed and its shards are all there."""
    m = read_json(run.manifest)
    frame = read_pickle(run.frame)
    if m is None or not m.get("complete") or not isinstance(frame, CloudFrame):
        return None
    plan = TilePlan.from_dict(m["plan"])
    counts = tuple(int(c) for c in m["counts"])
    for t in range(len(plan)):
        p = run.tile(t)
        if not p.exists() or p.stat().st_size != counts[t] * TILE_DTYPE.itemsize:
            return None
    return Ingested(n=int(m["n"]), frame=frame, plan=plan,
                    counts=counts, eps=float(m["eps"]))


def bin_points(ids: np.ndarray, local: np.ndarray, labels: np.ndarray, n_tiles: int,
               put) -> np.ndarray:
    """Group points by tile and hand each tile's records to ``put(tile, records)``
    (ids stay ascending within a tile); return the per-tile counts."""
    order = np.argsort(labels, kind="stable")
    counts = np.bincount(labels, minlength=n_tiles)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for t in np.flatnonzero(counts):
        sel = order[starts[t]:starts[t + 1]]
        recs = np.empty(len(sel), TILE_DTYPE)
        recs["id"], recs["xyz"] = ids[sel], local[sel]
        put(int(t), recs)
    return counts


def ingest_array(run: RunDir, points: np.ndarray, params, tile_points: int,
                 split: str) -> Ingested:
    """Cut an in-memory cloud (validated, (N, 3) float64) into tiles; the whole cloud
    plans the tiles."""
    frame = CloudFrame.of(points, params)
    local = points - np.asarray(frame.origin)
    plan = plan_tiles(local, len(points), tile_points, split)
    labels = plan.assign(local)
    counts = bin_points(np.arange(len(points), dtype=np.int64), local, labels, len(plan),
                        lambda t, recs: save_raw(run.tile(t), recs))
    if (counts == 0).any():
        raise RuntimeError("internal error: the tile plan left a tile empty")
    return _finish(run, len(points), frame, plan, counts)


# -- streaming a file ---------------------------------------------------------------------

#: points read per chunk at most (a chunk is also never larger than a tile)
CHUNK_POINTS = 1 << 20
#: planning sample: this many points per tile (and at least SAMPLE_MIN in all)
SAMPLE_PER_TILE = 2_000
SAMPLE_MIN = 200_000


def chunk_points(tile_points: int) -> int:
    """Points per read/write chunk for a run of ``tile_points`` per tile."""
    return max(1, min(int(tile_points), CHUNK_POINTS))


@dataclasses.dataclass(frozen=True)
class InputSummary:
    """What :func:`check_input` found in a point-cloud file."""

    count: int
    format: str
    bounds: Bounds | None  # tight box of the coordinates; None when not scanned
    scanned: bool          # every point was read, and every coordinate is finite


def _pass1(src: Path, params, *, scan: bool, chunk: int, tile_points: int | None = None,
           cells: bool = False, cancel=None, classes: tuple[int, ...] | None = None
           ) -> tuple[InputSummary, np.ndarray | None, np.ndarray | None]:
    """Pass 1: the header's count (checked against ``params``), then, if ``scan``, the
    bounds, the finiteness of every coordinate (counted over the whole file), for a run
    of ``tile_points`` per tile a planning sample (:func:`planning_rows`), and with
    ``cells`` the rows the noise sample's cells are read off (``in_sample(xyz, cell_every(n))`` of
    :mod:`mrpca.core.noise`, on the coordinates as read). With ``classes`` all of this is
    of the points of those classes alone (:mod:`mrpca.core.io.select`)."""
    from mrpca.core.io.base import NonFinite
    from mrpca.core.io.select import open_points

    try:
        with open_points(src, classes) as r:
            n, fmt = r.count, r.format
            if params is not None:
                check_point_count(n, params, src.name if classes is None else
                                  f"{src.name} (classes {', '.join(map(str, classes))})")
            if not scan:
                return InputSummary(n, fmt, None, False), None, None
            target = max(SAMPLE_MIN, SAMPLE_PER_TILE * math.ceil(n / tile_points)) \
                if tile_points else 0
            stride = max(1, math.ceil(n / target)) if target else 0
            every = cell_every(n) if cells and sample_stride(n) > 1 else 0
            lo = np.full(3, np.inf)
            hi = np.full(3, -np.inf)
            samples, cell_samples = [], []
            bad = NonFinite()
            for start, xyz in r.iter_chunks(chunk):
                # each chunk (found by review: a dismissed job read its input twice
                # before it stopped, 18.6 s and 127 MB of shards for 3M points)
                check_cancel(cancel, f"while reading {src.name}")
                if bad.any_in(start, xyz):  # counted over the whole file, said after
                    continue
                lo = np.minimum(lo, xyz.min(axis=0))
                hi = np.maximum(hi, xyz.max(axis=0))
                if stride:
                    samples.append(xyz[planning_rows(start, len(xyz), stride)])
                if every:
                    # distinct positions: a position repeated throughout takes a row a chunk
                    cell_samples.append(np.unique(xyz[in_sample(xyz, every)] + 0.0, axis=0))
    except OSError as exc:
        raise InvalidInput(f"{src.name}: cannot be read ({exc.strerror or exc})") from None
    bad.check(src.name)
    info = InputSummary(n, fmt, Bounds(tuple(lo.tolist()), tuple(hi.tolist())), True)
    return info, _joined(samples, stride), _joined(cell_samples, every)


#: Fibonacci hashing's multiplier (2^64 / the golden ratio)
_SPREAD = np.uint64(0x9E3779B97F4A7C15)


def planning_rows(start: int, m: int, stride: int) -> np.ndarray:
    """Which of the rows ``start .. start + m - 1`` the planning sample takes: about one
    in ``stride``, chosen by a hash of the row's index, not every ``stride``-th row
    (found by review: a file whose points alternate between two regions, as a scanner's
    channels in firing order, was sampled in one region only at stride 2, and the plan
    made a tile of 5.7x the points asked for). A function of the index alone: every
    chunking of the file takes the same rows."""
    idx = np.arange(start, start + m, dtype=np.uint64)
    with np.errstate(over="ignore"):
        h = (idx * _SPREAD) >> np.uint64(32)
    return np.flatnonzero(h % np.uint64(stride) == 0)


def _joined(parts: list[np.ndarray], wanted: int) -> np.ndarray | None:
    """The rows of a pass's sample, one array (None where it was not taken)."""
    if not wanted:
        return None
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def check_input(src: str | Path, params=None, *, scan: bool = True,
                classes: tuple[int, ...] | None = None) -> InputSummary:
    """Check a point-cloud file the way :func:`mrpca.worker.denoise_file` does before it
    starts (its first pass), without denoising.

    Parameters
    ----------
    src : path
    params : mrpca.core.Params, optional
        when given, the cloud must have enough points for them
        (:func:`mrpca.core.mrpca.min_points`).
    scan : bool
        read every point: the bounds, and refuse NaN/Inf coordinates (counted over the
        whole file). Without it only the header is read (format and count).
    classes : tuple of int, optional
        of the points of these classifications alone (checked:
        :func:`mrpca.core.io.select.check_classes`); their count, and bounds.

    Returns
    -------
    InputSummary

    Raises
    ------
    UnsupportedFormat, CorruptInput, InvalidInput
        naming the file; InvalidParameters for ``params`` that are no Params.
    """
    params = None if params is None else as_params(params)
    return _pass1(Path(src), params, scan=scan, chunk=CHUNK_POINTS, classes=classes)[0]


def ingest_file(run: RunDir, src: str | Path, params, tile_points: int,
                split: str, cancel=None, classes: tuple[int, ...] | None = None) -> Ingested:
    """Stream a point-cloud file into tile shards in two passes (see the module
    docstring); memory is a chunk plus the planning and noise samples, whatever the
    file's size. ``cancel`` (a threading.Event) is checked each chunk. With ``classes``
    the cloud is the points of those classes alone, their ids their indices among
    themselves."""
    from mrpca.core.io.select import open_points

    src = Path(src)
    chunk = chunk_points(tile_points)
    # past MAX_SAMPLE points the noise subsample is whole cells, read off in pass 1
    info, sample, cell_sample = _pass1(src, params, scan=True, chunk=chunk,
                                       tile_points=tile_points,
                                       cells=CloudFrame.needs_sample(params), cancel=cancel,
                                       classes=classes)
    n, lo, hi = info.count, info.bounds.lo_array, info.bounds.hi_array
    check_extent(lo, hi, src.name)
    origin = 0.5 * (lo + hi)
    plan = plan_tiles(sample - origin, n, tile_points, split)

    partial = run.root / "tiles.partial"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir(parents=True)
    moments = CloudMoments()  # exact: the same bits as the in-memory CloudFrame.of
    counts = np.zeros(len(plan), dtype=np.int64)
    # the frame's noise subsample: the points in_sample picks (by position, so chunk by
    # chunk as of the whole cloud), in id order, each chunk's distinct positions once
    # with their counts (one position repeated throughout a file takes a row per chunk,
    # not one per copy)
    stride = sample_stride(n) if CloudFrame.needs_sample(params) else 0
    cells = patch_cells(cell_sample - origin, cell_every(n), lo, hi) \
        if cell_sample is not None else None
    noise_sample, noise_counts = [], []
    with open_points(src, classes) as r:
        if r.count != n:
            raise CorruptInput(f"{src.name}: the file changed while it was being read")
        for start, xyz in r.iter_chunks(chunk):
            try:
                check_cancel(cancel, f"while reading {src.name} into tiles")
            except Cancelled:  # the shards so far go with it
                shutil.rmtree(partial, ignore_errors=True)
                raise
            local = xyz - origin
            moments.add(local)
            ids = np.arange(start, start + len(xyz), dtype=np.int64)
            if stride:
                pos, cnt = distinct_positions(local[in_sample(local, stride, cells)])
                noise_sample.append(pos)
                noise_counts.append(cnt)
            counts += bin_points(ids, local, plan.assign(local), len(plan),
                                 lambda t, recs: append_raw(partial / run.tile(t).name, recs))
    if counts.sum() != n or (counts == 0).any():
        raise CorruptInput(f"{src.name}: the file changed while it was being read")
    check_spread(moments.covariance(), src.name)
    shutil.rmtree(run.tiles_dir, ignore_errors=True)
    os.replace(partial, run.tiles_dir)
    # the chunks' distinct positions, merged where one repeats across chunks by the
    # estimate itself (estimate_noise)
    frame = CloudFrame.from_moments(
        n, lo, hi, moments.sum_, moments.sumsq, params,
        sample=np.concatenate(noise_sample) if stride else None,
        sample_counts=np.concatenate(noise_counts) if stride else None, sample_cells=cells)
    return _finish(run, n, frame, plan, counts)
