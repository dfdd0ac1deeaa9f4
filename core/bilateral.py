"""A final bilateral pass (a departure from the paper).

After the last outer iteration (and the spreading moves, :mod:`.spread`), each point is
projected once onto the tangent planes of its nearest neighbours, weighed by distance and
by how far their normals turn from its own: the bilateral projection of Huang et al.,
"Edge-aware point set resampling" (ACM TOG 2013, section 4), which CGAL's
``bilateral_smooth_point_set`` implements. With the point p, its ``BILATERAL_K`` nearest
other points q_j and their normals n_j (each the smallest principal axis of the point's
own ``BILATERAL_K`` + 1 nearest, the point included, on the positions the pass starts
from; unoriented, so each n_j is turned to the side of p's own normal n):

    w_j = exp(-4 |p - q_j|^2 / R^2) x exp(-((1 - n . n_j) / (1 - cos SHARPNESS))^2)
    n'  = sum_j w_j n_j / |sum_j w_j n_j|
    p'  = p - n' x sum_j w_j (p - q_j) . n_j / sum_j w_j

with R = ``RADIUS`` times the distance to the ``BILATERAL_K``-th neighbour (CGAL takes
one R for the whole cloud, 0.95 times the largest such distance; a per-point R keeps the
pass a function of each point's surroundings, which a tiled run needs, and follows the
density where it varies). The normal kernel keeps the neighbours across a crease out of
the average, so the pass smooths along the faces and not over the edge.

Why (docs/benchmarks/README.md, item "Bends and creases of curved clouds"): MRPCA's
planes come from neighbourhoods of K points, K chosen for the noise; the pass's 32
nearest are a finer, normal-aware smoothing of what the planes leave, and on a curved
surface, where a neighbour's tangent plane lies outside the point (by d^2 / (2 rho) on
a sphere of radius rho), it moves the point outward, against the inward bias of the
K-balls (docs/algorithm.md step 11). It is made where the facet statistic reads curved surfaces
and the noise estimate sees no thin parts (no needle scale): on flat faces the crease
step already sharpens the edges (a pass there cost the polyhedra RMSE), and where a
part's two sides lie within one neighbourhood the unoriented normals cannot keep the far
side out (with CGAL's pass the PU-Net chair lost 3% of Chamfer).

The neighbourhoods are :class:`mrpca.core.knn.KnnIndex`'s (ordered by distance, then
global id) and every sum runs in that order, so a point's move is a function of the
positions and ids within its neighbours' neighbourhoods: :func:`bilateral_once` returns,
for each target, the radius of the ball that holds them (its K-th neighbour's distance
plus the largest of its neighbours' own), and a tile whose halo holds those balls
computes the moves bit for bit as the whole cloud does (a tiled run makes the pass a
stage of its own, docs/worker.md).
"""

from __future__ import annotations

import numpy as np

from .knn import KnnIndex

__all__ = ["BILATERAL_K", "auto_bilateral_passes", "bilateral", "bilateral_once"]

#: neighbours (besides the point) whose tangent planes the point is projected onto, and
#: the neighbourhood size (plus the point) of their normals
BILATERAL_K = 32
#: normal-kernel angle (degrees): a neighbour whose normal turns this far weighs e^-1
SHARPNESS = 30.0
#: the distance kernel's R, in units of the point's BILATERAL_K-th neighbour's distance
RADIUS = 1.0
#: points whose moves are computed at a time (temporaries of CHUNK x BILATERAL_K x 3;
#: the targets' neighbour lists, T x (BILATERAL_K + 1) indices, are held whole)
CHUNK = 50_000
#: a neighbourhood whose middle principal variance is at most this share of its largest
#: is a line or a single position (a pile of copies): no plane, so no PCA normal; the
#: point's normal from before the pass is taken instead (a blob test, the smallest
#: variance near the middle one, also caught real points at the tips of spot's horns
#: and the camel's feet)
LINE_SHARE = 1e-6


def auto_bilateral_passes(curved: bool, thin_parts: bool, copies: float = 1.0) -> int:
    """``bilateral_passes='auto'``: one pass on a cloud of curved surfaces without thin
    parts (the module docstring), none elsewhere, nor where the cloud repeats its points
    (``copies``, the noise estimate's points per position, above 1): the iterations
    leave a position's copies strung along its normal, and the 33 nearest of such a
    string are a line whose PCA axis lies in the surface (found by a review)."""
    return 1 if curved and not thin_parts and copies <= 1.0 else 0


def bilateral(points: np.ndarray, passes: int, normals: np.ndarray | None = None, *,
              ids: np.ndarray | None = None, workers: int = -1
              ) -> tuple[np.ndarray, np.ndarray]:
    """``passes`` bilateral passes over ``points`` (M, 3), ``normals`` (M, 3) the points'
    normals before them (taken where a neighbourhood has no plane; see
    :func:`bilateral_once`); ``ids`` break distance ties (see :class:`KnnIndex`). Returns
    the new positions and the last pass's normals (``normals`` as given, after none)."""
    pos = np.array(points, dtype=np.float64, copy=True)
    nrm = normals
    for _ in range(passes):
        pos, nrm, _radius = bilateral_once(pos, nrm, ids=ids, workers=workers)
    return pos, nrm


