"""K per point where the density varies (a departure from the paper).

The paper takes one K for the whole cloud, and so does the automatic K
(:func:`mrpca.core.noise.auto_k`). A terrestrial scan or a photogrammetric cloud is
sampled more densely near the scanner or the cameras: one K there spans a small patch
where the cloud is dense (a plane fit of few noise widths' reach, whose variance is
large) and a wide one where it is sparse (whose curvature bias is large). A plane fit's
squared bias on a surface curved by kappa grows as kappa^2 a^4 with the neighbourhood's
radius a and its variance falls as sigma^2 / (rho a^2), so the best radius goes as
rho^(-1/6) and the best K = pi rho a^2 as rho^(2/3) (docs/benchmarks/README.md, "Clouds
whose density varies", measured on thinned clouds).

Where the cloud's density varies enough (:func:`density_spread` of the frame's noise
sample above :data:`SPREAD_GATE`; on every cloud of the accuracy table it is below),
each point gets a *level* from its density read in its surface's plane on the input
positions (:func:`inplane_density`), and its neighbourhood holds K x 2^(level / 2)
points (:func:`level_k`), K the automatic one, the density's median the reference:

    level = round(2 log2((rho / rho_ref)^GAMMA)), clipped to LEVELS (0 ... 3).

K grows where the cloud is denser than its median and is never made smaller: levels
below 0 (x0.5, x0.71 where it is sparser) gained 2-8% more on three organic meshes but
lost as much or more on the rest, and put a sphere, two planes and a cube 3-13% behind
one K, where the sparse part's variance is what a smaller K adds
(docs/benchmarks/README.md, "Clouds whose density varies").

The levels are read once, in the first iteration, and kept for the others. A point's
level needs its :data:`SMOOTH_K` nearest's densities, each from its own
:data:`PLANE_K` nearest: the ball of that second hop is what the tiled run's halo must
hold (:func:`levels_of`, ``radius``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .errors import TooFewPoints
from .interrupts import tree_query
from .knn import KnnIndex

__all__ = ["PLANE_K", "SMOOTH_K", "SPREAD_GATE", "GAMMA", "LEVELS", "MAX_GATE_CENTRES",
           "Levels", "inplane_density", "density_spread", "reference_density", "level_k",
           "levels_of"]

#: the in-plane density of a point reads its PLANE_K nearest ...
PLANE_K = 64
#: ... and is the median of that over its SMOOTH_K nearest
SMOOTH_K = 16
#: the per-point K acts where the 90th over the 10th percentile of the density is above
#: this (the accuracy table's clouds: 2.39 at most; thinned by a scanner's 1/r^2: 2.8-5)
SPREAD_GATE = 2.6
#: K grows as the density to this power
GAMMA = 2.0 / 3.0
#: the levels (K x 2^(level / 2)): x1 ... x2.83 (see the module docstring)
LEVELS = (0, 3)
#: the gate and the reference read the densities of at most this many of the sample's
#: points (evenly strided)
MAX_GATE_CENTRES = 2_000
#: members per block of the density's fits
_BLOCK = 1_500_000


def _raw_density(points: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """k / (2 pi (l1 + l2)) of each row of ``idx`` ((Q, k) members): l1 and l2 the two
    largest variances of the members (a uniform disc of radius a holds k = rho pi a^2
    points and has l1 + l2 = a^2 / 2, whatever the noise across it, which goes to l3)."""
    k = idx.shape[1]
    out = np.empty(len(idx))
    step = max(1, _BLOCK // k)
    for s in range(0, len(idx), step):
        x = points[idx[s:s + step]]
        d = x - x.mean(axis=1, keepdims=True)
        ev = np.linalg.eigvalsh(np.einsum("qwi,qwj->qij", d, d) / k)
        with np.errstate(divide="ignore"):
            out[s:s + step] = k / (2.0 * math.pi * (ev[:, 1] + ev[:, 2]))
    return out


def inplane_density(index: KnnIndex, rows: np.ndarray | None = None,
                    n_total: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The in-plane density of the indexed points ``rows`` (default all): the median over
    each one's SMOOTH_K nearest of their :func:`_raw_density` (of their PLANE_K
    nearest); and the radius of the ball that holds all it read (each of the SMOOTH_K
    nearest's distance plus its own PLANE_K-th neighbour's). The counts are held to the
    whole cloud's ``n_total`` points (default: the indexed), not a tile's: a tile that
    holds fewer raises TooFewPoints (its halo is widened), it is not read with fewer."""
    rows = np.arange(index.n) if rows is None else np.asarray(rows, dtype=np.intp)
    n = n_total or index.n
    kp, ks = min(PLANE_K, n), min(SMOOTH_K, n)
    if kp > index.n:
        raise TooFewPoints(kp, index.n)
    near = index.query(ks, rows)
    need, inv = np.unique(near.idx, return_inverse=True)
    inv = inv.reshape(near.idx.shape)
    # in blocks of _BLOCK members, as the iterations' own queries (found by review: the
    # whole tile's PLANE_K neighbourhoods at once took about 3 KB a point)
    raw, wide_radius = np.empty(len(need)), np.empty(len(need))
    step = max(1, _BLOCK // kp)
    for s in range(0, len(need), step):
        wide = index.query(kp, need[s:s + step])
        raw[s:s + step] = _raw_density(index.points, wide.idx)
        wide_radius[s:s + step] = wide.radius
    radius = np.empty(len(rows))
    step = max(1, _BLOCK // ks)
    for s in range(0, len(rows), step):
        members = index.points[near.idx[s:s + step]]
        reach = np.linalg.norm(members - index.points[rows[s:s + step]][:, None, :], axis=2)
        radius[s:s + step] = (reach + wide_radius[inv[s:s + step]]).max(axis=1)
    return np.median(raw[inv], axis=1), np.maximum(radius, near.radius)


def _smoothed(points: np.ndarray, wide: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """The median over each row of ``inv`` ((Q, SMOOTH_K) rows of ``wide``) of the
    :func:`_raw_density` of ``wide`` ((U, PLANE_K) members)."""
    return np.median(_raw_density(points, wide)[inv], axis=1)


def density_spread(density: np.ndarray) -> float:
    """The 90th over the 10th percentile of a cloud's densities (1 where it has none)."""
    finite = density[np.isfinite(density) & (density > 0)]
    if len(finite) < 2:
        return 1.0
    lo, hi = np.quantile(finite, [0.1, 0.9])
    return float(hi / lo)


def reference_density(sample: np.ndarray) -> float:
    """The frame's reference density from its noise sample ((S, 3) points): the median
    in-plane density of up to MAX_GATE_CENTRES of them, where their spread passes
    SPREAD_GATE; 0 (one K for the whole cloud) where it does not, or where the sample
    holds too few points to read it."""
    if len(sample) < 4 * PLANE_K:
        return 0.0
    # the k-d tree's own neighbours (no tie order: one array, one answer), a few times
    # faster than the tiles' exact queries
    points = np.ascontiguousarray(sample, dtype=np.float64)
    tree = cKDTree(points)
    rows = np.arange(0, len(points), max(1, -(-len(points) // MAX_GATE_CENTRES)))
    near = tree_query(tree, points[rows], k=SMOOTH_K, workers=-1)[1]
    need, inv = np.unique(near, return_inverse=True)
    wide = tree_query(tree, points[need], k=PLANE_K, workers=-1)[1]
    density = _smoothed(points, wide, inv.reshape(near.shape))
    if density_spread(density) <= SPREAD_GATE:
        return 0.0
    return float(np.median(density[np.isfinite(density)]))


def level_k(k: int, level: int, m: int | None = None) -> int:
    """The neighbourhood size of a level: K x 2^(level / 2), at least 8, at most ``m``
    (level 0: K itself, whatever ``m``)."""
    if not level:
        return k
    kl = max(8, int(round(k * 2.0 ** (level / 2.0))))
    return kl if m is None else min(kl, m)


@dataclass
class Levels:
    """Each point's level (int8) and the radius of the ball it was read from."""

    level: np.ndarray
    radius: np.ndarray


def levels_of(index: KnnIndex, rows: np.ndarray, reference: float,
              n_total: int | None = None) -> Levels:
    """The levels of the indexed points ``rows`` for the frame's ``reference`` density
    (see the module docstring; ``n_total`` as for :func:`inplane_density`)."""
    density, radius = inplane_density(index, rows, n_total)
    with np.errstate(divide="ignore", invalid="ignore"):
        want = 2.0 * GAMMA * np.log2(density / reference)
    # a stack of copies (l1 + l2 = 0) is as dense as it gets; nothing read, K itself
    want = np.nan_to_num(want, nan=0.0, posinf=LEVELS[1], neginf=LEVELS[0])
    level = np.clip(np.rint(want), *LEVELS).astype(np.int8)
    return Levels(level=level, radius=radius)
