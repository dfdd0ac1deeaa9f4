"""The tasks of a tiled run: pure functions of files in the work directory.

:func:`prepare_tile` measures a tile before stage 1 (its box, the K-th-neighbour
distances near its borders that size the first halo) and writes its border strip.
:func:`run_stage` is one outer MRPCA iteration of one tile: it gathers the owned points
and, from the neighbours' previous stage, the points that lie in the tile plus halo,
calls :func:`mrpca.core.iterate` on them, and writes the owned points' new positions,
normals and outlier scores with the exactness figures of :mod:`.halo`. The stages after
the last iteration (``spread_iterations`` of them, one per spreading move, then
``bilateral_passes``, one per bilateral pass) gather the same way and run
:func:`mrpca.core.spread.spread_once` or :func:`mrpca.core.bilateral.bilateral_once`
instead.

A task reads only files that no task rewrites (see :mod:`.storage`) and writes only
files named by its inputs, so running it twice (a worker killed, a resumed run) gives
the same files: the Dask graph may retry any task freely. A task creates no folder (the
driver makes each stage's): one still running after its caller removed the work
directory fails to write instead of leaving files there.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np
from mrpca.core import iterate
from mrpca.core.bilateral import bilateral_once
from mrpca.core.errors import TooFewPoints
from mrpca.core.knn import KnnIndex
from mrpca.core.spread import spread_once

from . import halo
from .bounds import Bounds, grow, intersecting, of_points, union
from .storage import OUT_DTYPE, RunDir, check_computes_as, load_array, save_array, write_json

__all__ = ["PrepareSpec", "StageSpec", "prepare_tile", "run_stage", "task_threads"]


def task_threads() -> int:
    """Threads a task may use: its Dask worker's thread count, else every core."""
    try:
        from distributed import get_worker

        return int(get_worker().state.nthreads)
    except (ImportError, ValueError, AttributeError):
        return os.cpu_count() or 1


def _limit_threads(n: int) -> None:
    """Keep the compiled RPCA kernel within the task's share of the machine."""
    try:
        import numba

        numba.set_num_threads(max(1, min(n, numba.config.NUMBA_NUM_THREADS)))
    except ImportError:  # pragma: no cover - numba is a dependency, the numpy path still works
        pass


@dataclass(frozen=True)
class PrepareSpec:
    """Inputs of :func:`prepare_tile`."""

    root: str
    tile: int
    k: int
    eps: float
    cloud: tuple[float, ...]     # the whole cloud's box (6 floats, local frame)
    axes: tuple[int, ...] = (0, 1, 2)  # the axes the plan split (2-D: x and y)
    computes_as: str = ""        # the run's storage.computes_as(engine) ('' unchecked)
    engine: str = "auto"


#: points of a tile whose kNN radius sets the band near its faces that prepare_tile measures
_SAMPLE = 2_000
#: the band: this many times the largest sampled radius
_BAND = 3.0


