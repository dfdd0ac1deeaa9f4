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
    ball inside G (else its kNN may be truncated); the task reports the halo its own
    balls need (:func:`halo_needed_own`).

Both figures carry a margin (``TIE`` relative to the radius plus an absolute ``eps``) so
that a point on a ball's surface or a box face is never decided by rounding. A stage
whose ``h`` is below either figure is rerun with a wider halo; a truncated neighbourhood
is never accepted.
"""

from __future__ import annotations

import numpy as np

from .bounds import Bounds, distance, grow, linf_distance, within

__all__ = ["TIE", "GROWTH", "INITIAL_FACTOR", "reaches", "in_halo", "halo_needed_own",
           "halo_needed_by", "ball_leaves", "rim_mask"]

#: relative band on radii within which "reaches" / "inside" are decided conservatively
TIE = 1e-9
#: factor on the measured need when a stage is rerun (or the next stage's halo is set)
GROWTH = 1.2
#: initial halo = INITIAL_FACTOR x the largest K-th-neighbour distance near tile borders
INITIAL_FACTOR = 2.2


def reaches(box: Bounds, points: np.ndarray, radius: np.ndarray, eps: float) -> np.ndarray:
    """Whether each point's ball B(p, r) may reach ``box`` (conservative): (N,) bool."""
    return distance(box, points) <= radius * (1.0 + TIE) + eps


def in_halo(box: Bounds, h: float, points: np.ndarray) -> np.ndarray:
    """Whether each point lies in the tile plus halo ``grow(box, h)``: (N,) bool."""
    return within(grow(box, h), points)


def _ball_excess(box: Bounds, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """The smallest h with each ball B(p, r) inside ``grow(box, h)``: (N,)."""
    r = radius[:, None]
    out = np.maximum(box.lo_array - (points - r), (points + r) - box.hi_array)
    return out.max(axis=1)


def ball_leaves(box: Bounds, points: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """Whether each ball B(p, r) pokes out of ``box``: (N,) bool."""
    return _ball_excess(box, points, radius) > 0


def halo_needed_own(box: Bounds, points: np.ndarray, radius: np.ndarray, eps: float,
                    cloud: Bounds) -> float:
    """Check (b): the halo width that keeps every given ball strictly inside the grown
    box, margin included (0 when there are no balls).

    A ball may poke out of a face of the grown box where that face already lies beyond
    the whole cloud's box ``cloud`` (there is no point out there to miss), so on each
    face the need is the smaller of "the ball fits" and "the face passes the cloud's
    edge" (nothing at all when the tile's face is the cloud's face).
    """
    if not len(points):
        return 0.0
    r = radius[:, None]
    margin = TIE * r + eps
    fit_lo = box.lo_array - (points - r) + margin
    fit_hi = (points + r) - box.hi_array + margin
    edge_lo = box.lo_array - cloud.lo_array
    edge_hi = cloud.hi_array - box.hi_array
    edge_lo = np.where(edge_lo > 0, edge_lo + eps, 0.0)
    edge_hi = np.where(edge_hi > 0, edge_hi + eps, 0.0)
    need = np.maximum(np.minimum(fit_lo, edge_lo), np.minimum(fit_hi, edge_hi))
    return float(max(need.max(), 0.0))


def halo_needed_by(box: Bounds, points: np.ndarray, radius: np.ndarray,
                   eps: float) -> float:
    """Check (a), seen from the owner of ``points``: the halo width another tile of
    ``box`` needs so that every one of these points whose ball reaches its box is in
    its halo, margin included (0 when none reaches)."""
    hit = reaches(box, points, radius, eps)
    if not hit.any():
        return 0.0
    return float(linf_distance(box, points[hit]).max() + 2.0 * eps)


def rim_mask(box: Bounds, width: float, points: np.ndarray) -> np.ndarray:
    """Points within ``width`` of a face of ``box`` (outside the open inner box): the
    strip a neighbour may need as its halo. (N,) bool."""
    lo = box.lo_array + width
    hi = box.hi_array - width
    inner = ((points > lo) & (points < hi)).all(axis=1)
    return ~inner
