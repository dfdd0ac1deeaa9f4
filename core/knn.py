"""K-nearest-neighbour search with a deterministic, tiling-proof tie rule.

A neighbourhood is the point itself followed by its K-1 nearest other points, ordered by
(squared distance, global id). Distances are recomputed here in one fixed arithmetic, so
the choice of neighbours is a function of the coordinates and the ids alone: neither the
k-d tree's internal order nor which other points share a tile can change it. Exact ties
(quantised LAS coordinates, duplicate points) and near-ties within rounding of the tree's
own distances are resolved by querying further until the K-th member is unambiguous;
a point that is one of K or more exact copies (a pile of returns at one spot, a repeated
row) takes its K-1 lowest-id copies at once, from the points sorted by (position, id),
instead of querying until the tree returns every copy (quadratic in their number).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .interrupts import tree_query
from .rpca import numba_available

__all__ = ["Neighbourhoods", "KnnIndex"]

# Relative band within which two squared distances may be ordered differently by the
# k-d tree and by our arithmetic (both are correctly rounded sums of three squares).
_NEAR_TIE = 1e-9

#: the rows queried again (wider) past this many candidates are sorted by numpy's
#: lexsort, not the compiled insertion sort: the tree returns rows nearly in order, but a
#: row queried again is one with ties, and where many candidates tie (a pile of copies at
#: one distance, their ids in any order) insertion is quadratic in the row's length (the
#: two give the same order)
_INSERTION_MAX = 256


@dataclass
class Neighbourhoods:
    """K-neighbourhoods of a set of query points.

    Attributes
    ----------
    idx : (Q, K) intp
        indices into the indexed points; ``idx[:, 0]`` is the query point itself.
    radius : (Q,) float64
        distance from the query point to its farthest (K-th) member.
    inner_radius : (Q,) float64 or None
        with ``KnnIndex.query(..., inner=J)``: the distance to the J-th member, so that
        ``idx[:, :J]`` and ``inner_radius`` are the J-neighbourhoods, bit for bit.
    """

    idx: np.ndarray
    radius: np.ndarray
    inner_radius: np.ndarray | None = None


def _sq_dist(points: np.ndarray, centre_idx: np.ndarray, cand: np.ndarray) -> np.ndarray:
    diff = points[cand] - points[centre_idx][:, None, :]
    return (diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1]) + diff[..., 2] * diff[..., 2]


def _order_rows(points, ids, c, cand, compiled):
    """Sort each row of candidates by (squared distance, id), the centre itself first;
    returns the sorted candidates and their squared distances (-1 for the centre)."""
    if compiled:
        from .knn_numba import order_rows

        cand = cand.copy()
        d2 = np.empty(cand.shape)
        order_rows(points, ids, c, cand, d2)
        return cand, d2
    d2 = _sq_dist(points, c, cand)
    d2[cand == c[:, None]] = -1.0  # the point itself always comes first
    order = np.lexsort((ids[cand], d2), axis=-1)
    return np.take_along_axis(cand, order, axis=1), np.take_along_axis(d2, order, axis=1)


class KnnIndex:
    """A k-d tree over ``points`` answering K-neighbourhood queries.

    Parameters
    ----------
    points : (M, 3) float64
        positions to index (and to query).
    ids : (M,) int64, optional
        unique global point ids used to break distance ties (what makes the order a
        total one); default ``arange(M)``.
    workers : int
        threads for the tree queries (scipy's ``workers``; -1 = all cores).
    """

    def __init__(self, points: np.ndarray, ids: np.ndarray | None = None, workers: int = -1):
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.n = len(self.points)
        self.ids = np.arange(self.n, dtype=np.int64) if ids is None else np.asarray(ids, np.int64)
        self.workers = workers
        self.compiled = numba_available()
        self.tree = cKDTree(self.points, leafsize=16, balanced_tree=False, compact_nodes=False)
        self._copies: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._x_run: int | None = None  # the most points that share one x coordinate

    def _copy_groups(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every point's exact copies (itself included): (order, start, size, rank), the
        points sorted by (position, id), and for each point where its group starts in
        that order, how many it holds and where the point itself stands in it. Made on
        the first query that meets a pile of copies."""
        if self._copies is None:
            p = self.points
            order = np.lexsort((self.ids, p[:, 2], p[:, 1], p[:, 0]))
            q = p[order]
            new = np.ones(self.n, dtype=bool)
            new[1:] = np.any(q[1:] != q[:-1], axis=1)
            first = np.flatnonzero(new)
            group = np.cumsum(new) - 1
            sizes = np.diff(np.append(first, self.n))
            start, size, rank = (np.empty(self.n, dtype=np.intp) for _ in range(3))
            start[order] = first[group]
            size[order] = sizes[group]
            rank[order] = np.arange(self.n) - first[group]
            self._copies = (order, start, size, rank)
        return self._copies

    def _piled(self, c: np.ndarray, k: int) -> np.ndarray:
        """Which centres ``c`` are one of K or more exact copies of a position (the tree
        would scan every copy for each of them: their number squared). A cheap test
        first: no x coordinate shared by K points, no such pile."""
        if self._x_run is None:
            x = np.sort(self.points[:, 0])
            change = np.flatnonzero(np.diff(x) != 0)
            self._x_run = int(np.diff(np.concatenate([[-1], change, [self.n - 1]])).max())
        if self._x_run < k:
            return np.zeros(len(c), dtype=bool)
        return self._copy_groups()[2][c] >= k

    def _from_copies(self, c: np.ndarray, k: int) -> np.ndarray:
        """The K-neighbourhoods of centres ``c``, each one of K or more exact copies: the
        centre, then its K-1 lowest-id copies, all at distance 0, which the (distance,
        id) order puts before any other point."""
        order, start, _, rank = self._copy_groups()
        j = np.arange(k - 1)[None, :]
        at = start[c][:, None] + j + (j >= rank[c][:, None])   # skip the centre itself
        return np.concatenate([c[:, None], order[at]], axis=1)

    def query(self, k: int, centres: np.ndarray | None = None,
              inner: int | None = None) -> Neighbourhoods:
        """K-neighbourhoods of the points ``centres`` (indices; default all). With
        ``inner`` (J <= K) the J-neighbourhoods come with them: the members are ordered
        by (squared distance, id), a total order, so the first J of the K nearest are the
        J nearest, and ``inner_radius`` is the J-th member's distance in the same
        arithmetic as a J query's ``radius``."""
        if centres is None:
            centres = np.arange(self.n)
        centres = np.asarray(centres, dtype=np.intp)
        if k > self.n:
            raise ValueError(f"k={k} exceeds the number of points {self.n}")
        q = len(centres)
        idx = np.empty((q, k), dtype=np.intp)
        radius = np.empty(q, dtype=np.float64)
        if inner is not None and not 1 <= inner <= k:
            raise ValueError(f"inner={inner} must lie in 1..k={k}")
        inner_radius = None if inner is None else np.empty(q, dtype=np.float64)
        piled = self._piled(centres, k)
        if piled.any():
            rows = np.flatnonzero(piled)
            idx[rows] = self._from_copies(centres[rows], k)
            radius[rows] = 0.0
            if inner is not None:
                inner_radius[rows] = 0.0
        todo = np.flatnonzero(~piled)
        first = kk = min(k + 1, self.n)
        while len(todo):
            c = centres[todo]
            _, cand = tree_query(self.tree, self.points[c], k=kk, workers=self.workers)
            cand = cand.reshape(len(todo), kk).astype(np.intp, copy=False)
            cand, d2 = _order_rows(self.points, self.ids, c, cand, self.compiled and (
                kk == first or kk <= _INSERTION_MAX))
            if kk == self.n:
                ok = np.ones(len(todo), dtype=bool)
            else:
                # Unambiguous when the first k-1 others are strictly closer than the
                # first candidate left out, beyond rounding of the tree's distances,
                # and the point itself was among the candidates.
                kth, nxt = d2[:, k - 1], d2[:, kk - 1]
                ok = (nxt - kth > _NEAR_TIE * np.maximum(nxt, 0.0)) & (d2[:, 0] < 0)
            rows = todo[ok]
            idx[rows] = cand[ok, :k]
            radius[rows] = np.sqrt(np.maximum(d2[ok, k - 1], 0.0))
            if inner is not None:
                inner_radius[rows] = np.sqrt(np.maximum(d2[ok, inner - 1], 0.0))
            todo = todo[~ok]
            kk = min(2 * kk, self.n)
        return Neighbourhoods(idx=idx, radius=radius, inner_radius=inner_radius)