def _border_radius(xyz: np.ndarray, ids: np.ndarray, box: Bounds, cloud: Bounds, k: int,
                   axes: tuple[int, ...], threads: int) -> np.ndarray:
    """:func:`.halo.border_radius` measured on the points near the shared faces of the
    split ``axes`` only: a strided sample gives the typical radius, and only the band of
    _BAND times its largest value along those faces is queried (a sparser point further
    in is missed at worst, and then a stage's check widens the halo). The faces of the
    other axes (z of a 2-D plan, where a flat tile lies wholly within the band) take the
    largest radius measured."""
    index = KnnIndex(xyz, ids=ids, workers=threads)
    band = _BAND * float(index.query(k, np.arange(0, len(xyz), max(1, len(xyz) // _SAMPLE)))
                         .radius.max())
    split = np.zeros(6, dtype=bool)
    split[list(axes)] = True
    split[[3 + a for a in axes]] = True
    faces = halo.shared_faces(box, cloud) & split
    depth = np.hstack([xyz - box.lo_array, box.hi_array - xyz])
    near = np.flatnonzero(((depth <= band) & faces).any(axis=1))
    if not len(near):
        return np.zeros(6)
    r = halo.border_radius(box, cloud, xyz[near], index.query(k, near).radius)
    r[~faces] = np.where(halo.shared_faces(box, cloud)[~faces], r.max(), 0.0)
    return r


def prepare_tile(spec: PrepareSpec) -> dict:
    """Measure tile ``spec.tile`` on its original positions and write its border strip.

    Returns the summary (also written to disk): ``n``, ``box`` (tight box of the
    owned points), ``r_near`` (:func:`.halo.border_radius`: the largest K-th-neighbour
    distance near the faces shared with other tiles) and the strip's width ``rim_w``.
    """
    check_computes_as(spec.computes_as, spec.engine)
    started = time.time()
    run = RunDir(spec.root)
    threads = task_threads()
    recs = load_array(run.tile(spec.tile), mmap=False)
    xyz = np.ascontiguousarray(recs["xyz"])
    box = of_points(xyz)
    cloud = Bounds.from_list(spec.cloud)
    if box == cloud:  # a cloud of one tile needs no halo (nor the kNN to size it)
        r_near = np.zeros(6)
    else:
        r_near = _border_radius(xyz, recs["id"], box, cloud, min(spec.k, len(xyz)),
                                spec.axes, threads)
    rim_w = 2.0 * halo.INITIAL_FACTOR * float(np.max(r_near))
    keep = halo.rim_mask(box, rim_w, xyz)
    rim = np.zeros(int(keep.sum()), OUT_DTYPE)
    rim["id"], rim["xyz"], rim["normal"] = recs["id"][keep], xyz[keep], np.nan
    rim["fit"] = np.inf
    summary_path, rim_path = run.prepared(spec.tile)
    save_array(rim_path, rim, parents=False)
    summary = {"tile": spec.tile, "n": int(len(xyz)), "box": box.to_list(),
               "r_near": r_near.tolist(),
               "rim_w": rim_w, "rim": run.rel(rim_path), "rim_n": int(len(rim)),
               "started": started, "finished": time.time()}
    write_json(summary_path, summary, parents=False)
    return summary


@dataclass(frozen=True)
class StageSpec:
    """Inputs of :func:`run_stage` (paths are relative to ``root``)."""

    root: str
    tile: int
    stage: int
    h: tuple[float, ...]         # halo width of each face (6 floats)
    box: tuple[float, ...]       # tight box of the owned stage k-1 positions (6 floats)
    own: str | None              # own stage k-1 output; None at stage 1 (originals)
    sources: tuple[str, ...]     # neighbours' stage k-1 outputs or rims
    boxes: str                   # (n_tiles, 6) boxes of every tile at this stage
    rim_w: float                 # width of the border strip to write
    lam: float
    params: object               # mrpca.core.Params, passed through
    eps: float
    keep_score: bool = False     # report the first stage's outlier score, not this one's
    n_points: int = 0            # the whole cloud's point count (0: the tile's own)
    computes_as: str = ""        # the run's storage.computes_as(engine) ('' unchecked)


def _gather(spec: StageSpec, run: RunDir, box: Bounds):
    """Owned points and the halo, sorted by global id."""
    recs = load_array(run.tile(spec.tile), mmap=False)
    ids_o = recs["id"]
    original = np.ascontiguousarray(recs["xyz"])
    score_o = lev_o = None
    if spec.own is None:
        pos_o, nrm_o, fit_o = original, None, None
    else:
        own = load_array(run.root / spec.own, mmap=False)
        if not np.array_equal(own["id"], ids_o):
            raise RuntimeError(f"internal error: stage output {spec.own} does not match "
                               f"tile {spec.tile}")
        pos_o, nrm_o = np.ascontiguousarray(own["xyz"]), np.ascontiguousarray(own["normal"])
        fit_o = np.ascontiguousarray(own["fit"])
        score_o, lev_o = own["score"], own["level"]
    later = nrm_o is not None  # past stage 1: the neighbours' outputs, not their rims
    parts = [(ids_o, pos_o, nrm_o, fit_o, lev_o)]
    for src in spec.sources:
        a = load_array(run.root / src)
        sel = np.flatnonzero(halo.in_halo(box, spec.h, a["xyz"]))
        if len(sel):
            a = a[sel]
            parts.append((a["id"], a["xyz"], a["normal"] if later else None,
                          a["fit"] if later else None, a["level"] if later else None))
    ids = np.concatenate([p[0] for p in parts])
    order = np.argsort(ids, kind="stable")
    ids = ids[order]
    if len(ids) > 1 and not (np.diff(ids) > 0).all():
        raise RuntimeError(f"internal error: a point of tile {spec.tile}'s halo is owned twice")
    pos = np.concatenate([p[1] for p in parts])[order]

    def joined(i):
        return np.concatenate([p[i] for p in parts])[order] if later else None

    nrm, fit, lev = joined(2), joined(3), joined(4)
    targets = np.flatnonzero(order < len(ids_o))  # owned, in ascending id order
    return ids_o, original, pos_o, score_o, ids, pos, nrm, fit, lev, targets


def _boxes(spec: StageSpec, run: RunDir) -> tuple[np.ndarray, Bounds]:
    """Every tile's box at this stage, and the whole cloud's (their union)."""
    boxes = load_array(run.root / spec.boxes, mmap=False)
    return boxes, union(Bounds.from_list(b) for b in boxes)


def _needs_of_others(spec: StageSpec, boxes: np.ndarray, me: Bounds, pos_o: np.ndarray,
                     radius_o: np.ndarray) -> dict[str, list[float]]:
    """Check (a) for the other tiles: the halo each needs for this tile's points."""
    near = intersecting(boxes, grow(me, float(radius_o.max())))
    near[spec.tile] = False
    needs = {}
    for j in np.flatnonzero(near):
        need = halo.halo_needed_by(Bounds.from_list(boxes[j]), pos_o, radius_o, spec.eps)
        if need.any():
            needs[str(j)] = need.tolist()
    return needs


def run_stage(spec: StageSpec) -> dict:
    """Stage ``spec.stage`` (one outer MRPCA iteration, or one of the spreading moves
    after the last) of tile ``spec.tile``.

    Writes the owned points' new positions, normals and outlier scores, the border
    strip of the new positions, and a summary; returns the summary: the halo this tile
    needs for its own balls (``need_own``, check (b); ``need_fit`` the same ignoring the
    cloud's edge) and the halo each other tile needs for this tile's points
    (``need_of``, check (a)), the tight box of the new positions,
    halo and solve counts, and sums for the iteration's statistics.
    """
    check_computes_as(spec.computes_as, spec.params.engine)
    t0 = time.perf_counter()
    started = time.time()
    run = RunDir(spec.root)
    threads = task_threads()
    _limit_threads(threads)
    box = Bounds.from_list(spec.box)
    ids_o, original, pos_o, score_o, ids, pos, nrm, fit, lev, targets = _gather(spec, run, box)
    if spec.stage > spec.params.iterations:
        return _gather_stage(spec, run, box, t0, started, threads,
                             ids_o, pos_o, score_o, ids, pos, nrm, fit, lev, targets)

    def centre_filter(cand: np.ndarray, radius: np.ndarray) -> np.ndarray:
        return halo.reaches(box, pos[cand], radius, spec.eps)

    cand = halo.centre_candidates(box, spec.h, pos)  # the rest of the halo is context
    boxes, cloud = _boxes(spec, run)
    try:
        res = iterate(pos, original, nrm, spec.lam, spec.params, ids=ids, targets=targets,
                      centre_filter=centre_filter, candidates=cand, workers=threads,
                      iteration=spec.stage, prev_fit=fit, n_total=spec.n_points or None,
                      levels=lev)
    except TooFewPoints:
        return _too_few(spec, box, cloud, t0, started)
    solved = halo.reaches(box, pos, res.radius, spec.eps)
    need_own = halo.halo_needed_own(box, pos[solved], res.radius[solved], spec.eps, cloud)
    # what the balls need regardless of the cloud's edge: steadier from stage to stage
    need_fit = halo.halo_needed_own(box, pos[solved], res.radius[solved], spec.eps)
    if res.crease_radius is not None:
        # the crease step's fits, wider than K, are the owned points' balls too (last
        # stage only, so they need not steer a next stage's halo through need_fit)
        need_own = np.maximum(need_own, halo.halo_needed_own(
            box, pos[targets], res.crease_radius, spec.eps, cloud))
    if res.level_radius is not None:
        # the K levels, read this stage (the first), decide every candidate's K and so
        # whether its ball reaches the tile: each candidate's must be read whole
        near = np.isfinite(res.level_radius)
        need_own = np.maximum(need_own, halo.halo_needed_own(
            box, pos[near], res.level_radius[near], spec.eps, cloud))
    radius_o = res.radius[targets]
    need_of = _needs_of_others(spec, boxes, box, pos_o, radius_o)

    out = np.zeros(len(ids_o), OUT_DTYPE)
    score = score_o if spec.keep_score and score_o is not None else res.outlier_score
    # the last stage's normals are the output's: each point's own neighbourhood's (the
    # best-fitting ones steer the weights of a next stage only; see DenoiseResult)
    last = spec.stage == spec.params.iterations
    out["id"], out["xyz"], out["score"] = ids_o, res.positions, score
    out["normal"] = res.own_normals if last else res.normals
    out["fit"] = np.inf if res.best_fit is None else res.best_fit
    out["level"] = 0 if res.levels is None else res.levels[targets]
    return _finish(spec, run, t0, started, out, pos_o, len(ids) - len(ids_o), len(cand),
                   int(res.n_solved), need_own, need_fit, need_of, res.rpca_iters,
                   res.outlier_score)


def _too_few(spec: StageSpec, box: Bounds, cloud: Bounds, t0: float, started: float) -> dict:
    """The summary of an attempt whose tile and halo hold fewer points than a query of
    the whole cloud's count needs: nothing written, a wider halo asked for on every face
    short of the cloud's edge (:func:`.halo.halo_to_hold_more`), so that the driver runs
    the tile again (never with fewer points than the untiled run)."""
    need = halo.halo_to_hold_more(box, spec.h, spec.eps, cloud)
    if not (need > np.asarray(spec.h)).any():
        raise RuntimeError(f"internal error: tile {spec.tile}'s halo holds the whole cloud "
                           f"and still too few points for a query")
    return {"tile": spec.tile, "stage": spec.stage, "h": list(spec.h), "too_few": True,
            "need_own": need.tolist(), "need_fit": need.tolist(), "need_of": {},
            "seconds": time.perf_counter() - t0, "started": started, "finished": time.time()}


def _finish(spec: StageSpec, run: RunDir, t0: float, started: float, out: np.ndarray,
            pos_o: np.ndarray, n_halo: int, n_queried: int, n_solved: int,
            need_own: np.ndarray, need_fit: np.ndarray, need_of: dict,
            iters: np.ndarray, outlier_score: np.ndarray) -> dict:
    """Write a stage's output, its border strip and its summary; return the summary."""
    positions = out["xyz"]
    new_box = of_points(positions)
    summary_path, out_path, rim_path = run.output(spec.stage, spec.tile, spec.h)
    save_array(out_path, out, parents=False)  # the driver made the stage's folder
    save_array(rim_path, out[halo.rim_mask(new_box, spec.rim_w, positions)], parents=False)
    disp = np.linalg.norm(positions - pos_o, axis=1)
    summary = {
        "tile": spec.tile, "stage": spec.stage, "h": list(spec.h), "n": int(len(out)),
        "n_halo": int(n_halo), "n_queried": int(n_queried), "n_solved": int(n_solved),
        "need_own": need_own.tolist(), "need_fit": need_fit.tolist(), "need_of": need_of,
        "box_next": new_box.to_list(),
        "rim_w": spec.rim_w, "out": run.rel(out_path), "rim": run.rel(rim_path),
        "disp_sum": float(disp.sum()), "disp_max": float(disp.max()),
        "iters_sum": int(iters.sum()), "iters_max": int(iters.max(initial=0)),
        "score_sum": float(outlier_score.sum()),
        "seconds": time.perf_counter() - t0, "started": started, "finished": time.time(),
    }
    write_json(summary_path, summary, parents=False)
    return summary


def _gather_stage(spec: StageSpec, run: RunDir, box: Bounds, t0: float, started: float,
                  threads: int, ids_o, pos_o, score_o, ids, pos, nrm, fit, lev,
                  targets) -> dict:
    """A stage after the last outer iteration, from the previous stage's positions and
    normals of the tile and its halo: one move of :func:`mrpca.core.spread.spread_once`
    (the first ``spread_iterations`` of them), or one pass of
    :func:`mrpca.core.bilateral.bilateral_once` (the ``bilateral_passes`` after), of the
    owned points. A move depends only on the points within a ball about the point (the
    10-NN ball; the bilateral pass's, its neighbours' neighbourhoods: check (b), the balls
    inside the halo); it gathers from its neighbours and scatters nothing onto them, so
    no other tile needs this one's points for it (no check (a))."""
    if spec.stage > spec.params.iterations + spec.params.spread_iterations:
        moved, new_n, radius = bilateral_once(pos, nrm, ids=ids, targets=targets,
                                              workers=threads)
    else:
        moved, radius = spread_once(pos, nrm, ids=ids, targets=targets, workers=threads)
        new_n = nrm[targets]
    _, cloud = _boxes(spec, run)
    # a tile and halo too small for a query: the balls may reach anywhere in the cloud
    radius = np.where(np.isfinite(radius), radius,
                      float(np.linalg.norm(cloud.hi_array - cloud.lo_array)))
    need_own = halo.halo_needed_own(box, pos[targets], radius, spec.eps, cloud)
    need_fit = halo.halo_needed_own(box, pos[targets], radius, spec.eps)
    out = np.zeros(len(ids_o), OUT_DTYPE)
    out["id"], out["xyz"], out["score"] = ids_o, moved[targets], score_o
    out["normal"], out["fit"], out["level"] = new_n, fit[targets], lev[targets]
    return _finish(spec, run, t0, started, out, pos_o, len(ids) - len(ids_o), len(targets),
                   0, need_own, need_fit, {}, np.zeros(0, dtype=np.int64), score_o)
