"""Compiled kernel of :func:`mrpca.core.crease.crease_models` (the numpy path is the
reference; ``tests/test_crease.py`` holds them together).

One neighbourhood per loop iteration, neighbourhoods in parallel: the same candidate
test, seeds, alternating fits, band refits, gates and half-planes as the numpy code,
with each plane's normal from the analytic 3x3 eigensolver of the RPCA kernel
(:func:`mrpca.core.rpca_numba._frame_sym3`, the conventions of
:func:`mrpca.core.rpca.frames_of_scatter`). The two differ by rounding only, which can
tip a decision that sits on a gate's threshold.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .crease import (
    BAND_REFITS,
    BAND_SHARE,
    CANDIDATE_DEG,
    CORNER_DEG,
    LLOYD_ITERATIONS,
    MAX_BETWEEN_SHARE,
    MAX_RESIDUAL_RATIO,
    MIN_FACE,
    MIN_SEPARATION_DEG,
    MIN_SHARE,
)
from .rpca_numba import _frame_sym3, _opts

__all__ = ["crease_rows"]

_COS_CANDIDATE = math.cos(math.radians(CANDIDATE_DEG))
_SIN_CORNER = math.sin(math.radians(CORNER_DEG))


@nb.njit(**_opts)
def _plane(Y, sel, want):
    """Least-squares plane of the members ``j`` with ``sel[j] == want`` (coordinates
    ``Y`` relative to the first member): (count, centroid, unit normal, RMS residual),
    as :meth:`mrpca.core.crease._Members.fit`."""
    m0 = m1 = m2 = m3 = 0.0
    sxx = syy = szz = sxy = sxz = syz = 0.0
    for j in range(Y.shape[0]):
        if sel[j] == want:
            x, y, z = Y[j, 0], Y[j, 1], Y[j, 2]
            m0 += 1.0
            m1 += x
            m2 += y
            m3 += z
            sxx += x * x
            syy += y * y
            szz += z * z
            sxy += x * y
            sxz += x * z
            syz += y * z
    sw = max(m0, 1e-300)
    a, b, c = m1 / sw, m2 / sw, m3 / sw
    c00, c11, c22 = sxx - sw * a * a, syy - sw * b * b, szz - sw * c * c
    c01, c02, c12 = sxy - sw * a * b, sxz - sw * a * c, syz - sw * b * c
    n0, n1, n2, _, _, _ = _frame_sym3(c00, c01, c02, c11, c12, c22, False)
    r2 = (n0 * (c00 * n0 + c01 * n1 + c02 * n2) + n1 * (c01 * n0 + c11 * n1 + c12 * n2)
          + n2 * (c02 * n0 + c12 * n1 + c22 * n2))
    return m0, a, b, c, n0, n1, n2, math.sqrt(max(r2, 0.0) / sw)


@nb.njit(**_opts)
def _set3(dst, src):
    """``dst[:] = src`` for 3-vectors, element by element: an array assignment would
    compile numba's shape-mismatch message machinery into the kernel (seconds of
    compile time, never used here)."""
    dst[0], dst[1], dst[2] = src[0], src[1], src[2]


@nb.njit(**_opts)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@nb.njit(**_opts)
def _line(ca, na, cb, nb_):
    """:func:`mrpca.core.crease._line` of one pair of planes: a point on the line (``ca``
    where the planes are near parallel), its direction (the raw cross product there) and
    whether there is one."""
    d0, d1, d2 = _cross(na[0], na[1], na[2], nb_[0], nb_[1], nb_[2])
    norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
    ok = norm > 1e-6
    l0 = ca.copy()
    if ok:
        d0, d1, d2 = d0 / norm, d1 / norm, d2 / norm
        # rows na, nb, d; the inverse's columns are the rows' pairwise cross products
        r0 = na[0] * ca[0] + na[1] * ca[1] + na[2] * ca[2]
        r1 = nb_[0] * cb[0] + nb_[1] * cb[1] + nb_[2] * cb[2]
        r2 = d0 * ca[0] + d1 * ca[1] + d2 * ca[2]
        x0, x1, x2 = _cross(nb_[0], nb_[1], nb_[2], d0, d1, d2)
        y0, y1, y2 = _cross(d0, d1, d2, na[0], na[1], na[2])
        z0, z1, z2 = _cross(na[0], na[1], na[2], nb_[0], nb_[1], nb_[2])
        det = na[0] * x0 + na[1] * x1 + na[2] * x2
        l0[0] = (r0 * x0 + r1 * y0 + r2 * z0) / det
        l0[1] = (r0 * x1 + r1 * y1 + r2 * z1) / det
        l0[2] = (r0 * x2 + r1 * y2 + r2 * z2) / det
    d = np.empty(3)
    d[0], d[1], d[2] = d0, d1, d2
    return l0, d, ok


@nb.njit(**_opts)
def _nearer_a(Y, o, ca, na, cb, nb_, lab):
    """Each member assigned to the plane it is nearer (``a`` on ties); returns the RMS of
    the distances to the nearer plane."""
    offa = (ca[0] - o[0]) * na[0] + (ca[1] - o[1]) * na[1] + (ca[2] - o[2]) * na[2]
    offb = (cb[0] - o[0]) * nb_[0] + (cb[1] - o[1]) * nb_[1] + (cb[2] - o[2]) * nb_[2]
    ss = 0.0
    for j in range(Y.shape[0]):
        da = abs(Y[j, 0] * na[0] + Y[j, 1] * na[1] + Y[j, 2] * na[2] - offa)
        db = abs(Y[j, 0] * nb_[0] + Y[j, 1] * nb_[1] + Y[j, 2] * nb_[2] - offb)
        lab[j] = da <= db
        m = min(da, db)
        ss += m * m
    return math.sqrt(ss / Y.shape[0])


@nb.njit(**_opts)
def _side(X, l0, n, d, lab, want, out):
    """The unit in-plane direction away from the line on the members' side."""
    u0, u1, u2 = _cross(n[0], n[1], n[2], d[0], d[1], d[2])
    s = 0.0
    for j in range(X.shape[0]):
        if lab[j] == want:
            s += (X[j, 0] - l0[0]) * u0 + (X[j, 1] - l0[1]) * u1 + (X[j, 2] - l0[2]) * u2
    sign = -1.0 if s < 0 else 1.0
    out[0], out[1], out[2] = u0 * sign, u1 * sign, u2 * sign


