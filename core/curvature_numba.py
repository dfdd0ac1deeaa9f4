"""Compiled kernels of :mod:`mrpca.core.curvature` (the numpy path is the reference;
``tests/test_curvature.py`` holds them together)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .rpca_numba import _opts, _perp_pair


@nb.njit(parallel=True, **_opts)
def mean_curvature(Y, normal, use):
    """Same as :func:`mrpca.core.curvature.mean_curvature`, one pass per neighbourhood."""
    B, K = Y.shape[0], Y.shape[1]
    out = np.empty(B)
    for bb in nb.prange(B):
        n = normal[bb]
        a0, a1, a2, b0, b1, b2 = _perp_pair(n[0], n[1], n[2])
        cnt = 0.0
        ss = 0.0
        for k in range(K):
            if use[bb, k]:
                dx = Y[bb, k, 0] - Y[bb, 0, 0]
                dy = Y[bb, k, 1] - Y[bb, 0, 1]
                dz = Y[bb, k, 2] - Y[bb, 0, 2]
                u = dx * a0 + dy * a1 + dz * a2
                v = dx * b0 + dy * b1 + dz * b2
                cnt += 1.0
                ss += u * u + v * v
        s = math.sqrt(ss / max(cnt, 1.0))
        if cnt < 6 or not (s > 0) or not math.isfinite(s):
            out[bb] = np.nan
            continue
        M = np.zeros((6, 6))
        rhs = np.zeros(6)
        a = np.empty(6)
        for k in range(K):
            if use[bb, k]:
                dx = Y[bb, k, 0] - Y[bb, 0, 0]
                dy = Y[bb, k, 1] - Y[bb, 0, 1]
                dz = Y[bb, k, 2] - Y[bb, 0, 2]
                u = (dx * a0 + dy * a1 + dz * a2) / s
                v = (dx * b0 + dy * b1 + dz * b2) / s
                h = dx * n[0] + dy * n[1] + dz * n[2]
                a[0], a[1], a[2], a[3], a[4], a[5] = 1.0, u, v, u * u, v * v, u * v
                for i in range(6):
                    rhs[i] += a[i] * h
                    for j in range(i, 6):
                        M[i, j] += a[i] * a[j]
        for i in range(6):
            for j in range(i):
                M[i, j] = M[j, i]
        det = np.linalg.det(M)
        if not math.isfinite(det) or abs(det) <= 1e-12 * cnt ** 6:
            out[bb] = np.nan
            continue
        coef = np.linalg.solve(M, rhs)
        out[bb] = (coef[3] + coef[4]) / (s * s)
    return out
