"""An independent, deliberately plain reference implementation of MRPCA.

Written straight from the paper (Algorithm 1, the RPCA solver of problem (P5);
Algorithm 2, the MRPCA loop of problem (P6); the normal weights of eq. (2)), one
neighbourhood at a time, with ``np.linalg.svd`` for the Procrustes step and brute-force
distances for the neighbours. Nothing here is shared with ``mrpca.core``: the point is to
have a second, readable account of the algorithm that the fast engine must reproduce.

Matrices follow the paper's convention: a neighbourhood ``Y`` is 3 x K, one column per
point. The conventions the engine documents (so that the two agree to rounding):

* the cloud is first shifted by its bounding-box centre and shifted back at the end;
* the neighbourhood of p_i is p_i itself, then its K-1 nearest other points ordered by
  (squared distance, index), and its columns are taken relative to p_i;
* lambda = lambda0 * d_bb / sqrt(N), d_bb the input's axis-aligned bounding-box diagonal;
* a column is an outlier when its outlier vector o_l is non-zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["RpcaSolution", "ReferenceResult", "brute_force_knn", "rpca", "mrpca", "bbox_diagonal",
           "sign_free_gap"]


@dataclass
class RpcaSolution:
    """What Algorithm 1 returns for one neighbourhood (columns relative to its centre)."""

    U: np.ndarray         # (3, 2) orthonormal basis of the local plane
    S: np.ndarray         # (2, K) principal components
    m: np.ndarray         # (3,)  mean vector
    O: np.ndarray         # (3, K) outlier matrix
    L: np.ndarray         # (3, K) rank-2 approximation U S + m 1^T
    normal: np.ndarray    # (3,)  u1 x u2, unit length
    iterations: int       # RPCA iterations performed
    outlier: np.ndarray   # (K,) bool, columns with o_l != 0


@dataclass
class ReferenceResult:
    positions: np.ndarray        # (N, 3) denoised points
    normals: np.ndarray          # (N, 3) unit normals of the last iteration (unoriented)
    outlier_score: np.ndarray    # (N,) fraction of last-iteration neighbourhoods flagging j
    rpca_iters: list[np.ndarray]  # per outer iteration: (N,) RPCA iterations of each p_i
    lam: float                   # the lambda used


def bbox_diagonal(points: np.ndarray) -> float:
    """d_bb: the length of the axis-aligned bounding box's diagonal."""
    return float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))


def sign_free_gap(a: np.ndarray, b: np.ndarray) -> float:
    """Largest coordinate difference between two sets of unit normals, up to sign per row."""
    return float(np.minimum(np.abs(a - b).max(axis=1), np.abs(a + b).max(axis=1)).max())


def brute_force_knn(points: np.ndarray, k: int, ids: np.ndarray | None = None) -> np.ndarray:
    """K-neighbourhoods by brute force: the point itself, then by (squared distance, id).

    Parameters
    ----------
    points : (N, 3) float64
    k : int
        neighbourhood size, the point itself included.
    ids : (N,) int, optional
        tie-breaking ids (default: the row numbers).

    Returns
    -------
    (N, k) intp
        row numbers into ``points``; column 0 is the point itself.
    """
    n = len(points)
    ids = np.arange(n) if ids is None else np.asarray(ids)
    out = np.empty((n, k), dtype=np.intp)
    for i in range(n):  # one neighbourhood at a time, as the paper describes it
        diff = points - points[i]
        d2 = (diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]) + diff[:, 2] * diff[:, 2]
        d2[i] = -1.0  # the point itself first, even among exact duplicates
        out[i] = np.lexsort((ids, d2))[:k]
    return out


def group_threshold(X: np.ndarray, thr: np.ndarray) -> np.ndarray:
    """S_g(x) = x (||x|| - thr)_+ / ||x||, column by column (3 x K)."""
    norm = np.linalg.norm(X, axis=0)
    shrink = np.zeros_like(norm)
    keep = norm > thr
    shrink[keep] = (norm[keep] - thr[keep]) / norm[keep]
    return X * shrink


