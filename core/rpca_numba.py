"""Compiled Algorithm 1: the same updates as :func:`mrpca.core.rpca.solve_numpy`, one
neighbourhood per loop iteration, neighbourhoods in parallel (``numba.prange``).

Each neighbourhood is computed by the same scalar code whatever batch it arrives in,
so results do not depend on how a cloud is cut into chunks or tiles. The 3x3 symmetric
eigenproblem of the exact solver is solved analytically (trigonometric eigenvalues,
eigenvectors from cross products of rows of A - lambda I).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from .rpca import (
    _DEGENERATE,
    _FIT_FLOOR,
    _NEEDLE,
    _OMEGA_FLOOR,
    _OMEGA_SUM_MIN,
    _RANK_EPS,
    _SCALE_FLOOR,
    MAD_GAUSS,
    NeighbourhoodSolution,
)
from .weights import SPAN_FLOOR, bandwidth

__all__ = ["solve_numba"]

_opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")

_PROCRUSTES, _EXACT, _IRLS = 0, 1, 2
_MODES = {"procrustes": _PROCRUSTES, "exact": _EXACT, "irls": _IRLS}


@nb.njit(**_opts)
def _null3(a0, a1, a2, e0, e1, e2, g0, g1, g2):
    """Unit null vector of a rank-2 symmetric 3x3 given by its rows (best cross product)."""
    x0 = a1 * e2 - a2 * e1
    x1 = a2 * e0 - a0 * e2
    x2 = a0 * e1 - a1 * e0
    nx = x0 * x0 + x1 * x1 + x2 * x2
    y0 = a1 * g2 - a2 * g1
    y1 = a2 * g0 - a0 * g2
    y2 = a0 * g1 - a1 * g0
    ny = y0 * y0 + y1 * y1 + y2 * y2
    z0 = e1 * g2 - e2 * g1
    z1 = e2 * g0 - e0 * g2
    z2 = e0 * g1 - e1 * g0
    nz = z0 * z0 + z1 * z1 + z2 * z2
    if nx >= ny and nx >= nz:
        v0, v1, v2, nv = x0, x1, x2, nx
    elif ny >= nz:
        v0, v1, v2, nv = y0, y1, y2, ny
    else:
        v0, v1, v2, nv = z0, z1, z2, nz
    s = 1.0 / math.sqrt(nv)
    return v0 * s, v1 * s, v2 * s


@nb.njit(**_opts)
def _perp_axis(u0, u1, u2):
    """normalize(u x e_a), e_a the axis least aligned with u (the shared convention)."""
    if abs(u0) <= abs(u1) and abs(u0) <= abs(u2):
        v0, v1, v2 = 0.0, u2, -u1
    elif abs(u1) <= abs(u2):
        v0, v1, v2 = -u2, 0.0, u0
    else:
        v0, v1, v2 = u1, -u0, 0.0
    s = 1.0 / math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    return v0 * s, v1 * s, v2 * s


@nb.njit(**_opts)
def _frame_sym3(c00, c01, c02, c11, c12, c22, need_u):
    """Normal n (smallest eigenvector) and principal direction u (largest) of a symmetric
    3x3 scatter matrix, with the conventions of :func:`mrpca.core.rpca._pca_frames` for
    repeated eigenvalues. u is only computed when ``need_u`` or when n depends on it."""
    p1 = c01 * c01 + c02 * c02 + c12 * c12
    q = (c00 + c11 + c22) / 3.0
    d0, d1, d2 = c00 - q, c11 - q, c22 - q
    p2 = d0 * d0 + d1 * d1 + d2 * d2 + 2.0 * p1
    if not p2 > 0.0:
        return 0.0, 0.0, 1.0, 1.0, 0.0, 0.0
    p = math.sqrt(p2 / 6.0)
    b00, b11, b22 = d0 / p, d1 / p, d2 / p
    b01, b02, b12 = c01 / p, c02 / p, c12 / p
    detb = (b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02)
            + b02 * (b01 * b12 - b11 * b02))
    r = min(1.0, max(-1.0, 0.5 * detb))
    phi = math.acos(r) / 3.0
    l1 = q + 2.0 * p * math.cos(phi)
    l3 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    l2 = 3.0 * q - l1 - l3
    spread = l1 - l3
    u0 = u1 = u2 = 0.0
    if l2 - l3 <= _DEGENERATE * spread:
        # collinear columns: the normal is any vector orthogonal to the line
        u0, u1, u2 = _null3(c00 - l1, c01, c02, c01, c11 - l1, c12, c02, c12, c22 - l1)
        n0, n1, n2 = _perp_axis(u0, u1, u2)
        return n0, n1, n2, u0, u1, u2
    n0, n1, n2 = _null3(c00 - l3, c01, c02, c01, c11 - l3, c12, c02, c12, c22 - l3)
    if need_u:
        if l1 - l2 <= _DEGENERATE * spread:
            u0, u1, u2 = _perp_axis(n0, n1, n2)
        else:
            u0, u1, u2 = _null3(c00 - l1, c01, c02, c01, c11 - l1, c12, c02, c12, c22 - l1)
            du = u0 * n0 + u1 * n1 + u2 * n2
            u0, u1, u2 = u0 - du * n0, u1 - du * n1, u2 - du * n2
            s = 1.0 / math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
            u0, u1, u2 = u0 * s, u1 * s, u2 * s
    return n0, n1, n2, u0, u1, u2


@nb.njit(**_opts)
def _perp_pair(r0, r1, r2):
    """The basis (e_a, e_b) of the plane orthogonal to unit r used by rpca._perp_basis."""
    if abs(r0) <= abs(r1) and abs(r0) <= abs(r2):
        t0, t1, t2 = 0.0, r2, -r1        # r x e0
    elif abs(r1) <= abs(r2):
        t0, t1, t2 = -r2, 0.0, r0        # r x e1
    else:
        t0, t1, t2 = r1, -r0, 0.0        # r x e2
    nt = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
    a0, a1, a2 = t0 / nt, t1 / nt, t2 / nt
    return a0, a1, a2, r1 * a2 - r2 * a1, r2 * a0 - r0 * a2, r0 * a1 - r1 * a0


@nb.njit(**_opts)
def _spread_perp(yo, K, r0, r1, r2):
    """Unit vector orthogonal to r along which the columns yo spread most."""
    ea0, ea1, ea2, eb0, eb1, eb2 = _perp_pair(r0, r1, r2)
    saa = 0.0
    sab = 0.0
    sbb = 0.0
    for l in range(K):
        pa = yo[l, 0] * ea0 + yo[l, 1] * ea1 + yo[l, 2] * ea2
        pb = yo[l, 0] * eb0 + yo[l, 1] * eb1 + yo[l, 2] * eb2
        saa += pa * pa
        sab += pa * pb
        sbb += pb * pb
    half = 0.5 * (saa - sbb)
    lam1 = 0.5 * (saa + sbb) + math.sqrt(half * half + sab * sab)
    if saa >= sbb:
        va, vb = lam1 - sbb, sab
    else:
        va, vb = sab, lam1 - saa
    nv = math.sqrt(va * va + vb * vb)
    if nv == 0.0:
        va, vb = 1.0, 0.0
    else:
        va, vb = va / nv, vb / nv
    return ea0 * va + eb0 * vb, ea1 * va + eb1 * vb, ea2 * va + eb2 * vb


@nb.njit(**_opts)
def _moments(A, K):
    """Mean (3) and scatter sum (z z^T, 6 entries) of the first K rows of A."""
    m0 = m1 = m2 = 0.0
    for l in range(K):
        m0 += A[l, 0]
        m1 += A[l, 1]
        m2 += A[l, 2]
    m0 /= K
    m1 /= K
    m2 /= K
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for l in range(K):
        z0, z1, z2 = A[l, 0] - m0, A[l, 1] - m1, A[l, 2] - m2
        c00 += z0 * z0
        c01 += z0 * z1
        c02 += z0 * z2
        c11 += z1 * z1
        c12 += z1 * z2
        c22 += z2 * z2
    return m0, m1, m2, c00, c01, c02, c11, c12, c22


@nb.njit(**_opts)
def _local_scale(Yb, K):
    """1.4826 x median distance of the columns to their PCA plane (see rpca.py)."""
    m0, m1, m2, c00, c01, c02, c11, c12, c22 = _moments(Yb, K)
    n0, n1, n2, _, _, _ = _frame_sym3(c00, c01, c02, c11, c12, c22, False)
    d = np.empty(K)
    for l in range(K):
        d[l] = abs((Yb[l, 0] - m0) * n0 + (Yb[l, 1] - m1) * n1 + (Yb[l, 2] - m2) * n2)
    rms = math.sqrt((c00 + c11 + c22) / K)
    return max(MAD_GAUSS * np.median(d), _SCALE_FLOOR * rms)


@nb.njit(**_opts)
def _fit_quality(Yb, K, m0, m1, m2, n0, n1, n2, scratch):
    """Relative thickness of the fitted plane (see rpca._fit_quality)."""
    a0, a1, a2, b0, b1, b2 = _perp_pair(n0, n1, n2)
    saa = 0.0
    sab = 0.0
    sbb = 0.0
    for l in range(K):
        z0, z1, z2 = Yb[l, 0] - m0, Yb[l, 1] - m1, Yb[l, 2] - m2
        scratch[l] = abs(z0 * n0 + z1 * n1 + z2 * n2)
        pa = z0 * a0 + z1 * a1 + z2 * a2
        pb = z0 * b0 + z1 * b1 + z2 * b2
        saa += pa * pa
        sab += pa * pb
        sbb += pb * pb
    thick = MAD_GAUSS * np.median(scratch)
    half = 0.5 * (saa - sbb)
    root = math.sqrt(half * half + sab * sab)
    lo = max(0.5 * (saa + sbb) - root, 0.0)
    hi = 0.5 * (saa + sbb) + root
    if not lo > _NEEDLE * hi:
        return np.inf
    return max(thick / math.sqrt(lo / K), _FIT_FLOOR)


@nb.njit(**_opts)
def _mean_difference(Y, O, K):
    """The mean of the columns of Y - O (the plane's centre m in Algorithm 1)."""
    m0 = m1 = m2 = 0.0
    for l in range(K):
        m0 += Y[l, 0] - O[l, 0]
        m1 += Y[l, 1] - O[l, 1]
        m2 += Y[l, 2] - O[l, 2]
    return m0 / K, m1 / K, m2 / K


@nb.njit(**_opts)
def _procrustes(Y, yo, O, S, U, lam, K, max_iter, tol, Lb, outb, normb, iters, b):
    """Algorithm 1 as the paper writes it, from the start in U (one neighbourhood).
    Returns the plane centre m of the last iteration (the one its L was built with)."""
    f_prev = 0.0
    m0 = m1 = m2 = 0.0
    for it in range(1, max_iter + 1):
        m0, m1, m2 = _mean_difference(Y, O, K)
        for l in range(K):
            yo[l, 0] = Y[l, 0] - O[l, 0] - m0
            yo[l, 1] = Y[l, 1] - O[l, 1] - m1
            yo[l, 2] = Y[l, 2] - O[l, 2] - m2
        M00 = M01 = M10 = M11 = M20 = M21 = 0.0
        for l in range(K):
            s0 = yo[l, 0] * U[0, 0] + yo[l, 1] * U[1, 0] + yo[l, 2] * U[2, 0]
            s1 = yo[l, 0] * U[0, 1] + yo[l, 1] * U[1, 1] + yo[l, 2] * U[2, 1]
            S[l, 0] = s0
            S[l, 1] = s1
            M00 += yo[l, 0] * s0
            M10 += yo[l, 1] * s0
            M20 += yo[l, 2] * s0
            M01 += yo[l, 0] * s1
            M11 += yo[l, 1] * s1
            M21 += yo[l, 2] * s1
        a = M00 * M00 + M10 * M10 + M20 * M20
        bb = M00 * M01 + M10 * M11 + M20 * M21
        c = M01 * M01 + M11 * M11 + M21 * M21
        tr = a + c
        s = math.sqrt(max(a * c - bb * bb, 0.0))
        if s > _RANK_EPS * tr:
            t = math.sqrt(a + c + 2.0 * s)
            f = 1.0 / (s * t)
            i00, i01, i11 = (c + s) * f, -bb * f, (a + s) * f
            U[0, 0] = M00 * i00 + M01 * i01
            U[1, 0] = M10 * i00 + M11 * i01
            U[2, 0] = M20 * i00 + M21 * i01
            U[0, 1] = M00 * i01 + M01 * i11
            U[1, 1] = M10 * i01 + M11 * i11
            U[2, 1] = M20 * i01 + M21 * i11
        elif tr > 0.0:
            if a >= c:
                l0, l1 = a, bb
            else:
                l0, l1 = bb, c
            nl = math.sqrt(l0 * l0 + l1 * l1)
            l0, l1 = l0 / nl, l1 / nl
            r0 = M00 * l0 + M01 * l1
            r1 = M10 * l0 + M11 * l1
            r2 = M20 * l0 + M21 * l1
            nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            r0, r1, r2 = r0 / nr, r1 / nr, r2 / nr
            p0, p1, p2 = _spread_perp(yo, K, r0, r1, r2)
            U[0, 0] = r0 * l0 - p0 * l1
            U[1, 0] = r1 * l0 - p1 * l1
            U[2, 0] = r2 * l0 - p2 * l1
            U[0, 1] = r0 * l1 + p0 * l0
            U[1, 1] = r1 * l1 + p1 * l0
            U[2, 1] = r2 * l1 + p2 * l0
        n0 = U[1, 0] * U[2, 1] - U[2, 0] * U[1, 1]
        n1 = U[2, 0] * U[0, 1] - U[0, 0] * U[2, 1]
        n2 = U[0, 0] * U[1, 1] - U[1, 0] * U[0, 1]
        fsum = 0.0
        for l in range(K):
            # L = U S + m with the new U and this iteration's S (Algorithm 1's order)
            q0 = S[l, 0] * U[0, 0] + S[l, 1] * U[0, 1] + m0
            q1 = S[l, 0] * U[1, 0] + S[l, 1] * U[1, 1] + m1
            q2 = S[l, 0] * U[2, 0] + S[l, 1] * U[2, 1] + m2
            Lb[l, 0] = q0
            Lb[l, 1] = q1
            Lb[l, 2] = q2
            r0 = Y[l, 0] - q0
            r1 = Y[l, 1] - q1
            r2 = Y[l, 2] - q2
            nr = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
            lm = lam[l]
            excess = nr - lm
            if excess > 0.0:
                sc = excess / nr
                O[l, 0] = r0 * sc
                O[l, 1] = r1 * sc
                O[l, 2] = r2 * sc
                outb[l] = True
                fsum += 0.5 * lm * lm + lm * excess
            else:
                O[l, 0] = 0.0
                O[l, 1] = 0.0
                O[l, 2] = 0.0
                outb[l] = False
                fsum += 0.5 * nr * nr
        iters[b] = it
        nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
        normb[0] = n0 / nn
        normb[1] = n1 / nn
        normb[2] = n2 / nn
        if it > 1 and abs(f_prev - fsum) <= tol * abs(f_prev):
            break
        f_prev = fsum
    return m0, m1, m2


@nb.njit(**_opts)
def _curved_weights(Y, prev_normals, row, K, inv_sig2, w):
    """:func:`mrpca.core.weights.curved_weights` for one neighbourhood: ``w`` holds eq.
    (2)'s weights on entry (the least-squares weights of the normal field) and the
    weights against the predicted normals on exit; the same expressions as numpy's."""
    ci = row[0]
    c0, c1, c2 = prev_normals[ci, 0], prev_normals[ci, 1], prev_normals[ci, 2]
    a0, a1, a2, b0, b1, b2 = _perp_pair(c0, c1, c2)
    ss = 0.0
    for l in range(K):
        u = Y[l, 0] * a0 + Y[l, 1] * a1 + Y[l, 2] * a2
        v = Y[l, 0] * b0 + Y[l, 1] * b1 + Y[l, 2] * b2
        ss += u * u + v * v
    s = math.sqrt(ss / K)
    if not s > 0.0:
        s = 1.0
    a11 = a12 = a22 = r1 = r2 = r3 = 0.0
    for l in range(K):
        j = row[l]
        u = (Y[l, 0] * a0 + Y[l, 1] * a1 + Y[l, 2] * a2) / s
        v = (Y[l, 0] * b0 + Y[l, 1] * b1 + Y[l, 2] * b2) / s
        n0, n1, n2 = prev_normals[j, 0], prev_normals[j, 1], prev_normals[j, 2]
        if n0 * c0 + n1 * c1 + n2 * c2 < 0.0:
            n0, n1, n2 = -n0, -n1, -n2
        ga = n0 * a0 + n1 * a1 + n2 * a2
        gb = n0 * b0 + n1 * b1 + n2 * b2
        wl = w[l]
        a11 += wl * u * u
        a12 += wl * u * v
        a22 += wl * v * v
        r1 += wl * ga * u
        r2 += wl * (ga * v + gb * u)
        r3 += wl * gb * v
    t = a11 + a22
    d2 = a11 * a22 - a12 * a12
    p = q = r = 0.0
    if t > 0.0 and d2 > SPAN_FLOOR * t * t:
        det = t * d2
        p = (r1 * (t * a22 - a12 * a12) - a12 * (r2 * a22 - a12 * r3)) / det
        q = (a11 * (r2 * a22 - a12 * r3) - r1 * a12 * a22) / det
        r = (a11 * (t * r3 - a12 * r2) - a12 * (a12 * r3) + a12 * a12 * r1) / det
    for l in range(1, K):
        j = row[l]
        u = (Y[l, 0] * a0 + Y[l, 1] * a1 + Y[l, 2] * a2) / s
        v = (Y[l, 0] * b0 + Y[l, 1] * b1 + Y[l, 2] * b2) / s
        pa = p * u + q * v
        pb = q * u + r * v
        m0 = c0 + pa * a0 + pb * b0
        m1 = c1 + pa * a1 + pb * b1
        m2 = c2 + pa * a2 + pb * b2
        nm = math.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
        dot = abs(prev_normals[j, 0] * m0 + prev_normals[j, 1] * m1
                  + prev_normals[j, 2] * m2) / nm
        theta = math.acos(min(dot, 1.0))
        w[l] = math.exp(-(theta * theta) * inv_sig2)


@nb.njit(parallel=True, **_opts)
def _kernel(points, centres, idx, prev_normals, have_normals, curved, inv_sig2, lam0, mode,
            canonical, max_iter, tol, local_scale, mad_cutoff, L, normal, outlier, iters, fit,
            scale, w_out, flagged):
    B, K = idx.shape
    exact = mode != _PROCRUSTES  # exact and irls share the projection and shrink steps
    for b in nb.prange(B):
        O = np.zeros((K, 3))
        om = np.ones(K)  # irls weights
        oc = np.zeros(K)  # outlier components along the normal (exact, irls)
        dd = np.empty(K)  # distances to the plane (residual norms for procrustes)
        yo = np.empty((K, 3))
        S = np.empty((K, 2))
        U = np.empty((3, 2))
        Y = np.empty((K, 3))
        lam = np.empty(K)
        ci = centres[b]
        # gather the columns relative to the centre, and the eq. (2) weights
        for l in range(K):
            j = idx[b, l]
            Y[l, 0] = points[j, 0] - points[ci, 0]
            Y[l, 1] = points[j, 1] - points[ci, 1]
            Y[l, 2] = points[j, 2] - points[ci, 2]
            if have_normals and l > 0:
                dot = abs(prev_normals[j, 0] * prev_normals[ci, 0]
                          + prev_normals[j, 1] * prev_normals[ci, 1]
                          + prev_normals[j, 2] * prev_normals[ci, 2])
                theta = math.acos(min(dot, 1.0))
                w_out[b, l] = math.exp(-(theta * theta) * inv_sig2)
            else:
                w_out[b, l] = 1.0
        if have_normals and curved:
            _curved_weights(Y, prev_normals, idx[b], K, inv_sig2, w_out[b])
        scale[b] = _local_scale(Y, K)
        for l in range(K):
            lam[l] = lam0 * w_out[b, l]
            if local_scale:
                lam[l] *= scale[b]
        if not exact:
            if canonical:
                U[:, :] = 0.0
                U[0, 0] = 1.0
                U[1, 1] = 1.0
            else:
                m0, m1, m2, c00, c01, c02, c11, c12, c22 = _moments(Y, K)
                n0, n1, n2, u0, u1, u2 = _frame_sym3(c00, c01, c02, c11, c12, c22, True)
                U[0, 0], U[1, 0], U[2, 0] = u0, u1, u2
                U[0, 1] = n1 * u2 - n2 * u1
                U[1, 1] = n2 * u0 - n0 * u2
                U[2, 1] = n0 * u1 - n1 * u0
        f_prev = 0.0
        if exact:
            # exact and irls: planes (m, n); the outlier components are o_l along the
            # normal of the step that made them, kept as scalars (see rpca.py)
            on0 = on1 = on2 = 0.0
            m0 = m1 = m2 = 0.0
            n0 = n1 = n2 = 0.0
            for it in range(1, max_iter + 1):
                sw = 0.0
                if mode == _IRLS:
                    for l in range(K):
                        sw += om[l]
                if mode == _IRLS and sw >= _OMEGA_SUM_MIN:
                    # weighted least-squares plane of the majoriser at the last distances
                    # (too thin weights take the exact step, see rpca._OMEGA_SUM_MIN)
                    m0 = m1 = m2 = 0.0
                    for l in range(K):
                        m0 += om[l] * Y[l, 0]
                        m1 += om[l] * Y[l, 1]
                        m2 += om[l] * Y[l, 2]
                    m0 /= sw
                    m1 /= sw
                    m2 /= sw
                    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
                    for l in range(K):
                        wl = om[l]
                        z0, z1, z2 = Y[l, 0] - m0, Y[l, 1] - m1, Y[l, 2] - m2
                        c00 += wl * z0 * z0
                        c01 += wl * z0 * z1
                        c02 += wl * z0 * z2
                        c11 += wl * z1 * z1
                        c12 += wl * z1 * z2
                        c22 += wl * z2 * z2
                else:
                    # exact block step: the plane of Y - O
                    for l in range(K):
                        yo[l, 0] = Y[l, 0] - oc[l] * on0
                        yo[l, 1] = Y[l, 1] - oc[l] * on1
                        yo[l, 2] = Y[l, 2] - oc[l] * on2
                    m0, m1, m2, c00, c01, c02, c11, c12, c22 = _moments(yo, K)
                n0, n1, n2, _, _, _ = _frame_sym3(c00, c01, c02, c11, c12, c22, False)
                fsum = 0.0
                for l in range(K):
                    d = (Y[l, 0] - m0) * n0 + (Y[l, 1] - m1) * n1 + (Y[l, 2] - m2) * n2
                    dd[l] = d
                    a = abs(d)
                    lm = lam[l]
                    if mode == _IRLS:
                        # next weight: Huber's psi(d)/d, floored so the plane stays defined
                        om[l] = 1.0 if a <= lm else max(lm / a, _OMEGA_FLOOR)
                    if a > lm:
                        oc[l] = d - lm if d > 0.0 else d + lm
                        fsum += 0.5 * lm * lm + lm * (a - lm)
                    else:
                        oc[l] = 0.0
                        fsum += 0.5 * d * d
                on0, on1, on2 = n0, n1, n2
                iters[b] = it
                if it > 1 and abs(f_prev - fsum) <= tol * abs(f_prev):
                    break
                f_prev = fsum
            nn = math.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
            n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
            normal[b, 0], normal[b, 1], normal[b, 2] = n0, n1, n2
            for l in range(K):
                d = dd[l]
                L[b, l, 0] = Y[l, 0] - d * n0
                L[b, l, 1] = Y[l, 1] - d * n1
                L[b, l, 2] = Y[l, 2] - d * n2
                outlier[b, l] = abs(d) > lam[l]
        else:
            # the fit is measured about the centre L was built with, as numpy's engine
            # does (O has moved on since: its last update follows L)
            m0, m1, m2 = _procrustes(Y, yo, O, S, U, lam, K, max_iter, tol, L[b],
                                     outlier[b], normal[b], iters, b)
            for l in range(K):
                r0 = Y[l, 0] - L[b, l, 0]
                r1 = Y[l, 1] - L[b, l, 1]
                r2 = Y[l, 2] - L[b, l, 2]
                dd[l] = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if mad_cutoff > 0.0:
            cut = mad_cutoff * scale[b]
            for l in range(K):
                flagged[b, l] = abs(dd[l]) > cut
        else:
            for l in range(K):
                flagged[b, l] = outlier[b, l]
        fit[b] = _fit_quality(Y, K, m0, m1, m2, normal[b, 0], normal[b, 1], normal[b, 2],
                              S[:, 0])


def solve_numba(points, c, idx, prev_normals, lam, *, sigma_theta, curved, solver, init,
                max_iter, tol, local_scale, mad_cutoff):
    """Compiled neighbourhood solve (see :func:`mrpca.core.rpca.solve_neighbourhoods`)."""
    B, K = idx.shape
    L = np.empty((B, K, 3))
    normal = np.empty((B, 3))
    outlier = np.zeros((B, K), dtype=np.bool_)
    flagged = np.zeros((B, K), dtype=np.bool_)
    w = np.empty((B, K))
    iters = np.zeros(B, dtype=np.int32)
    fit = np.zeros(B)
    scale = np.zeros(B)
    have = prev_normals is not None
    nrm = np.ascontiguousarray(prev_normals, dtype=np.float64) if have else np.zeros((1, 3))
    sig = bandwidth(sigma_theta)
    if B:
        _kernel(np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(c),
                np.ascontiguousarray(idx), nrm, have, bool(curved), 1.0 / (sig * sig),
                float(lam),
                _MODES[solver], init == "canonical", int(max_iter), float(tol),
                bool(local_scale), float(mad_cutoff or 0.0), L, normal, outlier, iters, fit,
                scale, w, flagged)
    return NeighbourhoodSolution(L=L, normal=normal, outlier=outlier, iters=iters, fit=fit,
                                 scale=scale, w=w, flagged=flagged)
