"""Algorithm 1 (the RPCA solver of problem P5), batched over many neighbourhoods.

For a neighbourhood Y (K columns in R^3) and per-column thresholds lambda_l = lambda * w_l
the solver minimises

    f(m, U, S, O) = 1/2 ||Y - m 1^T - U S - O||_F^2 + sum_l lambda_l ||o_l||_2,   U^T U = I_2

by block-coordinate descent. Two update rules are offered:

``procrustes`` (the paper, Algorithm 1)
    m = mean(Y - O);  Y_o = Y - m 1^T - O;  S = U^T Y_o;  U = polar(Y_o S^T) (the
    orthonormal Procrustes solution V_r V_l^T of svd(S Y_o^T));  O = S_g(Y - m 1^T - U S).
    The polar factor of the 3x2 matrix M = Y_o S^T is computed in closed form,
    U = M (M^T M)^(-1/2), with the 2x2 inverse square root written out; this is the same
    matrix as the SVD formula, without an SVD.

``exact``
    two exact block minimisations of the same objective. For fixed O the optimal m, U, S
    are the mean and the top-2 principal directions of Y - O (a 3x3 symmetric
    eigenproblem). For fixed m, U the optimal (S, O) jointly is S = U^T (Y - m 1^T - O)
    with each o_l along the normal n: o_l = n soft(d_l, lambda_l), d_l = n . (y_l - m),
    since an in-plane part of o_l costs lambda_l ||o_l|| and buys nothing. (Algorithm 1
    updates O with S held fixed, which gives o_l an in-plane part that then decays by a
    factor 1 - lambda_l/||r_l|| per iteration: the slow mode behind its 50 iterations.)
    The objective is then Huber's loss of the distances d_l, the estimate L the
    projection of every column on the fitted plane. Same objective, same stationary
    points, far fewer iterations (docs/algorithm.md has the measurements).

S_g is group soft-thresholding, x (||x|| - lambda)_+ / ||x||, per column. With it the
objective per column is Huber's loss of the residual norm with threshold lambda_l.

Stopping: after iteration j >= 2, stop when |f_{j-1} - f_j| <= tol * |f_{j-1}|, or after
``max_iter`` iterations. The first iteration is never tested (there is no f_0).

The engine here is plain batched numpy; :mod:`mrpca.core.rpca_numba` holds the compiled
kernel with the same updates, and :func:`solve_neighbourhoods` dispatches between them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .boundary import boundary_shift
from .errors import InvalidParameters
from .weights import curved_weights, normal_weights

__all__ = ["RPCAResult", "NeighbourhoodSolution", "solve_neighbourhoods", "solve_numpy",
           "numba_available", "use_numba"]

# M is treated as rank-deficient when sqrt(det(M^T M)) <= _RANK_EPS * trace(M^T M).
_RANK_EPS = 1e-12
# Eigenvalue gaps below this fraction of the spread count as repeated eigenvalues.
_DEGENERATE = 1e-9


@dataclass
class RPCAResult:
    """Per-neighbourhood output of Algorithm 1.

    Attributes
    ----------
    L : (B, K, 3) float64
        the rank-2 estimate U S + m 1^T of every column (same frame as the input).
    normal : (B, 3) float64
        unit normal u1 x u2 of the fitted plane (unoriented).
    outlier : (B, K) bool
        columns whose outlier component o_l is non-zero at the end.
    iters : (B,) int32
        RPCA iterations used.
    fit : (B,) float64
        relative thickness of the fit (smaller is flatter, see :func:`_fit_quality`).
    scale : (B,) float64
        the neighbourhood's robust residual scale :func:`local_residual_scale`.
    """

    L: np.ndarray
    normal: np.ndarray
    outlier: np.ndarray
    iters: np.ndarray
    fit: np.ndarray
    scale: np.ndarray


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def numba_version() -> str:
    """The installed numba's version, '' without numba: the compiled kernels' results are
    the same bit for bit only under the same numba (and LLVM it ships)."""
    if not numba_available():
        return ""
    import numba

    return str(numba.__version__)


def use_numba(engine: str) -> bool:
    """Whether ``engine`` ('auto', 'numba', 'numpy') runs the compiled kernels: 'auto'
    does where numba is installed; 'numba' where it is not is an InvalidParameters."""
    if engine == "numba" and not numba_available():
        raise InvalidParameters("engine='numba' needs the numba package, which is not "
                                "installed here (pip install numba); engine='auto' "
                                "runs the numpy engine without it")
    return engine == "numba" or (engine == "auto" and numba_available())


@dataclass
class NeighbourhoodSolution(RPCAResult):
    """:class:`RPCAResult` plus what the outer iteration needs from a batch.

    Attributes
    ----------
    w : (B, K) float64
        eq. (2) weights of the columns (1 in the first iteration; 1 for the centre).
    flagged : (B, K) bool
        columns counted by the outlier score (``mad_cutoff`` rule, or ``outlier``).
    shift : (B, 3) float64 or None
        the open-boundary step's move of each centre (:func:`.boundary.boundary_shift`);
        None when the step is off.
    """

    w: np.ndarray = None
    flagged: np.ndarray = None
    shift: np.ndarray | None = None


def solve_neighbourhoods(points, c, idx, prev_normals, lam, *, sigma_theta=15.0,
                         similarity="angle", solver="exact", init="pca", max_iter=50, tol=1e-6,
                         local_scale=False, mad_cutoff=None, boundary_sigma=0.0,
                         engine="auto") -> NeighbourhoodSolution:
    """Weigh (eq. 2) and solve (Algorithm 1) the neighbourhoods of a batch of centres.

    Parameters
    ----------
    points : (M, 3) float64
        current positions.
    c : (B,) intp
        centre of each neighbourhood; ``idx[:, 0] == c``.
    idx : (B, K) intp
        members of each neighbourhood (indices into ``points``).
    prev_normals : (M, 3) float64 or None
        the previous iteration's normals (None: all weights 1).
    similarity : {'angle', 'curved'}
        eq. (2) as written, or with the curvature taken out
        (:func:`mrpca.core.weights.curved_weights`).
    lam : float
        threshold multiplier: column l of neighbourhood i gets lam * w_il (times the
        neighbourhood's robust residual scale when ``local_scale``).
    mad_cutoff : float or None
        flag columns whose residual exceeds this many residual scales (the 'mad' outlier
        rule); None flags the columns with a non-zero outlier component (the paper's).
    boundary_sigma : float
        in-plane noise for the open-boundary step (:mod:`.boundary`), run after either
        engine: ``shift`` says how far each centre is past its neighbourhood's open
        boundary; 0 skips it (``shift`` None).
    engine : {'auto', 'numba', 'numpy'}

    Returns
    -------
    NeighbourhoodSolution
        estimates L relative to each centre, normals, weights, flags, iteration counts.
    """
    engine = "numba" if use_numba(engine) else "numpy"
    kw = dict(sigma_theta=sigma_theta, curved=similarity == "curved", solver=solver,
              init=init, max_iter=max_iter, tol=tol,
              local_scale=local_scale, mad_cutoff=mad_cutoff)
    if engine == "numba":
        from .rpca_numba import solve_numba

        res = solve_numba(points, c, idx, prev_normals, lam, **kw)
    else:
        res = _solve_neighbourhoods_numpy(points, c, idx, prev_normals, lam, **kw)
    if boundary_sigma > 0:
        if engine == "numba":
            from .boundary_numba import shift_numba

            res.shift = shift_numba(points, c, idx, res.L, res.normal, boundary_sigma,
                                    res.fit)
        else:
            res.shift = boundary_shift(points[idx] - points[c][:, None, :], res.L,
                                       res.normal, boundary_sigma, res.fit)
    return res


def _solve_neighbourhoods_numpy(points, c, idx, prev_normals, lam, *, sigma_theta, curved,
                                solver, init, max_iter, tol, local_scale, mad_cutoff):
    Y = points[idx] - points[c][:, None, :]
    if prev_normals is None:
        w = np.ones(idx.shape)
    elif curved:
        w = curved_weights(Y, prev_normals[c], prev_normals[idx], sigma_theta)
    else:
        w = normal_weights(prev_normals[c], prev_normals[idx], sigma_theta)
    res = solve_numpy(Y, lam * w, solver=solver, init=init, max_iter=max_iter, tol=tol,
                      local_scale=local_scale)
    if mad_cutoff is None:
        flagged = res.outlier
    else:
        r = Y - res.L
        flagged = np.sqrt((r * r).sum(-1)) > mad_cutoff * res.scale[:, None]
    return NeighbourhoodSolution(**vars(res), w=w, flagged=flagged)


#: consistency factor of the median absolute deviation for Gaussian residuals
MAD_GAUSS = 1.482602218505602


#: floor of the local residual scale, relative to the neighbourhood's RMS radius: below
#: it a residual is rounding, not noise, and must not decide what is an outlier
_SCALE_FLOOR = 1e-6


def local_residual_scale(Y: np.ndarray) -> np.ndarray:
    """Robust residual scale of each neighbourhood: 1.4826 x the median absolute distance
    of its columns to their least-squares (PCA) plane, at least 1e-6 x the neighbourhood's
    RMS radius. (B,) float64."""
    Yo = Y - Y.mean(axis=1, keepdims=True)
    C = _cov(Yo)
    _, nrm = _pca_frames(Yo)
    d = np.abs((Yo * nrm[:, None, :]).sum(-1))
    rms = np.sqrt((C[:, 0, 0] + C[:, 1, 1] + C[:, 2, 2]) / Y.shape[1])
    return np.maximum(MAD_GAUSS * np.median(d, axis=1), _SCALE_FLOOR * rms)


# --- small batched linear algebra ------------------------------------------------------

def _cov(Yo: np.ndarray) -> np.ndarray:
    """(B, 3, 3) scatter matrices sum_l y_l y_l^T, summed over columns in order."""
    C = np.empty(Yo.shape[:1] + (3, 3))
    for a in range(3):
        for b in range(a, 3):
            C[:, a, b] = C[:, b, a] = (Yo[..., a] * Yo[..., b]).sum(axis=1)
    return C


def _polar(M: np.ndarray, Yo: np.ndarray, U_old: np.ndarray) -> np.ndarray:
    """Orthonormal polar factor of each 3x2 matrix M (the Procrustes rotation V_r V_l^T).

    Rank-deficient M (possible only on exactly degenerate data, e.g. a noise-free plane
    seen from the canonical start) has a non-unique polar factor; it is completed with the
    direction of largest spread of Y_o orthogonal to the defined one, so the plane follows
    the data. M = 0 keeps the previous U.
    """
    m0, m1 = M[:, :, 0], M[:, :, 1]
    a = (m0 * m0).sum(-1)
    b = (m0 * m1).sum(-1)
    c = (m1 * m1).sum(-1)
    tr = a + c
    s = np.sqrt(np.maximum(a * c - b * b, 0.0))
    good = s > _RANK_EPS * tr
    U = U_old.copy()
    if good.any():
        sg, ag, bg, cg = s[good], a[good], b[good], c[good]
        t = np.sqrt(ag + cg + 2.0 * sg)
        f = 1.0 / (sg * t)
        # (M^T M)^(-1/2) = [[c+s, -b], [-b, a+s]] / (s t)
        i00, i01, i11 = (cg + sg) * f, -bg * f, (ag + sg) * f
        Mg = M[good]
        U[good, :, 0] = Mg[:, :, 0] * i00[:, None] + Mg[:, :, 1] * i01[:, None]
        U[good, :, 1] = Mg[:, :, 0] * i01[:, None] + Mg[:, :, 1] * i11[:, None]
    bad = ~good & (tr > 0)
    if bad.any():
        U[bad] = _polar_rank1(M[bad], Yo[bad], a[bad], b[bad], c[bad])
    return U


def _polar_rank1(M, Yo, a, b, c):
    # M = sigma r l^T: l spans the columns of M^T M, r = M l / |M l|.
    use_a = a >= c
    l0 = np.where(use_a, a, b)
    l1 = np.where(use_a, b, c)
    nl = np.sqrt(l0 * l0 + l1 * l1)
    l0, l1 = l0 / nl, l1 / nl
    r = M[:, :, 0] * l0[:, None] + M[:, :, 1] * l1[:, None]
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    rp = _spread_perp(Yo, r)
    U = np.empty(M.shape)
    # U = r l^T + r_perp l_perp^T with l_perp = (-l1, l0)
    U[:, :, 0] = r * l0[:, None] - rp * l1[:, None]
    U[:, :, 1] = r * l1[:, None] + rp * l0[:, None]
    return U


def _perp_basis(r):
    """Two unit vectors spanning the plane orthogonal to each unit vector r."""
    # cross with the axis least aligned with r
    ax = np.argmin(np.abs(r), axis=1)
    e = np.zeros_like(r)
    e[np.arange(len(r)), ax] = 1.0
    ea = np.cross(r, e)
    ea /= np.linalg.norm(ea, axis=1, keepdims=True)
    eb = np.cross(r, ea)
    return ea, eb


def _spread_perp(Yo, r):
    """Unit vector orthogonal to r along which the columns of Yo spread most."""
    ea, eb = _perp_basis(r)
    pa = (Yo * ea[:, None, :]).sum(-1)
    pb = (Yo * eb[:, None, :]).sum(-1)
    saa, sab, sbb = (pa * pa).sum(1), (pa * pb).sum(1), (pb * pb).sum(1)
    # top eigenvector of [[saa, sab], [sab, sbb]]
    half = 0.5 * (saa - sbb)
    lam1 = 0.5 * (saa + sbb) + np.sqrt(half * half + sab * sab)
    va = np.where(saa >= sbb, lam1 - sbb, sab)
    vb = np.where(saa >= sbb, sab, lam1 - saa)
    nv = np.sqrt(va * va + vb * vb)
    deg = nv == 0
    va = np.where(deg, 1.0, va / np.where(deg, 1.0, nv))
    vb = np.where(deg, 0.0, vb / np.where(deg, 1.0, nv))
    return ea * va[:, None] + eb * vb[:, None]


def _perp_axis(u: np.ndarray) -> np.ndarray:
    """normalize(u x e_a) with e_a the axis least aligned with u (first on ties)."""
    ax = np.argmin(np.abs(u), axis=1)
    e = np.zeros_like(u)
    e[np.arange(len(u)), ax] = 1.0
    v = np.cross(u, e)
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _pca_frames(Yo: np.ndarray):
    """Top-2 principal directions (B, 3, 2) and unit normal (B, 3) of centred columns.

    Repeated eigenvalues leave the frame undefined; both engines then follow one
    convention, so that their normals (which feed eq. (2) next iteration) agree:
    three equal (K identical points): U = [e1, e2], n = e3; two equal smallest (collinear
    columns): n = u1 x e_a normalised, e_a the axis least aligned with the line direction
    u1; two equal largest: u1 = n x e_a normalised.
    """
    return frames_of_scatter(_cov(Yo))


def frames_of_scatter(C: np.ndarray):
    """:func:`_pca_frames` of (B, 3, 3) scatter matrices (weighted ones too: the crease
    step's face planes, :mod:`mrpca.core.crease`)."""
    lam, vec = np.linalg.eigh(C)  # ascending eigenvalues
    u = vec[:, :, 2].copy()
    nrm = vec[:, :, 0].copy()
    spread = lam[:, 2] - lam[:, 0]
    line = lam[:, 1] - lam[:, 0] <= _DEGENERATE * spread
    if line.any():
        nrm[line] = _perp_axis(u[line])
    disc = ~line & (lam[:, 2] - lam[:, 1] <= _DEGENERATE * spread)
    if disc.any():
        u[disc] = _perp_axis(nrm[disc])
    q = np.trace(C, axis1=1, axis2=2) / 3.0
    d = np.diagonal(C, axis1=1, axis2=2) - q[:, None]
    p2 = (d * d).sum(1) + 2.0 * (C[:, 0, 1] ** 2 + C[:, 0, 2] ** 2 + C[:, 1, 2] ** 2)
    iso = ~(p2 > 0.0)
    if iso.any():
        u[iso] = (1.0, 0.0, 0.0)
        nrm[iso] = (0.0, 0.0, 1.0)
    U = np.stack([u, np.cross(nrm, u)], axis=2)
    return U, nrm


#: irls weights never fall below this (a column with threshold 0 weighs nothing, but the
#: weighted plane stays defined when every threshold is 0)
_OMEGA_FLOOR = 1e-12
#: an irls step needs this much total weight (effective columns) to define a plane; below
#: it (a neighbourhood whose thresholds are nearly all ~0, e.g. around an isolated outlier)
#: the reweighted plane would be set by one or two columns, and the step is the exact
#: solver's instead, which stays put: both steps descend on the same objective
_OMEGA_SUM_MIN = 3.0

#: a fit whose smaller in-plane spread is below this fraction of the larger is a needle
_NEEDLE = 1e-6
#: the least relative thickness a fit scores: a noise-free flat patch scores its rounding
#: (1e-16 or so), which differs between the engines and decides nothing about the
#: surface, yet the best fit, the swaps of normals and the fit tolerance compare it; at
#: the floor such fits tie and their ids decide, in either engine (a real cloud's planes,
#: noise or quantisation over their spread, score 1e-4 and more)
_FIT_FLOOR = 1e-8


def _fit_quality(Yd: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """Relative thickness of each fitted plane: the robust scale of the columns' distances
    to it (1.4826 x median) over the RMS spread of the columns along its weaker in-plane
    axis. Flat, well-spread neighbourhoods score low; one straddling a crease scores high;
    a needle or a point cluster (no second in-plane direction) scores inf, since its
    plane means nothing. Yd: (B, K, 3) columns minus the plane's mean; nrm: unit normals.
    """
    K = Yd.shape[1]
    d = np.abs((Yd * nrm[:, None, :]).sum(-1))
    thick = MAD_GAUSS * np.median(d, axis=1)
    ea, eb = _perp_basis(nrm)
    pa = (Yd * ea[:, None, :]).sum(-1)
    pb = (Yd * eb[:, None, :]).sum(-1)
    saa, sab, sbb = (pa * pa).sum(1), (pa * pb).sum(1), (pb * pb).sum(1)
    half = 0.5 * (saa - sbb)
    root = np.sqrt(half * half + sab * sab)
    lo = np.maximum(0.5 * (saa + sbb) - root, 0.0)
    hi = 0.5 * (saa + sbb) + root
    ok = lo > _NEEDLE * hi
    return np.where(ok, np.maximum(thick / np.sqrt(np.where(ok, lo, 1.0) / K), _FIT_FLOOR),
                    np.inf)


def _shrink(R: np.ndarray, lam: np.ndarray):
    """Group soft-thresholding of columns; returns O and the per-column objective."""
    nr = np.sqrt((R * R).sum(-1))
    excess = nr - lam
    out = excess > 0
    scale = np.where(out, excess / np.where(out, nr, 1.0), 0.0)
    O = R * scale[..., None]
    # 1/2 ||r - o||^2 + lam ||o|| = 1/2 min(|r|, lam)^2 + lam (|r| - lam)_+
    inlier = np.minimum(nr, lam)
    fcol = 0.5 * inlier * inlier + lam * np.maximum(excess, 0.0)
    return O, out, fcol.sum(axis=1)


def solve_numpy(Y, lam, *, solver="exact", init="pca", max_iter=50, tol=1e-6,
                local_scale=False) -> RPCAResult:
    """Batched numpy Algorithm 1 with an active set (see :func:`solve`)."""
    Y = np.ascontiguousarray(Y, dtype=np.float64)
    lam = np.ascontiguousarray(lam, dtype=np.float64)
    scale = local_residual_scale(Y)
    if local_scale:
        lam = lam * scale[:, None]
    B, K, _ = Y.shape
    L = np.empty_like(Y)
    normal = np.empty((B, 3))
    outlier = np.zeros((B, K), dtype=bool)
    iters = np.zeros(B, dtype=np.int32)
    fit = np.zeros(B)

    act = np.arange(B)  # active neighbourhoods (indices into the batch)
    Ya, la = Y, lam
    O = np.zeros_like(Y)
    f_prev = np.full(B, np.inf)
    if solver == "procrustes":
        if init == "canonical":
            U = np.zeros((B, 3, 2))
            U[:, 0, 0] = U[:, 1, 1] = 1.0
        else:
            Z = Y - Y.mean(axis=1, keepdims=True)
            U, _ = _pca_frames(Z)

    if solver == "irls":
        om = np.ones((B, K))
    for it in range(1, max_iter + 1):
        Z = Ya - O
        m = Z.mean(axis=1)
        Yo = Z - m[:, None, :]
        if solver == "irls":
            # the weighted least-squares plane of the majoriser at the last distances, or
            # where the weights are too thin for that, the exact block step
            sw = om.sum(axis=1)
            wm = (om[..., None] * Ya).sum(axis=1) / sw[:, None]
            _, wn = _pca_frames((Ya - wm[:, None, :]) * np.sqrt(om)[..., None])
            _, en = _pca_frames(Yo)
            thin = (sw < _OMEGA_SUM_MIN)[:, None]
            m = np.where(thin, m, wm)
            nrm = np.where(thin, en, wn)
            d = ((Ya - m[:, None, :]) * nrm[:, None, :]).sum(-1)
            US = None
        elif solver == "procrustes":
            S = np.empty(Yo.shape[:2] + (2,))
            for j in range(2):
                S[..., j] = (Yo[..., 0] * U[:, None, 0, j] + Yo[..., 1] * U[:, None, 1, j]
                             + Yo[..., 2] * U[:, None, 2, j])
            M = np.empty((len(act), 3, 2))
            for j in range(2):
                M[:, :, j] = (Yo * S[..., j:j + 1]).sum(axis=1)
            U = _polar(M, Yo, U)
            US = (S[..., 0:1] * U[:, None, :, 0] + S[..., 1:2] * U[:, None, :, 1])
            nrm = np.cross(U[:, :, 0], U[:, :, 1])
        else:
            _, nrm = _pca_frames(Yo)
            d = ((Ya - m[:, None, :]) * nrm[:, None, :]).sum(-1)
            US = None
        Lcur = Ya - d[..., None] * nrm[:, None, :] if US is None else US + m[:, None, :]
        R = Ya - Lcur
        O, out, f = _shrink(R, la)
        if solver == "irls":
            a = np.abs(d)
            om = np.where(a <= la, 1.0, np.maximum(la / np.where(a > 0, a, 1.0), _OMEGA_FLOOR))

        done = np.zeros(len(act), dtype=bool) if it == 1 else (
            np.abs(f_prev[act] - f) <= tol * np.abs(f_prev[act]))
        if it == max_iter:
            done[:] = True
        f_prev[act] = f
        if done.any():
            rows = act[done]
            L[rows] = Lcur[done]
            nn = nrm[done]
            normal[rows] = nn / np.linalg.norm(nn, axis=1, keepdims=True)
            outlier[rows] = out[done]
            iters[rows] = it
            fit[rows] = _fit_quality(Ya[done] - m[done][:, None, :], normal[rows])
            keep = ~done
            act = act[keep]
            if not len(act):
                break
            Ya, la, O = Ya[keep], la[keep], O[keep]
            if solver == "irls":
                om = om[keep]
            if solver == "procrustes":
                U = U[keep]
    return RPCAResult(L=L, normal=normal, outlier=outlier, iters=iters, fit=fit, scale=scale)
