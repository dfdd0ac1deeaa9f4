"""Ingest: cut a cloud into tile shards in the work directory.

Global ids are the points' indices in the input (the order the output is written in and
the kNN tie-break). Coordinates are stored in the cloud's local frame (minus the
bounding-box centre of :class:`mrpca.core.CloudFrame`), computed exactly as
:func:`mrpca.core.denoise` computes them, so a tile holds the same bits the untiled run
works on.

:func:`ingest_array` takes an in-memory cloud. :func:`ingest_file` streams a file in two
passes and never holds more than a chunk and a planning sample: pass 1 reads bounds,
count and a strided sample (the tile plan is made from the sample); pass 2 computes the
moments for lambda and appends each chunk's points to their tiles' shards.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from mrpca.core import CloudFrame

from .storage import TILE_DTYPE, RunDir, read_json, save_array, write_json
from .tiling import TilePlan, plan_tiles

__all__ = ["Ingested", "ingest_array", "load_ingested", "write_tiles", "frame_to_dict",
           "frame_from_dict"]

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


def frame_to_dict(frame: CloudFrame) -> dict:
    return dataclasses.asdict(frame)


def frame_from_dict(d: dict) -> CloudFrame:
    return CloudFrame(n=int(d["n"]), origin=tuple(d["origin"]), lower=tuple(d["lower"]),
                      upper=tuple(d["upper"]), rms_radius=float(d["rms_radius"]),
                      lam=float(d["lam"]))


def _eps(frame: CloudFrame) -> float:
    return _EPS_REL * max(frame.bbox_diagonal, math.ulp(1.0))


def _finish(run: RunDir, n: int, frame: CloudFrame, plan: TilePlan, counts) -> Ingested:
    ing = Ingested(n=n, frame=frame, plan=plan, counts=tuple(int(c) for c in counts),
                   eps=_eps(frame))
    write_json(run.manifest, {"complete": True, "n": n, "frame": frame_to_dict(frame),
                              "plan": plan.to_dict(), "counts": list(ing.counts),
                              "eps": ing.eps})
    return ing


def load_ingested(run: RunDir) -> Ingested | None:
    """The ingest recorded in ``run`` when it completed and its shards are all there."""
    m = read_json(run.manifest)
    if m is None or not m.get("complete"):
        return None
    plan = TilePlan.from_dict(m["plan"])
    if not all(run.tile(t).exists() for t in range(len(plan))):
        return None
    return Ingested(n=int(m["n"]), frame=frame_from_dict(m["frame"]), plan=plan,
                    counts=tuple(m["counts"]), eps=float(m["eps"]))


def write_tiles(run: RunDir, ids: np.ndarray, local: np.ndarray, labels: np.ndarray,
                n_tiles: int) -> np.ndarray:
    """Write one shard per tile from points already in memory; return the counts."""
    order = np.argsort(labels, kind="stable")  # ids stay ascending within each tile
    counts = np.bincount(labels, minlength=n_tiles)
    starts = np.concatenate([[0], np.cumsum(counts)])
    for t in range(n_tiles):
        sel = order[starts[t]:starts[t + 1]]
        recs = np.empty(len(sel), TILE_DTYPE)
        recs["id"], recs["xyz"] = ids[sel], local[sel]
        save_array(run.tile(t), recs)
    return counts


def ingest_array(run: RunDir, points, params, tile_points: int, split: str) -> Ingested:
    """Cut an in-memory cloud (validated, (N, 3) float64) into tiles; the whole cloud
    plans the tiles."""
    pts = points
    frame = CloudFrame.of(pts, params)
    local = pts - np.asarray(frame.origin)
    plan = plan_tiles(local, len(pts), tile_points, split)
    labels = plan.assign(local)
    counts = write_tiles(run, np.arange(len(pts), dtype=np.int64), local, labels, len(plan))
    if (counts == 0).any():
        raise RuntimeError("internal error: the tile plan left a tile empty")
    return _finish(run, len(pts), frame, plan, counts)
