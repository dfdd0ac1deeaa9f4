"""Halos and the run-time exactness test of a tiled MRPCA stage.

Stage k of tile T updates T's owned points. Write ``box`` for the tight box of the
owned points' stage k-1 positions and ``G = grow(box, h)`` for the tile plus halo:
every point whose stage k-1 position lies in G is available to the task. The task's
result equals the untiled one when

(a) no point outside G has a kNN ball reaching ``box`` (else a neighbourhood that
    contains an owned point is missing); only the point's owner knows its exact radius,
    so each tile reports, for the other tiles' boxes, the halo they need
    (:func:`halo_needed_by`);
(b) every neighbourhood the task solves (those whose ball reaches ``box``) has its whole
    ball inside G (else its kNN may be truncated), and so has each owned point's crease
    ball where the crease step's fits reach past the K nearest (``crease_k`` > K, last
    stage only); the task reports the halo its own balls need (:func:`halo_needed_own`).

Only the points within ``CENTRE_SHARE`` of the halo (:func:`centre_candidates`) are
queried for their kNN; the rest of G is context. That loses nothing: a ball reaching
``box`` from a distance ``d`` beyond a face pokes at least ``2 d`` past it, so where (b)
holds every solved centre lies within half the halo. A point further out whose ball
reaches ``box`` is caught by (a), which asks, for a point whose ball reaches a box,
a halo of ``d / CENTRE_SHARE`` (twice its distance), not just ``d``.

The halo has a width per face of the box (six numbers, ``[lo_x, lo_y, lo_z, hi_x,
hi_y, hi_z]``): a sparse region on one side of a tile widens that side only. Both
figures are per face, for the faces are independent (a point is outside ``G`` when it
is beyond any one face). Both carry a margin (``TIE`` relative to the radius plus an
absolute ``eps``) so that a point on a ball's surface or a box face is never decided by
rounding. A stage whose ``h`` is below either figure on any face is rerun with a wider
halo; a truncated neighbourhood is never accepted.
"""

from __future__ import annotations

import numpy as np

from .bounds import Bounds, distance, grow, within

__all__ = ["TIE", "GROWTH", "INITIAL_FACTOR", "CENTRE_SHARE", "reaches", "in_halo",
           "centre_candidates", "halo_needed_own", "halo_needed_by", "halo_to_hold_more",
           "border_radius", "shared_faces", "next_halo", "rim_mask"]

#: relative band on radii within which "reaches" / "inside" are decided conservatively
TIE = 1e-9
#: factor on the measured need when a stage is rerun
GROWTH = 1.2
#: the next stage's halo lies between NEXT_MIN and NEXT_MAX times this stage's need
NEXT_MIN = 1.5
NEXT_MAX = 3.0
#: initial halo = INITIAL_FACTOR x the largest K-th-neighbour distance near tile borders
#: (3K-th with the two-sides test, mrpca.core.sides)
#: (a ball reaching the tile reaches at most 2 r past its face)
INITIAL_FACTOR = 2.2
#: centres are sought within this share of each face's halo width (see the docstring)
CENTRE_SHARE = 0.5


def reaches(box: Bounds, points: np.ndarray, radius: np.ndarray, eps: float) -> np.ndarray:
    """Whether each point's ball B(p, r) may reach ``box`` (conservative): (N,) bool."""
    return distance(box, points) <= radius * (1.0 + TIE) + eps


def in_halo(box: Bounds, h, points: np.ndarray) -> np.ndarray:
    """Whether each point lies in the tile plus halo ``grow(box, h)`` (``h``: six face
    widths): (N,) bool."""
    return within(grow(box, h), points)


def centre_candidates(box: Bounds, h, points: np.ndarray) -> np.ndarray:
    """Indices (ascending) of the points that may be centres of a ball reaching ``box``
    in a halo of face widths ``h``: those within ``CENTRE_SHARE * h`` of it."""
    return np.flatnonzero(within(grow(box, CENTRE_SHARE * np.asarray(h, dtype=np.float64)),
                                 points))