@nb.njit(**_opts)
def _row(X, N, cn, out):
    """The two-face model of one neighbourhood into ``out`` (8, 3): ca, na, ua, cb, nb,
    ub, l0, d; False where it is no candidate or fails a gate."""
    k = X.shape[0]
    cmin, jmin = np.inf, 0
    for j in range(k):
        cj = abs(N[j, 0] * cn[0] + N[j, 1] * cn[1] + N[j, 2] * cn[2])
        if cj != cj:
            return False  # an unknown normal: numpy's minimum is nan, no candidate
        if cj < cmin:
            cmin, jmin = cj, j
    if not cmin < _COS_CANDIDATE:
        return False
    na = cn.copy()
    nb_ = N[jmin].copy()
    lab = np.empty(k, np.bool_)
    Y = np.empty((k, 3))
    o = X[0].copy()
    mean = np.zeros(3)
    for j in range(k):
        lab[j] = (abs(N[j, 0] * na[0] + N[j, 1] * na[1] + N[j, 2] * na[2])
                  >= abs(N[j, 0] * nb_[0] + N[j, 1] * nb_[1] + N[j, 2] * nb_[2]))
        for a in range(3):
            Y[j, a] = X[j, a] - o[a]
            mean[a] += Y[j, a]
    ca = np.empty(3)
    for a in range(3):
        ca[a] = o[a] + mean[a] / k
    cb = ca.copy()
    for _ in range(LLOYD_ITERATIONS):
        for g in range(2):
            m0, a, b, c, n0, n1, n2, _r = _plane(Y, lab, g == 0)
            if m0 >= 3:
                cc, nn = (ca, na) if g == 0 else (cb, nb_)
                cc[0], cc[1], cc[2] = o[0] + a, o[1] + b, o[2] + c
                nn[0], nn[1], nn[2] = n0, n1, n2
        _nearer_a(Y, o, ca, na, cb, nb_, lab)
    off = np.empty(k)
    tmp = np.empty(k)
    w = np.empty(k, np.bool_)
    for _ in range(BAND_REFITS):
        l0, d, _ok = _line(ca, na, cb, nb_)
        for j in range(k):
            r0, r1, r2 = X[j, 0] - l0[0], X[j, 1] - l0[1], X[j, 2] - l0[2]
            al = r0 * d[0] + r1 * d[1] + r2 * d[2]
            e0, e1, e2 = r0 - al * d[0], r1 - al * d[1], r2 - al * d[2]
            off[j] = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        new = np.empty((2, 2, 3))
        for g in range(2):
            cc, nn = (ca, na) if g == 0 else (cb, nb_)
            count = 0
            for j in range(k):
                if lab[j] == (g == 0):
                    tmp[count] = off[j]
                    count += 1
            nw = 0
            if count > 0:
                # the members beyond the group's median distance from the line
                cut = np.sort(tmp[:count])[int(count * BAND_SHARE)]
                for j in range(k):
                    w[j] = lab[j] == (g == 0) and off[j] > cut
                    nw += w[j]
            _set3(new[g, 0], cc)
            _set3(new[g, 1], nn)
            if nw >= MIN_FACE:
                _m0, a, b, c, n0, n1, n2, _r = _plane(Y, w, True)
                new[g, 0, 0], new[g, 0, 1], new[g, 0, 2] = o[0] + a, o[1] + b, o[2] + c
                new[g, 1, 0], new[g, 1, 1], new[g, 1, 2] = n0, n1, n2
        ca, na, cb, nb_ = new[0, 0].copy(), new[0, 1].copy(), new[1, 0].copy(), new[1, 1].copy()
        _nearer_a(Y, o, ca, na, cb, nb_, lab)
    count = 0
    for j in range(k):
        count += lab[j]
    share = count / k
    w[:] = True
    r1 = _plane(Y, w, True)[7]
    r2 = _nearer_a(Y, o, ca, na, cb, nb_, np.empty(k, np.bool_))
    dot = abs(na[0] * nb_[0] + na[1] * nb_[1] + na[2] * nb_[2])
    sep = math.degrees(math.acos(min(max(dot, 0.0), 1.0)))
    l0, d, has_line = _line(ca, na, cb, nb_)
    third = math.cos(math.radians(sep / 3.0))
    corner = False
    between = 0
    for j in range(k):
        if abs(N[j, 0] * d[0] + N[j, 1] * d[1] + N[j, 2] * d[2]) > _SIN_CORNER:
            corner = True
        if (abs(N[j, 0] * na[0] + N[j, 1] * na[1] + N[j, 2] * na[2]) < third
                and abs(N[j, 0] * nb_[0] + N[j, 1] * nb_[1] + N[j, 2] * nb_[2]) < third):
            between += 1
    if not (has_line and sep > MIN_SEPARATION_DEG and share > MIN_SHARE
            and share < 1.0 - MIN_SHARE and min(count, k - count) >= MIN_FACE
            and between / k < MAX_BETWEEN_SHARE and r2 < MAX_RESIDUAL_RATIO * r1
            and not corner):
        return False
    _set3(out[0], ca)
    _set3(out[1], na)
    _set3(out[3], cb)
    _set3(out[4], nb_)
    _set3(out[6], l0)
    _set3(out[7], d)
    _side(X, l0, na, d, lab, True, out[2])
    _side(X, l0, nb_, d, lab, False, out[5])
    return True


@nb.njit(parallel=True, **_opts)
def crease_rows(X, N, cn):
    """Every neighbourhood's model: (accepted (M,) bool, models (M, 8, 3))."""
    M = X.shape[0]
    ok = np.zeros(M, np.bool_)
    out = np.zeros((M, 8, 3))
    for i in nb.prange(M):
        ok[i] = _row(X[i], N[i], cn[i], out[i])
    return ok, out
