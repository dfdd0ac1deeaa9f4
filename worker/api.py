"""The worker's public entry points: :func:`denoise_tiled` (an in-memory cloud) and
:func:`denoise_file` (a file of any size, streamed)."""

from __future__ import annotations

import contextlib
import numbers
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from mrpca.core import CloudFrame, DenoiseResult, IterationStats, MRPCAWarning, Params
from mrpca.core.errors import CorruptInput, InvalidParameters
from mrpca.core.io import (
    FormatWarning,
    check_output,
    has_normals,
    make_folder,
    open_reader,
    require_file_normals,
)
from mrpca.core.io.select import check_classes
from mrpca.core.mrpca import validate_points, width_warnings
from mrpca.core.orient import orient_normals, written_normals
from mrpca.core.params import as_params
from mrpca.core.rpca import numba_version, use_numba

from .cluster import (
    check_worker_count,
    check_workers,
    probe_scheduler,
    runner_for,
)
from .graph import Outcome, drive
from .ingest import (
    Ingested,
    check_input,
    chunk_points,
    ingest_array,
    ingest_file,
    load_ingested,
)
from .merge import merge_arrays, merge_file
from .storage import RunDir, array_identity, file_identity, run_key
from .tiling import check_split, check_tile_points

__all__ = ["DEFAULT_TILE_POINTS", "FileResult", "TiledResult", "denoise_file", "denoise_tiled"]

#: default target of points per tile
DEFAULT_TILE_POINTS = 1_000_000

ProgressFn = Callable[[int, int, dict], None]


@dataclass
class TiledResult(DenoiseResult):
    """:class:`mrpca.core.DenoiseResult` of a tiled run, with the run's figures.

    Attributes (beyond DenoiseResult's)
    -----------------------------------
    tiles : int
    halo_overhead : list of float
        per stage (the outer iterations, then one per spreading move and one per
        bilateral pass), halo points / owned points over all tiles.
    reruns : int
        tile-stages rerun because their halo was too narrow.
    reused : int
        tile-stages found finished in the work directory (a resumed run).
    seconds : float
    """

    tiles: int = 0
    halo_overhead: list[float] = field(default_factory=list)
    reruns: int = 0
    reused: int = 0
    seconds: float = 0.0


def check_options(tile_points, split, halo, workers, scheduler=None) -> None:
    """Validate the tiling options at the boundary (InvalidParameters names the bad one),
    and, when a scheduler address is to be connected to, MRPCA_CONNECT_TIMEOUT, the
    address and that a scheduler answers there (ClusterUnavailable), before any input
    is read."""
    check_tile_points(tile_points)
    check_split(split)
    check_worker_count(workers)
    if workers is not None and scheduler is not None:
        # found by a user test: taken without a word
        raise InvalidParameters("workers (--workers) sizes the embedded cluster; with a "
                                "scheduler (--scheduler) the cluster's own workers run: "
                                "give one or the other")
    if scheduler is not None:
        probe_scheduler(scheduler)  # MRPCA_CONNECT_TIMEOUT and the address too
    if halo is not None and not (isinstance(halo, numbers.Real) and not isinstance(halo, bool)
                                 and halo > 0 and np.isfinite(halo)):
        raise InvalidParameters(f"halo must be a finite number > 0 (a width in the cloud's units), "
                                f"got {halo!r}")


def check_callers(client, progress, cancel) -> None:
    """What the caller hands in to run and watch the job: InvalidParameters naming the
    argument, before any work."""
    if client is not None and not callable(getattr(client, "submit", None)):
        hint = " (for a scheduler address, use scheduler=)" if isinstance(client, str) else ""
        raise InvalidParameters(f"client must be a distributed.Client{hint}, got "
                                f"{type(client).__name__}")
    if progress is not None and not callable(progress):
        raise InvalidParameters(f"progress must be a callable(done, total, info), got "
                                f"{type(progress).__name__}")
    if cancel is not None and not callable(getattr(cancel, "is_set", None)):
        raise InvalidParameters(f"cancel must be a threading.Event (or anything with "
                                f"is_set()), got {type(cancel).__name__}")


@contextlib.contextmanager
def open_run(work_dir, key: str) -> Iterator[tuple[RunDir, bool]]:
    """The run directory for ``key`` under ``work_dir`` (a fresh temporary folder when
    None); yields (run, temporary). A temporary one is removed on exit, a given one
    only after success (so that a rerun resumes); a given one is locked for the run
    (:meth:`RunDir.locked`: RunBusy when another process runs the same job there)."""
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="mrpca-") as tmp:
            run = RunDir(Path(tmp) / key)
            run.root.mkdir(parents=True)
            yield run, True
        return
    # absolute: a relative path names another folder in a worker of another directory
    # (found by a user test: refused as "not visible" once the input was read)
    run = RunDir(make_folder(make_folder(Path(work_dir).absolute(), "work_dir") / key,
                             "work_dir"))
    with run.locked():
        yield run, False


