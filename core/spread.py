"""Tangential spreading: even out the spacing that projection left (a departure from the paper).

MRPCA moves each point across its neighbourhoods' fitted planes only, so the output
keeps the input's in-plane jitter and adds clumps of its own: where the planes of
neighbouring fits meet (creases, thin parts) points gather on the same few lines. A
surface that is right but sampled in clumps scores worse on the Chamfer distance than
one whose points are spread evenly, and looks worse.

After the last outer iteration this step moves each point within its tangent plane,
away from its nearest neighbours, a few times (``Params.spread_iterations``; 0 turns it
off, as in the paper's presets). Per iteration, with the point's ``SPREAD_K`` nearest
other points at distances r_j and the K-th one's distance s as its local spacing:

1. the repulsion f = sum_j w_j u_j / sum_j w_j, u_j the unit vector from neighbour j to
   the point and w_j = exp(-(r_j / (``REACH`` s))^2): the closest neighbours push hardest;
2. f loses its component along the point's normal (the move stays on the surface);
3. the move is ``STEP`` x s x g x f, g = exp(-(theta / ``THETA0``)^2) with theta the largest
   angle between the point's normal and a neighbour's (unoriented): next to a crease,
   where the faces' points must stay on their faces, the step fades out;
4. a point with an angle wider than ``RIM_GAP`` free of neighbours around it in the
   tangent plane (the rim of an open surface, where every neighbour is on one side) does
   not move: repulsion would push it off the surface's edge; nor does one whose move
   would open such an angle (the row just inside a rim would be pushed past it).

The neighbourhoods are :class:`mrpca.core.knn.KnnIndex`'s (ordered by distance, then
global id), and every sum runs over them in that order, so the result is a function of
the positions, normals and ids alone: a tile with enough halo computes its points' moves
bit for bit as the whole cloud does. :func:`spread` returns, for that halo, each target's
reach: the distance within which the points it depends on lay at the start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .knn import KnnIndex

__all__ = ["SPREAD_K", "SpreadResult", "spread"]

#: neighbours (besides the point) whose repulsion moves it
SPREAD_K = 10
#: width of the repulsion kernel, in units of the local spacing s
REACH = 0.5
#: largest move per iteration, in units of s
STEP = 0.25
#: points whose moves are computed at a time (temporaries of CHUNK x SPREAD_K x 3 floats)
CHUNK = 100_000
#: angle (radians) at which a crease's normal spread has faded the move to 1/e
THETA0 = np.deg2rad(20.0)
#: largest angle (radians) between the directions of two angularly adjacent neighbours,
#: seen in the tangent plane, beyond which a point is on an open rim (a straight rim's is
#: 180 deg; among 10 neighbours spread all round it is about 105 deg on average)
RIM_GAP = np.deg2rad(150.0)


@dataclass
class SpreadResult:
    """Positions after the spreading iterations (every row given; exact for the targets
    only when the points reach lists were all present) and each target's reach."""

    positions: np.ndarray   # (M, 3)
    reach: np.ndarray       # (T,) distance, in the input positions, of all a target depends on


def spread(points: np.ndarray, normals: np.ndarray, iterations: int, *,
           ids: np.ndarray | None = None, targets: np.ndarray | None = None,
           workers: int = -1) -> SpreadResult:
    """``iterations`` spreading moves of ``points`` (M, 3) with unit ``normals`` (M, 3).

    ``ids`` break distance ties (see :class:`KnnIndex`); ``targets`` are the rows whose
    results must be exact (default all): their reach is returned.
    """
    pos = np.array(points, dtype=np.float64, copy=True)
    nrm = np.asarray(normals, dtype=np.float64)
    m = len(pos)
    targets = np.arange(m) if targets is None else np.asarray(targets, dtype=np.intp)
    reach = np.zeros(m)
    k = min(SPREAD_K + 1, m)
    if iterations <= 0 or k < 3:
        return SpreadResult(pos, reach[targets])
    ok_normal = np.isfinite(nrm).all(axis=1)
    n = np.where(ok_normal[:, None], nrm, 0.0)
    moved = 0.0  # the largest move so far: the cone is measured in the input positions
    for _ in range(iterations):
        nb = KnnIndex(pos, ids=ids, workers=workers).query(k)
        others = nb.idx[:, 1:]
        step = np.empty_like(pos)
        for lo in range(0, m, CHUNK):  # (rows, k, 3) temporaries: bounded memory
            rows = slice(lo, min(lo + CHUNK, m))
            step[rows] = _moves(pos, n, ok_normal, rows, others[rows], nb.radius[rows])
        big = float(np.sqrt(np.einsum("mj,mj->m", step, step)).max(initial=0.0))
        # the cone: this iteration's neighbours (within s) and their own reach, widened
        # by what any point moved before (distances measured at the start)
        reach = nb.radius + 2.0 * moved + reach[others].max(axis=1)
        moved += big
        pos += step
    return SpreadResult(pos, reach[targets])


def _moves(pos: np.ndarray, n: np.ndarray, ok_normal: np.ndarray, rows: slice,
           others: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The moves of the points ``rows`` (steps 1-4 of the module's docstring), from
    their neighbours ``others`` (rows x k) and local spacings ``s``."""
    d = pos[rows, None, :] - pos[others]                  # (R, k, 3) neighbour -> point
    r = np.sqrt(np.einsum("mkj,mkj->mk", d, d))
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.exp(-(r / (REACH * s[:, None])) ** 2)
        u = d / r[..., None]
    u[~np.isfinite(u)] = 0.0                              # a duplicate point: no direction
    f = np.einsum("mk,mkj->mj", w, u) / np.maximum(w.sum(axis=1), 1e-300)[:, None]
    nr = n[rows]
    f -= np.einsum("mj,mj->m", f, nr)[:, None] * nr
    cos = np.abs(np.einsum("mj,mkj->mk", nr, n[others])).min(axis=1)
    gate = np.exp(-(np.arccos(np.clip(cos, 0.0, 1.0)) / THETA0) ** 2)
    gate[~ok_normal[rows] | ~ok_normal[others].all(axis=1)] = 0.0
    gate[_largest_gap(d, nr) > RIM_GAP] = 0.0
    step = (STEP * s * gate)[:, None] * f
    step[~np.isfinite(step).all(axis=1)] = 0.0
    # a move that would leave the point outside its neighbours (a rim of its own, past
    # the surface's) is not made: what keeps the row inside an open rim on it
    step[_largest_gap(d + step[:, None, :], nr) > RIM_GAP] = 0.0
    return step


def _largest_gap(d: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Per point, the widest angle in its tangent plane with no neighbour in it: ``d``
    (M, k, 3) the neighbour-to-point vectors, ``n`` (M, 3) the normals (zero where not
    known: the gap is then measured in the xy plane)."""
    a = np.zeros_like(n)
    a[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0   # the axis least along n
    e1 = np.cross(n, a)
    norm = np.linalg.norm(e1, axis=1)
    e1 = np.where(norm[:, None] > 0, e1 / np.where(norm > 0, norm, 1.0)[:, None],
                  [1.0, 0.0, 0.0])
    e2 = np.cross(n, e1)
    e2[norm == 0] = [0.0, 1.0, 0.0]
    ang = np.sort(np.arctan2(-np.einsum("mkj,mj->mk", d, e2),
                             -np.einsum("mkj,mj->mk", d, e1)), axis=1)
    gaps = np.diff(ang, axis=1)
    wrap = 2 * np.pi - (ang[:, -1] - ang[:, 0])
    return np.maximum(gaps.max(axis=1, initial=0.0), wrap)
