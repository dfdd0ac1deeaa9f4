"""Compiled kernels of :mod:`mrpca.core.accumulate` (sequential: the order is the point)."""

from __future__ import annotations

import math

import numba as nb

_opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@nb.njit(**_opts)
def add_batch(idx, centre, L, w2, flagged, num, den, n_out, n_mem):
    B, K = idx.shape
    for b in range(B):
        for l in range(K):
            j = idx[b, l]
            w = w2[b, l]
            # the same arithmetic as the numpy path: (L + centre) * w2, then +=
            num[j, 0] += (L[b, l, 0] + centre[b, 0]) * w
            num[j, 1] += (L[b, l, 1] + centre[b, 1]) * w
            num[j, 2] += (L[b, l, 2] + centre[b, 2]) * w
            den[j] += w
            if flagged[b, l]:
                n_out[j] += 1.0
            n_mem[j] += 1.0


@nb.njit(**_opts)
def keep_best(idx, fit, centre_gid, normal, best_fit, best_gid, best_normal):
    B, K = idx.shape
    for b in range(B):
        f = fit[b]
        g = centre_gid[b]
        for l in range(K):
            j = idx[b, l]
            if f < best_fit[j] or (f == best_fit[j] and g < best_gid[j]):
                best_fit[j] = f
                best_gid[j] = g
                best_normal[j, 0] = normal[b, 0]
                best_normal[j, 1] = normal[b, 1]
                best_normal[j, 2] = normal[b, 2]


@nb.njit(**_opts)
def add_vectors(idx, hn, total, count):
    """Sequential, in (neighbourhood, slot) order: the sums of the numpy path's
    ``np.add.at``, to the bit. Rows of ``hn`` with a nan are skipped."""
    B, K = idx.shape
    for b in range(B):
        if not (math.isfinite(hn[b, 0]) and math.isfinite(hn[b, 1])
                and math.isfinite(hn[b, 2])):
            continue
        for k in range(K):
            j = idx[b, k]
            total[j, 0] += hn[b, 0]
            total[j, 1] += hn[b, 1]
            total[j, 2] += hn[b, 2]
            count[j] += 1.0