@contextlib.contextmanager
def tiled_job(identity: dict, ingest: Callable[[RunDir], Ingested], params: Params, *,
              tile_points: int, split: str, work_dir, keep_work: bool, client, scheduler,
              workers, progress, cancel,
              halo) -> Iterator[tuple[RunDir, Ingested, Outcome, dict[str, float]]]:
    """Ingest (or find ingested) and run every stage of a job; yields (run, ingest,
    outcome, seconds per phase) for the merge, then removes the work files unless asked
    to keep them."""
    # the kernels too: numba's and numpy's agree only to rounding, so a run resumed
    # where the other one runs (engine 'auto', numba installed, removed or upgraded)
    # starts afresh
    key = run_key(input=identity, params=params.to_dict(), tile_points=int(tile_points),
                  split=split, numba=numba_version() if use_numba(params.engine) else "")
    with open_run(work_dir, key) as (run, temporary):
        with contextlib.ExitStack() as cluster:
            runner = None
            if client is not None or scheduler is not None:
                # a cluster of its own is checked before the input is read into tiles,
                # which on a huge file takes long (the embedded one runs this code)
                runner = cluster.enter_context(runner_for(client, scheduler, workers))
                check_workers(runner, run.root, params.engine)
            t0 = time.perf_counter()
            ing = load_ingested(run) or ingest(run)
            for line in width_warnings(ing.frame, params):
                warnings.warn(line, MRPCAWarning, stacklevel=5)
            t1 = time.perf_counter()
            if runner is None:
                runner = cluster.enter_context(runner_for(client, scheduler, workers,
                                                          ing.n_tiles))
                check_workers(runner, run.root, params.engine)
            out = run_stages(run, ing, ing.frame.resolve(params), runner, progress=progress,
                             cancel=cancel, halo=halo, kept=not temporary)
        phases = {"ingest": t1 - t0, "stages": time.perf_counter() - t1,
                  "tasks": out.task_seconds}
        yield run, ing, out, phases
        if not (temporary or keep_work):
            run.remove()


def run_stages(run: RunDir, ing: Ingested, params: Params, runner, *, progress, cancel,
               halo, kept: bool = True) -> Outcome:
    """Drive every stage of an ingested job on a checked runner (:func:`check_workers`)."""
    origin = np.asarray(ing.frame.origin)
    cloud = (*(np.asarray(ing.frame.lower) - origin), *(np.asarray(ing.frame.upper) - origin))
    return drive(run, n_tiles=ing.n_tiles, n_points=ing.n, params=params,
                 lam=ing.frame.lam, eps=ing.eps, cloud=cloud, runner=runner,
                 progress=progress, cancel=cancel, halo_init=halo,
                 axes=(0, 1) if ing.plan.split == "2d" else (0, 1, 2), kept=kept)


def denoise_tiled(points, params: Params | None = None, client=None, *,
                  scheduler: str | None = None, workers: int | None = None,
                  tile_points: int = DEFAULT_TILE_POINTS, split: str = "auto",
                  work_dir: str | Path | None = None, halo: float | None = None,
                  progress: ProgressFn | None = None, cancel=None,
                  keep_work: bool = False) -> TiledResult:
    """Denoise an in-memory cloud tile by tile; the result equals :func:`mrpca.core.denoise`.

    Parameters
    ----------
    points : (N, 3) array_like of float
    params : Params, optional
    client : distributed.Client, optional
        run on this cluster; else ``scheduler``, else one tile in this process or an
        embedded LocalCluster of ``workers`` processes.
    tile_points : int
        target points per tile.
    split : {'auto', '2d', '3d'}
    work_dir : path, optional
        where tile shards and stage outputs live (a temporary folder by default; a path
        every worker can reach for a remote cluster). Rerunning with the same folder
        resumes an interrupted run.
    halo : float, optional
        the first stage's halo width in the cloud's units (default: measured). Only a
        speed setting: a halo too narrow is detected and widened.
    progress : callable(done, total, info), optional
        called after each finished tile-stage; info has tile, stage, reused, rerun,
        iterations (the outer iteration count), spreading (whether the stage is one of
        the spreading moves after the last iteration), spread_iterations (their count),
        bilateral (whether it is one of the bilateral passes after them) and
        bilateral_passes (their count).
    cancel : threading.Event, optional
        set it to stop the run (raises :class:`mrpca.worker.Cancelled`).
    keep_work : bool
        keep the work directory's files after success.

    Returns
    -------
    TiledResult
    """
    t0 = time.perf_counter()
    params = as_params(params)
    check_options(tile_points, split, halo, workers, scheduler)
    check_callers(client, progress, cancel)
    pts = validate_points(points, params)
    with tiled_job(array_identity(pts),
                   lambda run: ingest_array(run, pts, params, int(tile_points), split),
                   params, tile_points=tile_points, split=split, work_dir=work_dir,
                   keep_work=keep_work, client=client, scheduler=scheduler, workers=workers,
                   progress=progress, cancel=cancel, halo=halo) as (run, ing, out, _):
        pos, nrm, score = merge_arrays(run, out.finals, ing.n, ing.frame.origin)
    return TiledResult(positions=pos, normals=nrm, outlier_score=score, stats=out.stats,
                       lam=ing.frame.lam, params=ing.frame.resolve(params),
                       frame=ing.frame, tiles=ing.n_tiles,
                       halo_overhead=out.halo_overhead, reruns=out.reruns,
                       reused=out.reused, seconds=time.perf_counter() - t0)


