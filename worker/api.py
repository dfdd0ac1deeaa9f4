"""The worker's public entry points: :func:`denoise_tiled` (an in-memory cloud) and
:func:`denoise_file` (a file of any size, streamed)."""

from __future__ import annotations

import contextlib
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mrpca.core import CloudFrame, DenoiseResult, Params
from mrpca.core.errors import InvalidParameters
from mrpca.core.mrpca import validate_points

from .cluster import check_workers, runner_for
from .graph import Outcome, drive
from .ingest import Ingested, ingest_array, load_ingested
from .merge import merge_arrays
from .storage import RunDir, array_identity, run_key
from .tiling import check_split, check_tile_points

__all__ = ["DEFAULT_TILE_POINTS", "TiledResult", "denoise_tiled"]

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
        per outer iteration, halo points / owned points over all tiles.
    reruns : int
        tile-stages rerun because their halo was too narrow.
    reused : int
        tile-stages found finished in the work directory (a resumed run).
    seconds : float
    frame : CloudFrame
        the whole-cloud origin and lambda every tile used.
    """

    tiles: int = 0
    halo_overhead: list[float] = field(default_factory=list)
    reruns: int = 0
    reused: int = 0
    seconds: float = 0.0
    frame: CloudFrame | None = None


def check_options(tile_points, split, halo) -> None:
    """Validate the tiling options at the boundary (InvalidParameters names the bad one)."""
    check_tile_points(tile_points)
    check_split(split)
    if halo is not None and not (isinstance(halo, (int, float)) and halo > 0
                                 and np.isfinite(halo)):
        raise InvalidParameters(f"halo must be a number > 0 (a width in the cloud's units), "
                                f"got {halo!r}")


@contextlib.contextmanager
def open_run(work_dir, key: str) -> Iterator[tuple[RunDir, bool]]:
    """The run directory for ``key`` under ``work_dir`` (a fresh temporary folder when
    None); yields (run, temporary). A temporary one is removed on exit, a given one
    only after success (so that a rerun resumes)."""
    if work_dir is None:
        with tempfile.TemporaryDirectory(prefix="mrpca-") as tmp:
            run = RunDir(Path(tmp) / key)
            run.root.mkdir(parents=True)
            yield run, True
        return
    run = RunDir(Path(work_dir) / key)
    run.root.mkdir(parents=True, exist_ok=True)
    yield run, False


def run_stages(run: RunDir, ing: Ingested, params: Params, runner, *, progress, cancel,
               halo) -> Outcome:
    """Drive every stage of an ingested job (shared by both entry points)."""
    check_workers(runner, run.root)
    return drive(run, n_tiles=ing.n_tiles, n_points=ing.n, params=params,
                 lam=ing.frame.lam, eps=ing.eps, runner=runner, progress=progress,
                 cancel=cancel, halo_init=halo)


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
        called after each finished tile-stage; info has tile, stage, reused, rerun.
    cancel : threading.Event, optional
        set it to stop the run (raises :class:`mrpca.worker.Cancelled`).
    keep_work : bool
        keep the work directory's files after success.

    Returns
    -------
    TiledResult
    """
    t0 = time.perf_counter()
    params = params or Params()
    check_options(tile_points, split, halo)
    pts = validate_points(points, params)
    key = run_key(input=array_identity(pts), params=params.to_dict(),
                  tile_points=int(tile_points), split=split)
    with open_run(work_dir, key) as (run, temporary):
        ing = load_ingested(run) or ingest_array(run, pts, params, int(tile_points), split)
        with runner_for(client, scheduler, workers, ing.n_tiles) as runner:
            out = run_stages(run, ing, params, runner, progress=progress, cancel=cancel,
                             halo=halo)
        pos, nrm, score = merge_arrays(run, out.finals, ing.n, ing.frame.origin)
        if not (temporary or keep_work):
            run.remove()
    return TiledResult(positions=pos, normals=nrm, outlier_score=score, stats=out.stats,
                       lam=ing.frame.lam, params=params, tiles=ing.n_tiles,
                       halo_overhead=out.halo_overhead, reruns=out.reruns,
                       reused=out.reused, seconds=time.perf_counter() - t0,
                       frame=ing.frame)
