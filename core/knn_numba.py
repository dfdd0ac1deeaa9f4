"""Compiled row ordering for :mod:`mrpca.core.knn` (same arithmetic, same order)."""

from __future__ import annotations

import numba as nb


@nb.njit(parallel=True, cache=True, nogil=True, fastmath=False)
def order_rows(points, ids, c, cand, d2):
    """In place: sort each row of ``cand`` by (squared distance, id), centre first."""
    Q, kk = cand.shape
    for q in nb.prange(Q):
        ci = c[q]
        px, py, pz = points[ci, 0], points[ci, 1], points[ci, 2]
        for l in range(kk):
            j = cand[q, l]
            if j == ci:
                d2[q, l] = -1.0
            else:
                dx = points[j, 0] - px
                dy = points[j, 1] - py
                dz = points[j, 2] - pz
                d2[q, l] = (dx * dx + dy * dy) + dz * dz
        # insertion sort: the tree returns rows almost sorted already
        for l in range(1, kk):
            dj = d2[q, l]
            jj = cand[q, l]
            ij = ids[jj]
            m = l - 1
            while m >= 0 and (d2[q, m] > dj or (d2[q, m] == dj and ids[cand[q, m]] > ij)):
                d2[q, m + 1] = d2[q, m]
                cand[q, m + 1] = cand[q, m]
                m -= 1
            d2[q, m + 1] = dj
            cand[q, m + 1] = jj