def _ball_excess(box: Bounds, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Per face, how far each ball B(p, r) pokes out of ``box``: (N, 6)."""
    r = radius[:, None]
    return np.hstack([box.lo_array - (points - r), (points + r) - box.hi_array])


def shared_faces(box: Bounds, cloud: Bounds) -> np.ndarray:
    """Which faces of ``box`` lie inside the cloud's box (may face another tile): (6,)."""
    return np.r_[box.lo_array > cloud.lo_array, box.hi_array < cloud.hi_array]


def border_radius(box: Bounds, cloud: Bounds, points: np.ndarray,
                  radius: np.ndarray) -> np.ndarray:
    """Per face of ``box``, the largest K-th-neighbour distance of the tile's own points
    near that face (within 2 r of it): (6,), 0 on the faces the tile shares with no one.

    Balls crossing the face miss the neighbours beyond it, so their radius is too large:
    an overestimate on purpose, for a first halo too narrow costs a rerun of the whole
    tile-stage while one too wide costs only kNN queries of the extra points (only
    balls reaching the tile are solved). Later stages use the width measured.
    """
    shared = shared_faces(box, cloud)
    depth = np.hstack([points - box.lo_array, box.hi_array - points])  # (N, 6)
    near = (depth <= 2.0 * radius[:, None]) & shared
    out = np.zeros(6)
    for f in np.flatnonzero(near.any(axis=0)):
        out[f] = radius[near[:, f]].max()
    return out


def halo_needed_own(box: Bounds, points: np.ndarray, radius: np.ndarray, eps: float,
                    cloud: Bounds | None = None) -> np.ndarray:
    """Check (b): per face, the halo width that keeps every given ball strictly inside
    the grown box, margin included: (6,), 0 when there are no balls.

    A ball may poke out of a face of the grown box where that face already lies beyond
    the whole cloud's box ``cloud`` (there is no point out there to miss), so on each
    face the need is the smaller of "the ball fits" and "the face passes the cloud's
    edge" (nothing at all when the tile's face is the cloud's face). The faces are
    independent: a point is outside the grown box when it is beyond any one face.
    Without ``cloud``, the widths that fit every ball whatever lies beyond.
    """
    if not len(points):
        return np.zeros(6)
    fit = _ball_excess(box, points, radius) + (TIE * radius + eps)[:, None]
    if cloud is None:
        return np.maximum(fit.max(axis=0), 0.0)
    return np.maximum(np.minimum(fit, _to_edge(box, cloud, eps)).max(axis=0), 0.0)


def _to_edge(box: Bounds, cloud: Bounds, eps: float) -> np.ndarray:
    """Per face, the halo width that passes the whole cloud's edge (0 on a face that is
    the cloud's)."""
    edge = np.r_[box.lo_array - cloud.lo_array, cloud.hi_array - box.hi_array]
    return np.where(edge > 0, edge + eps, 0.0)


def halo_to_hold_more(box: Bounds, h, eps: float, cloud: Bounds) -> np.ndarray:
    """Per face, the next halo to try where the tile and its halo ``h`` hold fewer
    points than a query needs (:class:`mrpca.core.errors.TooFewPoints`: no ball is
    known, so check (b) has no radius to read): twice ``h``, at least the tile's extent
    along the face's axis and 1/1024 of the cloud's diagonal, at most past the cloud's
    edge. The widths only grow, so the reruns end, at the latest with the whole cloud."""
    h = np.asarray(h, dtype=np.float64)
    extent = np.tile(box.hi_array - box.lo_array, 2)
    floor = float(np.linalg.norm(cloud.hi_array - cloud.lo_array)) / 1024.0
    want = np.maximum(np.maximum(2.0 * h, extent), floor) + eps
    return np.minimum(want, _to_edge(box, cloud, eps))


def halo_needed_by(box: Bounds, points: np.ndarray, radius: np.ndarray,
                   eps: float) -> np.ndarray:
    """Check (a), seen from the owner of ``points``: per face, the halo width another
    tile of ``box`` needs so that every one of these points whose ball reaches its box
    is among its centre candidates (:func:`centre_candidates`), margin included: (6,),
    0 when none reaches."""
    hit = reaches(box, points, radius, eps)
    if not hit.any():
        return np.zeros(6)
    p = points[hit]
    gap = np.hstack([box.lo_array - p, p - box.hi_array])
    return np.where(gap > 0, (gap + 2.0 * eps) / CENTRE_SHARE, 0.0).max(axis=0)


def next_halo(h_used, need) -> np.ndarray:
    """The next stage's face widths from this stage's widths and needs: at least
    NEXT_MIN x the need, at most NEXT_MAX x it (a width far above the need shrinks).

    The largest ball near a face changes from one iteration to the next (by up to 2x in
    tests on a cube); a rerun costs a whole tile-stage while extra width costs only kNN
    queries of halo points, so the margin is generous.
    """
    need = np.asarray(need, dtype=np.float64)
    return np.maximum(NEXT_MIN * need, np.minimum(np.asarray(h_used, dtype=np.float64),
                                                  NEXT_MAX * need))


def rim_mask(box: Bounds, width: float, points: np.ndarray) -> np.ndarray:
    """Points within ``width`` of a face of ``box`` (outside the open inner box): the
    strip a neighbour may need as its halo. (N,) bool."""
    lo = box.lo_array + width
    hi = box.hi_array - width
    inner = ((points > lo) & (points < hi)).all(axis=1)
    return ~inner