@dataclass
class FileResult:
    """What :func:`denoise_file` did (small, JSON-friendly via :meth:`to_dict`)."""

    src: str
    dst: str
    count: int
    tiles: int
    split: str
    params: Params          # as run: automatic choices resolved (the K picked)
    stats: list[IterationStats]
    lam: float
    frame: CloudFrame
    halo_overhead: list[float]
    reruns: int
    reused: int
    seconds: float
    phases: dict[str, float]   # seconds of 'ingest', 'stages' (every tile-stage), 'merge',
    #                            and 'tasks': the stage tasks' own time summed over workers
    classes: tuple[int, ...] | None = None  # the classifications denoised (None: all);
    #                                         count is then of their points alone
    total: int = 0             # points written (the file's)
    moved_mean: float = 0.0    # the denoised points' distance from where they were: mean
    moved_max: float = 0.0     # ... and largest

    def to_dict(self) -> dict:
        d = asdict(self)
        d["params"] = self.params.to_dict()
        d["stats"] = [s.to_dict() for s in self.stats]
        return d


def _check_orient(orient: str, viewpoint, n_tiles: int) -> None:
    if orient == "input":  # the source's normals: checked with the source (_check_normals)
        return
    if orient != "mst":  # validates the method and the viewpoint with orient's messages
        orient_normals(np.zeros((1, 3)), np.array([[0.0, 0.0, 1.0]]), orient,
                       viewpoint=viewpoint)
    elif n_tiles > 1:
        raise InvalidParameters(
            f"orient 'mst' propagates signs across the whole cloud and is not available "
            f"for a cloud of {n_tiles} tiles; orient 'up' or 'viewpoint' (exact per "
            f"point), or tiles of at least the point count (tile_points, --tile-points)")


def _check_normals(src: Path, normals: bool, orient: str) -> None:
    """Before the work: orient 'input' needs a source with normals of its own; and a
    FormatWarning where the written normals replace the source's own unoriented
    (orient 'none'), whose sides 'input' would keep."""
    if not normals or orient not in ("none", "input"):
        return
    if orient == "input":
        require_file_normals(src)
        return
    with open_reader(src) as reader:
        own = has_normals(reader)
        names = "/".join(reader.codec.normal_names)
    if own:
        warnings.warn(f"{src.name}: its own normals ({names}) are replaced by unoriented "
                      "ones, each of either sign; orient 'input' keeps their sides",
                      FormatWarning, stacklevel=3)