def rpca(Y: np.ndarray, thr: np.ndarray, max_iter: int, tol: float) -> RpcaSolution:
    """Algorithm 1 with the spatially varying threshold of (P5).

    Parameters
    ----------
    Y : (3, K) float64
        the neighbourhood, one column per point.
    thr : (K,) float64
        per-column outlier threshold lambda * w_l.
    max_iter : int
        t, the most iterations.
    tol : float
        stop once |f_prev - f| <= tol * |f_prev| (from the second iteration on).
    """
    K = Y.shape[1]
    U = np.eye(3)[:, :2]          # U = [e1, e2]
    O = np.zeros_like(Y)          # O = 0
    f_prev = None
    it = 0
    while it < max_iter:
        it += 1
        m = (Y - O) @ np.ones(K) / K                 # mean vector
        Yo = Y - m[:, None] - O                      # centred, outlier-compensated data
        S = U.T @ Yo                                 # principal components
        Vl, _, Vr_t = np.linalg.svd(S @ Yo.T, full_matrices=False)  # 2x3 = Vl D Vr^T
        U = Vr_t.T @ Vl.T                            # U = Vr Vl^T
        O = group_threshold(Y - m[:, None] - U @ S, thr)
        R = Y - m[:, None] - U @ S - O
        f = 0.5 * np.sum(R * R) + np.sum(thr * np.linalg.norm(O, axis=0))
        # the first iteration has nothing to compare with (f_prev = inf would stop at once)
        if f_prev is not None and abs(f_prev - f) <= tol * abs(f_prev):
            break
        f_prev = f
    L = U @ S + m[:, None]
    n = np.cross(U[:, 0], U[:, 1])
    n = n / np.linalg.norm(n)
    return RpcaSolution(U=U, S=S, m=m, O=O, L=L, normal=n, iterations=it,
                        outlier=np.linalg.norm(O, axis=0) > 0)


def normal_weights(n_i: np.ndarray, n_nbrs: np.ndarray, sigma_theta_deg: float) -> np.ndarray:
    """Eq. (2): w_il = exp(-theta_il^2 / sigma_theta^2), theta on unoriented normals."""
    theta = np.arccos(np.minimum(1.0, np.abs(n_nbrs @ n_i)))
    sigma = math.radians(sigma_theta_deg)
    return np.exp(-(theta * theta) / (sigma * sigma))


def mrpca(points: np.ndarray, *, k: int, iterations: int, rpca_iters: int, tol: float,
          lambda0: float, sigma_theta: float, tau: float) -> ReferenceResult:
    """Algorithm 2 (the faithful MRPCA loop) on an (N, 3) cloud.

    Parameters mirror the paper: K, r, t, tol, lambda0, sigma_theta (degrees), tau.
    """
    P_in = np.asarray(points, dtype=np.float64)
    centre = 0.5 * (P_in.min(axis=0) + P_in.max(axis=0))
    P = P_in - centre              # the original cloud, in the local frame
    N = len(P)
    lam = lambda0 * bbox_diagonal(P_in) / math.sqrt(N)

    current = P.copy()             # P_hat_0 = P
    normals = None
    all_iters: list[np.ndarray] = []
    for _k in range(iterations):
        nbrs = brute_force_knn(current, k)
        new_normals = np.empty((N, 3))
        num = np.zeros((N, 3))     # sum_i L_i Omega_i^2 R_i^T
        den = np.zeros(N)          # diagonal of sum_i R_i Omega_i^2 R_i^T
        flagged = np.zeros(N)
        member = np.zeros(N)
        iters = np.empty(N, dtype=np.int64)
        for i in range(N):
            R_i = nbrs[i]
            Y = (current[R_i] - current[i]).T
            w = np.ones(k) if normals is None else normal_weights(
                normals[i], normals[R_i], sigma_theta)
            w[0] = 1.0  # the point itself: theta = 0 exactly (not arccos of a rounded 1)
            sol = rpca(Y, lam * w, rpca_iters, tol)
            new_normals[i] = sol.normal
            iters[i] = sol.iterations
            L_abs = sol.L + current[i][:, None]
            for col, j in enumerate(R_i):
                num[j] += w[col] ** 2 * L_abs[:, col]
                den[j] += w[col] ** 2
                flagged[j] += sol.outlier[col]
                member[j] += 1
        # (P6) with the L_i fixed: a diagonal system, one weighted average per point
        current = (tau * P + num) / (tau + den)[:, None]
        normals = new_normals
        all_iters.append(iters)
    score = np.divide(flagged, member, out=np.zeros(N), where=member > 0)
    return ReferenceResult(positions=current + centre, normals=normals, outlier_score=score,
                           rpca_iters=all_iters, lam=lam)