def bilateral_once(points: np.ndarray, normals: np.ndarray | None = None, *,
                   ids: np.ndarray | None = None, targets: np.ndarray | None = None,
                   workers: int = -1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One pass over the rows ``targets`` (default all; the other rows, a tile's halo,
    are only neighbours and stay where they are): (new positions (M, 3), the targets'
    new normals (T, 3), and for each target the radius of the ball that every point its
    move depends on lies in; inf where the cloud has too few points for a query, since
    the cloud around may hold more). ``normals`` (M, 3), the points' normals before the
    pass, stand in for the PCA normal of a neighbourhood without a plane (a pile of
    copies, a line: :data:`LINE_SHARE`), and are the targets' normals where the cloud
    has too few points for a query; without them, or where they are not finite, such a
    point keeps the PCA axis (and too few points give nan normals)."""
    pos = np.asarray(points, dtype=np.float64)
    m = len(pos)
    targets = np.arange(m) if targets is None else np.asarray(targets, dtype=np.intp)
    out = pos.copy()
    before = None if normals is None else np.asarray(normals, dtype=np.float64)
    if m < BILATERAL_K + 1:
        kept = np.full((len(targets), 3), np.nan) if before is None else before[targets]
        return out, kept, np.full(len(targets), np.inf)
    index = KnnIndex(pos, ids=ids, workers=workers)
    # the targets' neighbours need normals too: every row a target's neighbourhood holds
    # (the targets' own neighbourhoods are those already queried)
    nb_t = index.query(BILATERAL_K + 1, targets)
    nrm = np.full_like(pos, np.nan)
    reach = np.zeros(m)
    reach[targets] = nb_t.radius
    for lo in range(0, len(targets), CHUNK):
        sl = slice(lo, lo + CHUNK)
        nrm[targets[sl]] = _pca_normals(pos[nb_t.idx[sl]], _rows(before, targets[sl]))
    rest = np.setdiff1d(np.unique(nb_t.idx), targets, assume_unique=True)
    for lo in range(0, len(rest), CHUNK):
        rows = rest[lo:lo + CHUNK]
        nb = index.query(BILATERAL_K + 1, rows)
        nrm[rows] = _pca_normals(pos[nb.idx], _rows(before, rows))
        reach[rows] = nb.radius
    new_n = np.empty((len(targets), 3))
    for lo in range(0, len(targets), CHUNK):
        sl = slice(lo, lo + CHUNK)
        rows, others = targets[sl], nb_t.idx[sl, 1:]
        out[rows], new_n[sl] = _project(pos, nrm, rows, others, RADIUS * nb_t.radius[sl])
    radius = nb_t.radius + reach[nb_t.idx].max(axis=1)
    return out, new_n, radius


def _rows(a: np.ndarray | None, rows: np.ndarray) -> np.ndarray | None:
    return None if a is None else a[rows]


def _pca_normals(hood: np.ndarray, before: np.ndarray | None) -> np.ndarray:
    """The smallest principal axis of each neighbourhood ``hood`` (M, k, 3), or the
    normal ``before`` (M, 3) where the neighbourhood has no plane and that is finite."""
    c = hood - hood.mean(axis=1, keepdims=True)
    val, vec = np.linalg.eigh(np.einsum("mki,mkj->mij", c, c))
    axis = vec[:, :, 0]
    if before is not None:
        take = ~(val[:, 1] > LINE_SHARE * val[:, 2]) & np.isfinite(before).all(axis=1)
        axis[take] = before[take]
    return axis


def _project(pos: np.ndarray, nrm: np.ndarray, rows: np.ndarray, others: np.ndarray,
             big_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The new positions and normals of the points ``rows`` from their neighbours
    ``others`` (rows x k) and distance-kernel radii ``big_r`` (the module docstring)."""
    n = nrm[rows]
    nj = nrm[others]                                          # (R, k, 3)
    side = np.where(np.einsum("mj,mkj->mk", n, nj) < 0, -1.0, 1.0)
    nj = nj * side[..., None]
    d = pos[rows, None, :] - pos[others]                      # neighbour -> point
    d2 = np.einsum("mkj,mkj->mk", d, d)
    band = (1.0 - np.cos(np.deg2rad(SHARPNESS))) ** 2
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        w = np.exp(-4.0 * d2 / (big_r * big_r)[:, None]) \
            * np.exp(-(1.0 - np.einsum("mj,mkj->mk", n, nj)) ** 2 / band)
        total = w.sum(axis=1)
        height = np.einsum("mk,mk->m", w, np.einsum("mkj,mkj->mk", d, nj)) / total
        nsum = np.einsum("mk,mkj->mj", w, nj)
        new_n = nsum / np.linalg.norm(nsum, axis=1, keepdims=True)
        new_p = pos[rows] - new_n * height[:, None]
    # a point whose neighbours all coincide with it (a pile of copies: no radius, no
    # plane) or whose weights vanish stays where it is, with its normal (its normal from
    # before the pass where its neighbourhood has no plane: _pca_normals)
    bad = ~(np.isfinite(new_p).all(axis=1) & np.isfinite(new_n).all(axis=1) & (total > 0))
    new_p[bad] = pos[rows][bad]
    new_n[bad] = n[bad]
    return new_p, new_n
