"""mrpca.worker: exact tiled MRPCA on Dask, for clouds of any size.

Public names::

    denoise_file, FileResult          a file of any size, streamed in and out
    denoise_tiled, TiledResult        an in-memory cloud, tile by tile (equals mrpca.core.denoise)
    check_input, InputSummary         a file's checks before a run (readable, count, finite)
    Bounds, Tile, TilePlan, plan_tiles   the tile planner and its box value type
    local_client                      a Client on a fresh local cluster (processes, 127.0.0.1)
    Cancelled, ClusterUnavailable,
    RunBusy, WorkerLost               errors of this layer (under mrpca.core.MRPCAError)
    DEFAULT_TILE_POINTS

Needs the ``worker`` extra (``pip install 'mrpca[worker]'``) for runs of more than one
tile; a cloud of one tile runs in the calling process.
"""

from .api import DEFAULT_TILE_POINTS, FileResult, TiledResult, denoise_file, denoise_tiled
from .bounds import Bounds
from .cluster import local_client
from .errors import Cancelled, ClusterUnavailable, RunBusy, WorkerLost
from .ingest import InputSummary, check_input
from .tiling import Tile, TilePlan, plan_tiles

__all__ = [
    "Bounds",
    "Cancelled",
    "ClusterUnavailable",
    "DEFAULT_TILE_POINTS",
    "FileResult",
    "InputSummary",
    "RunBusy",
    "Tile",
    "TilePlan",
    "TiledResult",
    "WorkerLost",
    "check_input",
    "denoise_file",
    "denoise_tiled",
    "local_client",
    "plan_tiles",
]
