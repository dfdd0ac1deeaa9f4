"""Compiled open-boundary step: the same search as :func:`mrpca.core.boundary.boundary_shift`,
one neighbourhood per loop iteration, neighbourhoods in parallel (``numba.prange``); the
numpy path is the reference and is tested equal to it."""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .boundary import (
    _E,
    _INSIDE,
    _LOG_PHI_FLOOR,
    _LOG_SIG,
    _LOG_SIG_STEP,
    FINE,
    FOLD_FRACTION,
    INNER_REACH,
    MAX_OVERSHOOT,
    MIN_OFFSET,
    ON_PLANE,
    SPARSE_GAP,
    STEPS,
    log_z_table,
)
from .rpca_numba import _opts, _perp_pair

__all__ = ["shift_numba"]

#: log Phi(x) for x above this is below 1e-17 in magnitude: skipped (the numpy path adds it)
_SKIP = 8.5


@nb.njit(**_opts)
def _log_phi(x):
    return math.log(0.5 * math.erfc(max(x, _LOG_PHI_FLOOR) * -0.7071067811865476))


@nb.njit(**_opts)
def _ll(s, on, K, count, e, inv_sig, lz):
    acc = 0.0
    for l in range(1, K):  # not the centre: it is what is judged
        if on[l]:
            x = (e - s[l]) * inv_sig
            if x < _SKIP:
                acc += _log_phi(x)
    return acc - count * lz


@nb.njit(**_opts)
def _column(points, idx, L, b, l, ci, n0, n1, n2, a0, a1, a2, b0, b1, b2):
    """Column l of neighbourhood b, relative to its centre ci: its distance to the fitted
    plane (from its estimate L) and its in-plane coordinates on the basis (a, b)."""
    j = idx[b, l]
    y0 = points[j, 0] - points[ci, 0]
    y1 = points[j, 1] - points[ci, 1]
    y2 = points[j, 2] - points[ci, 2]
    d = ((y0 - L[b, l, 0]) * n0 + (y1 - L[b, l, 1]) * n1 + (y2 - L[b, l, 2]) * n2)
    return d, y0 * a0 + y1 * a1 + y2 * a2, y0 * b0 + y1 * b1 + y2 * b2


@nb.njit(parallel=True, **_opts)
def _kernel(points, centres, idx, L, normal, fit, sigma, E, log_z, log_sig0, log_sig_step,
            n_sig, min_offset, on_plane, fold, reach, fine_n, steps, inside, sparse_gap,
            max_over, shift):
    B, K = idx.shape
    for b in nb.prange(B):
        if not math.isfinite(fit[b]):
            continue  # no plane (a needle, a cluster of copies): no boundary
        n0, n1, n2 = normal[b, 0], normal[b, 1], normal[b, 2]
        a0, a1, a2, b0, b1, b2 = _perp_pair(n0, n1, n2)
        ci = centres[b]
        gx = 0.0
        gy = 0.0
        r2 = 0.0
        count = 0
        # first pass, every neighbourhood: the centroid of the columns on the plane
        for l in range(K):
            d, x, y = _column(points, idx, L, b, l, ci, n0, n1, n2, a0, a1, a2, b0, b1, b2)
            if not abs(d) <= on_plane:
                continue
            count += 1
            gx += x
            gy += y
            r2 = max(r2, x * x + y * y)
        R = math.sqrt(r2)
        g = math.hypot(gx, gy)
        if not (g > min_offset * R * count and R > 0
                and math.pi * R <= 2.0 * sparse_gap * sigma * count):
            continue
        # second pass, boundary candidates only: every column's outward coordinate
        dx, dy = -gx / g, -gy / g
        on = np.empty(K, dtype=np.bool_)
        proj = np.empty(K)
        s = np.empty(K)
        inner = np.inf
        for l in range(K):
            d, x, y = _column(points, idx, L, b, l, ci, n0, n1, n2, a0, a1, a2, b0, b1, b2)
            on[l] = abs(d) <= on_plane
            proj[l] = x * dx + y * dy
            s[l] = proj[l] / R
            if on[l]:
                inner = min(inner, s[l])
        if not inner < -reach:
            continue
        sig = sigma / R
        count -= 1 if on[0] else 0
        t = min(max((math.log(sig) - log_sig0) / log_sig_step, 0.0), n_sig - 1.0)
        i = min(int(t), n_sig - 2)
        f = t - i
        inv = 1.0 / sig
        n_stage = fine_n // steps[0] + 1
        lls = np.empty(n_stage)
        cols = np.empty(n_stage, dtype=np.int64)
        for q in range(n_stage):
            cols[q] = q * steps[0]
        early = False
        for st in range(len(steps)):
            jbest = 0
            for q in range(n_stage):
                jf = cols[q]
                lls[q] = _ll(s, on, K, count, E[jf], inv,
                             log_z[jf, i] * (1.0 - f) + log_z[jf, i + 1] * f)
                if lls[q] > lls[jbest]:
                    jbest = q
            if st == 0 and cols[jbest] >= inside:
                early = True  # the line stays on the inside of the centre: no move
                break
            if st + 1 < len(steps):
                best = cols[jbest]
                prev, step = steps[st], steps[st + 1]
                for q in range(n_stage):
                    cols[q] = min(max(best - prev + q * step, 0), fine_n)
        if early:
            continue
        at = cols[jbest]
        if at == 0 or at == fine_n:
            e = E[at]
        else:
            jj = min(max(jbest, 1), n_stage - 2)
            a, m, c = lls[jj - 1], lls[jj], lls[jj + 1]
            curv = a - 2.0 * m + c
            nudge = 0.5 * (a - c) / curv if curv < 0 else 0.0
            e = E[cols[jj]] + min(max(nudge, -1.0), 1.0) * (E[steps[-1]] - E[0])
        beyond = 0
        for l in range(K):
            if not on[l] and proj[l] > e * R:
                beyond += 1
        if beyond > fold * K:
            continue
        if e < 0:
            over = min(-e * R, max_over)
            shift[b, 0] = -over * (dx * a0 + dy * b0)
            shift[b, 1] = -over * (dx * a1 + dy * b1)
            shift[b, 2] = -over * (dx * a2 + dy * b2)


def shift_numba(points, c, idx, L, normal, sigma, fit):
    """Compiled :func:`mrpca.core.boundary.boundary_shift`, from the columns' indices."""
    B, K = idx.shape
    shift = np.zeros((B, 3))
    if sigma <= 0 or not B:
        return shift
    _kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(c),
            np.ascontiguousarray(idx), L, np.ascontiguousarray(normal),
            np.ascontiguousarray(fit, dtype=np.float64), float(sigma), _E,
            log_z_table(), float(_LOG_SIG[0]), float(_LOG_SIG_STEP), len(_LOG_SIG), MIN_OFFSET,
            ON_PLANE * float(sigma), FOLD_FRACTION, INNER_REACH, FINE,
            np.asarray(STEPS, dtype=np.int64), _INSIDE, SPARSE_GAP,
            MAX_OVERSHOOT * float(sigma), shift)
    return shift
