"""The two sides of a thin part (a departure from the paper): a neighbourhood whose
points lie on two parallel sheets keeps the sheet of its centre.

Where a part of the surface is a few noise widths thick (a chair's slats and legs, a
camel's legs, a sheet folded back on itself), the K nearest points of a point on one side
hold points of the other side too, and MRPCA fits one plane through both: each
iteration pulls the two sides towards their middle (on the PU-Net chair at 1 % noise the
default's output sat half a sigma inside the surface on average). This step looks, for
each neighbourhood to be solved, at its centre's :data:`SIDE_WIDTH` x K nearest points
(the test's *members*, on the previous iteration's positions):

1. their least-squares plane, and each member's height over it;
2. the heights' best split in two (the one that leaves the least squared deviation from
   the two groups' means; each group at least :data:`SIDE_SHARE` of the members);
3. two sheets if the groups' means lie more than ``side_gate`` pooled deviations apart
   (one noisy sheet splits at about 2.7 with many members: the means of a Gaussian's
   halves are 1.6 of their deviations, 0.6, apart; with few, chance passes 3 more
   often: on one Gaussian sheet 2.5 % of the neighbourhoods at K = 50, 7 % at 33, 22 %
   at 16, `tests/test_sides.py`) *and* both groups cover the same patch of the plane,
   their mean squared distances from the members' centroid within the plane within
   :data:`SIDE_FOOTPRINT` of each other: two sheets one above the other, not a crease
   (whose low group is the strip along the line and high group the faces beyond it) nor
   a curved cap (the middle against the rim);
4. where it is two sheets, the neighbourhood solved is the K nearest members on the
   centre's side of the split (by the same total order as the K nearest), where that
   side holds K; otherwise the K nearest, as without the step.

The test reads the centre's ``SIDE_WIDTH`` x K nearest, so that is the ball the tiled
run's halo check counts for the neighbourhood (:mod:`mrpca.worker.halo`): the tiled
result stays equal to the untiled one. The measurements behind the gate and the widths,
on the accuracy table, are in docs/algorithm.md (step 15).
"""

from __future__ import annotations

import numpy as np

from .noise import NoiseEstimate, thin_parts

__all__ = ["SIDE_GATE", "SIDE_WIDTH", "SIDE_SHARE", "SIDE_FOOTPRINT", "auto_side_gate",
           "side_width", "side_members", "two_sheets"]

#: side_gate='auto' where the cloud has thin parts: the groups' means this many pooled
#: deviations apart
SIDE_GATE = 3.0

#: the test looks at the centre's SIDE_WIDTH x K nearest points
SIDE_WIDTH = 3
#: each group of the split holds at least this share of them
SIDE_SHARE = 0.25
#: the groups' mean squared in-plane distances from the centroid within this ratio
SIDE_FOOTPRINT = 1.5
#: members per block of the test (its arrays hold a few floats per member and axis)
SIDE_BLOCK = 1_500_000


def auto_side_gate(est: NoiseEstimate) -> float:
    """side_gate='auto': :data:`SIDE_GATE` where the noise estimate sees thin parts
    (:func:`mrpca.core.noise.thin_parts`), else 0 (off)."""
    return SIDE_GATE if thin_parts(est) else 0.0


def side_width(k: int, gate: float, m: int | None = None) -> int:
    """How many nearest points a neighbourhood of ``k`` is chosen from (among ``m``):
    SIDE_WIDTH x k with the test on (``gate`` > 0), else ``k``."""
    width = SIDE_WIDTH * k if gate > 0 else k
    return width if m is None else min(width, m)


def two_sheets(points: np.ndarray, idx: np.ndarray, gate: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The test for each row of ``idx`` ((Q, W) members, the centre first, nearest
    first): (Q,) whether the members lie on two sheets, and (Q, W) which members lie on
    the centre's side of the split."""
    x = points[idx]
    d = x - x.mean(1, keepdims=True)
    scatter = np.einsum("qwi,qwj->qij", d, d)
    _, vec = np.linalg.eigh(scatter)
    normal = vec[:, :, 0]
    h = np.einsum("qwi,qi->qw", d, normal)
    q, w = h.shape
    hs = np.take_along_axis(h, np.argsort(h, axis=1), 1)
    cs, cs2 = np.cumsum(hs, 1), np.cumsum(hs * hs, 1)
    low = np.arange(1, w)  # the lower group's size at each cut
    s1, s12 = cs[:, :-1], cs2[:, :-1]
    s2, s22 = cs[:, -1:] - s1, cs2[:, -1:] - s12
    n1, n2 = low[None, :], (w - low)[None, :]
    sse = (s12 - s1 * s1 / n1) + (s22 - s2 * s2 / n2)
    least = int(np.ceil(SIDE_SHARE * w))
    sse = np.where((n1 >= least) & (n2 >= least), sse, np.inf)
    best = np.argmin(sse, 1)
    r = np.arange(q)
    apart = s2[r, best] / n2[0, best] - s1[r, best] / n1[0, best]
    spread = np.sqrt(sse[r, best] / (w - 2))
    stat = apart / np.maximum(spread, 1e-300)
    upper = h > hs[r, best][:, None]
    flat = d - h[..., None] * normal[:, None, :]
    rho2 = (flat * flat).sum(-1)
    with np.errstate(invalid="ignore", divide="ignore"):  # all heights equal: no split
        ratio = (rho2 * upper).sum(1) / upper.sum(1) / ((rho2 * ~upper).sum(1)
                                                        / (~upper).sum(1))
    fire = (stat > gate) & (ratio < SIDE_FOOTPRINT) & (ratio > 1 / SIDE_FOOTPRINT)
    return fire, upper == upper[:, :1]


def side_members(points: np.ndarray, idx: np.ndarray, k: int, gate: float
                 ) -> tuple[np.ndarray, int]:
    """The (Q, k) neighbourhoods to solve from the (Q, W) nearest ``idx`` of each centre
    (see the module docstring), and how many of them kept one side only."""
    out = np.ascontiguousarray(idx[:, :k])
    if idx.shape[1] <= k:
        return out, 0
    kept = 0
    step = max(1, SIDE_BLOCK // idx.shape[1])
    for start in range(0, len(idx), step):
        block = idx[start:start + step]
        fire, same = two_sheets(points, block, gate)
        rows = np.flatnonzero(fire)
        same = same[rows]
        rank = np.cumsum(same, 1)
        full = rank[:, -1] >= k  # the centre's side holds k members
        rows, same, rank = rows[full], same[full], rank[full]
        # the first k of the centre's side, in the members' order
        cols = np.argsort(~(same & (rank <= k)), axis=1, kind="stable")[:, :k]
        out[start + rows] = np.take_along_axis(block[rows], cols, 1)
        kept += len(rows)
    return out, kept