def denoise_file(src: str | Path, dst: str | Path, params: Params | None = None, *,
                 client=None, scheduler: str | None = None, workers: int | None = None,
                 tile_points: int = DEFAULT_TILE_POINTS, split: str = "auto",
                 work_dir: str | Path | None = None, progress: ProgressFn | None = None,
                 cancel=None, normals: bool | None = None, outlier_score: bool = False,
                 orient: str = "none", viewpoint=None, halo: float | None = None,
                 keep_work: bool = False, classes=None) -> FileResult:
    """Denoise a point-cloud file of any size into ``dst``, tile by tile.

    The input is streamed twice (bounds and a planning sample, then the tile shards) and
    the output written in the input's point order with only X/Y/Z changed (plus the
    optional normal and outlier-score dimensions); no process holds more than a tile
    and its halo. The result equals :func:`mrpca.core.denoise` on the same points, bit
    for bit: the streamed :class:`~mrpca.core.CloudFrame` (``result.frame``) is the
    in-memory one, its sums exact (:mod:`mrpca.core.moments`).

    Parameters
    ----------
    src, dst : path
        input and output files (formats from the extensions, see :mod:`mrpca.core.io`).
    params : Params, optional
    client, scheduler, workers
        where to run: a ``distributed.Client``; or a scheduler address
        ("tcp://host:port"); or, for a cloud of more than one tile, an embedded
        LocalCluster of ``workers`` processes (default one per core). A cloud of one
        tile runs in this process.
    tile_points : int
        target points per tile.
    split : {'auto', '2d', '3d'}
    work_dir : path, optional
        tile shards and stage outputs (default: a temporary folder; a path every worker
        can reach for a remote cluster). Rerunning with the same folder resumes.
    progress : callable(done, total, info), optional
        after each finished tile-stage, in the caller's thread.
    cancel : threading.Event, optional
        set it to stop the run (raises :class:`mrpca.worker.Cancelled`).
    normals, outlier_score : bool
        add the normal (and outlier-score) dimensions to the output; ``normals``
        defaults to whether ``orient`` is given (as ``mrpca denoise`` and the job server
        take it), and False with an ``orient`` is refused.
    orient : {'none', 'up', 'viewpoint', 'mst', 'input'}
        sign of the written normals; 'mst' only for a one-tile cloud; 'input' the sides
        of the input's own normals (the input must have them).
    viewpoint : (3,) float, optional
        for ``orient='viewpoint'``.
    halo : float, optional
        first-stage halo width (default measured; too narrow is detected and widened).
    keep_work : bool
        keep the work files after success.
    classes : iterable of int, optional
        denoise only the points of these classifications (LAS's, or a ``classification``
        column; codes 0-255): the run is of them alone (their count, bounds, noise and
        neighbours), and every other point is written as it was, with normal (0, 0, 0)
        and outlier score 0. Default: every point.

    Returns
    -------
    FileResult
    """
    t0 = time.perf_counter()
    params = as_params(params)
    check_options(tile_points, split, halo, workers, scheduler)
    check_callers(client, progress, cancel)
    classes = check_classes(classes)
    if not isinstance(outlier_score, (bool, np.bool_)):  # "false" would be a yes
        raise InvalidParameters(f"outlier_score must be True or False, got {outlier_score!r}")
    orient = orient.lower() if isinstance(orient, str) else orient  # words in any case
    src, dst = Path(src), Path(dst)
    count = check_input(src, params, scan=False, classes=classes).count
    total = count if classes is None else check_input(src, scan=False).count
    n_tiles_planned = max(1, -(-count // int(tile_points)))
    _check_orient(orient, viewpoint, n_tiles_planned)
    normals = written_normals(orient, normals, f"orient {orient!r}", "normals=False")
    _check_normals(src, normals, orient)
    # not after the work
    check_output(dst, normals=normals, outlier_score=outlier_score, source=src)
    identity = file_identity(src)
    with tiled_job(identity if classes is None else dict(identity, classes=list(classes)),
                   lambda run: ingest_file(run, src, params, int(tile_points), split,
                                           cancel=cancel, classes=classes),
                   params, tile_points=tile_points, split=split, work_dir=work_dir,
                   keep_work=keep_work, client=client, scheduler=scheduler, workers=workers,
                   progress=progress, cancel=cancel, halo=halo) as (run, ing, out, phases):
        t_merge = time.perf_counter()
        if file_identity(src) != identity:
            # the merge reads the attributes from the file again (found by review: one
            # rewritten in the run paired the new positions with other points' fields);
            # its work is of a file that is gone, which no run will resume
            run.remove()
            raise CorruptInput(f"{src.name} changed while it was denoised (its size, time "
                               f"or content): run again on the file as it is now")
        chunk = ing.n if orient == "mst" else chunk_points(int(tile_points))
        moved = merge_file(run, out.finals, ing.n, ing.frame.origin, src, dst, chunk=chunk,
                           normals=normals, outlier_score=outlier_score, orient=orient,
                           viewpoint=viewpoint, cancel=cancel, classes=classes)
        phases["merge"] = time.perf_counter() - t_merge
    return FileResult(src=str(src), dst=str(dst), count=ing.n, tiles=ing.n_tiles,
                      split=ing.plan.split, params=ing.frame.resolve(params),
                      stats=out.stats, lam=ing.frame.lam,
                      frame=ing.frame, halo_overhead=out.halo_overhead, reruns=out.reruns,
                      reused=out.reused, seconds=time.perf_counter() - t0,
                      phases=phases, classes=classes, total=total, moved_mean=moved[0],
                      moved_max=moved[1])
