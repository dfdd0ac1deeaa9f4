"""Compiled kernels of :mod:`mrpca.core.curvature` (the numpy path is the reference;
``tests/test_curvature.py`` holds them together)."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")


@nb.njit(**_opts)
def _perp(r):
    """The two in-plane axes of :func:`mrpca.core.rpca._perp_basis`, for one normal."""
    ax = 0
    if abs(r[1]) < abs(r[ax]):
        ax = 1
    if abs(r[2]) < abs(r[ax]):
        ax = 2
    e = np.zeros(3)
    e[ax] = 1.0
    a = np.array([r[1] * e[2] - r[2] * e[1], r[2] * e[0] - r[0] * e[2],
                  r[0] * e[1] - r[1] * e[0]])
    a /= math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])
    b = np.array([r[1] * a[2] - r[2] * a[1], r[2] * a[0] - r[0] * a[2],
                  r[0] * a[1] - r[1] * a[0]])
    return a, b


@nb.njit(parallel=True, **_opts)
def mean_curvature(Y, normal, use):
    """Same as :func:`mrpca.core.curvature.mean_curvature`, one pass per neighbourhood."""
    B, K = Y.shape[0], Y.shape[1]
    out = np.empty(B)
    for bb in nb.prange(B):
        n = normal[bb]
        ea, eb = _perp(n)
        cnt = 0.0
        ss = 0.0
        for k in range(K):
            if use[bb, k]:
                dx = Y[bb, k, 0] - Y[bb, 0, 0]
                dy = Y[bb, k, 1] - Y[bb, 0, 1]
                dz = Y[bb, k, 2] - Y[bb, 0, 2]
                u = dx * ea[0] + dy * ea[1] + dz * ea[2]
                v = dx * eb[0] + dy * eb[1] + dz * eb[2]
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
                u = (dx * ea[0] + dy * ea[1] + dz * ea[2]) / s
                v = (dx * eb[0] + dy * eb[1] + dz * eb[2]) / s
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
