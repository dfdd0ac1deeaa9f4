"""Tangential spreading: even out the spacing that projection left (a departure from the paper).

MRPCA moves each point across its neighbourhoods' fitted planes only, so the output
keeps the input's in-plane jitter and adds clumps of its own: where the planes of
neighbouring fits meet (creases, thin parts) points gather on the same few lines. A
surface that is right but sampled in clumps scores worse on the Chamfer distance than
one whose points are spread evenly, and looks worse.

After the last outer iteration this step moves each point within its tangent plane,
away from its nearest neighbours, a few times (``Params.spread_iterations``; 0 turns it
off, as in the faithful presets). Where the noise is small against the spacing (measured
ratio under ``AUTO_RATIO``) the input's in-plane positions are still close to the points'
true samples, and the output inherits them; evening them out then moves points off them
(on the PU-Net icosahedron at 10K points and 1%, sigma/h 0.3, the PU-Net Chamfer
distance, which compares with the noise-free samples, went from 2.61 to 3.64), so 'auto'
spreads only from that ratio up. Per iteration, with the point's ``SPREAD_K`` nearest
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
global id), and every sum runs over them in that order, so one iteration's move of a point
is a function of the positions, normals and ids of the points within its K-th
neighbour's distance alone: :func:`spread_once` returns that distance, and a tile whose
halo holds every such ball of its points computes their moves bit for bit as the whole
cloud does (a tiled run makes each iteration a stage of its own, docs/worker.md).
"""

from __future__ import annotations

import numpy as np

from .knn import KnnIndex

__all__ = ["SPREAD_K", "auto_spread_iterations", "spread", "spread_once"]

#: 'auto': this many moves where the measured noise-to-spacing ratio is AUTO_RATIO or more
AUTO_ITERATIONS = 5
#: below it the noise left the input's in-plane positions within half a spacing of the
#: points' true samples, and evening them out moves points off them (module docstring)
AUTO_RATIO = 0.5
#: neighbours (besides the point) whose repulsion moves it
SPREAD_K = 10
#: width of the repulsion kernel, in units of the local spacing s
REACH = 0.5
#: a neighbour nearer than this many local spacings is the point itself (a copy of it)
COINCIDENT = 1e-9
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


def auto_spread_iterations(ratio: float) -> int:
    """``spread_iterations='auto'`` for a cloud whose measured noise is ``ratio`` times
    its mean point spacing."""
    return AUTO_ITERATIONS if ratio >= AUTO_RATIO else 0


def spread(points: np.ndarray, normals: np.ndarray, iterations: int, *,
           ids: np.ndarray | None = None, workers: int = -1) -> np.ndarray:
    """``iterations`` spreading moves of ``points`` (M, 3) with unit ``normals`` (M, 3)
    (non-finite where unknown: such a point, and any whose neighbours include one, stays);
    ``ids`` break distance ties (see :class:`KnnIndex`). Returns the new positions."""
    pos = np.array(points, dtype=np.float64, copy=True)
    for _ in range(iterations):
        pos, _radius = spread_once(pos, normals, ids=ids, workers=workers)
    return pos


def spread_once(points: np.ndarray, normals: np.ndarray, *, ids: np.ndarray | None = None,
                targets: np.ndarray | None = None, workers: int = -1
                ) -> tuple[np.ndarray, np.ndarray]:
    """One spreading move of the rows ``targets`` (default all; the other rows, a tile's
    halo, are only neighbours and stay where they are): (new positions (M, 3), and for
    the targets the distance to their ``SPREAD_K``-th nearest other point, which bounds
    every point their move depends on; inf where there are fewer than ``SPREAD_K``
    others, since the cloud around may hold more)."""
    pos = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    m = len(pos)
    targets = np.arange(m) if targets is None else np.asarray(targets, dtype=np.intp)
    if m < SPREAD_K + 1:
        return pos.copy(), np.full(len(targets), np.inf)
    ok_normal = np.isfinite(nrm).all(axis=1)
    n = np.where(ok_normal[:, None], nrm, 0.0)
    index = KnnIndex(pos, ids=ids, workers=workers)
    step = np.zeros_like(pos)
    radius = np.empty(len(targets))
    for lo in range(0, len(targets), CHUNK):  # (rows, k, 3) temporaries: bounded memory
        rows = targets[lo:lo + CHUNK]
        nb = index.query(SPREAD_K + 1, rows)
        radius[lo:lo + len(rows)] = nb.radius
        step[rows] = _moves(pos, n, ok_normal, rows, nb.idx[:, 1:], nb.radius)
    return pos + step, radius


def _moves(pos: np.ndarray, n: np.ndarray, ok_normal: np.ndarray, rows: np.ndarray,
           others: np.ndarray, s: np.ndarray) -> np.ndarray:
    """The moves of the points ``rows`` (steps 1-4 of the module's docstring), from
    their neighbours ``others`` (rows x k) and local spacings ``s``."""
    d = pos[rows, None, :] - pos[others]                  # (R, k, 3) neighbour -> point
    r = np.sqrt(np.einsum("mkj,mkj->mk", d, d))
    # a duplicate point has no direction, nor one that rounding put a few ulps away (the
    # copies of a point denoised alike up to the last bits): a full unit vector each
    # would push the copies apart by a step
    same = r <= COINCIDENT * s[:, None]
    d[same] = 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.exp(-(r / (REACH * s[:, None])) ** 2)
        u = d / r[..., None]
    u[~np.isfinite(u)] = 0.0  # d is 0 there: 0 / 0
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
    ang = np.arctan2(-np.einsum("mkj,mj->mk", d, e2), -np.einsum("mkj,mj->mk", d, e1))
    # a neighbour at the point itself (a duplicate) has no direction: it closes no gap
    seen = np.einsum("mkj,mkj->mk", d, d) > 0
    ang = np.sort(np.where(seen, ang, np.inf), axis=1)
    c = seen.sum(axis=1)
    with np.errstate(invalid="ignore"):  # inf - inf past the last seen neighbour
        gaps = np.diff(ang, axis=1)
        gaps[~np.isfinite(gaps)] = 0.0
        last = ang[np.arange(len(ang)), np.maximum(c - 1, 0)]
        wrap = np.where(c > 0, 2 * np.pi - (last - ang[:, 0]), 2 * np.pi)
    return np.maximum(gaps.max(axis=1, initial=0.0), wrap)
