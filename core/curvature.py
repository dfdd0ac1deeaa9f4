"""Mean curvature of each neighbourhood, from a quadric fitted in its plane's frame.

Used by the curvature-bias correction (docs/algorithm.md, step 11): a kNN ball around a
noisy point on a curved surface holds more of the points that noise moved toward the
surface's concave side than of those it moved away (the ball reaches further along the
surface on the concave side), so the plane through the neighbourhood's points sits
sigma^2 * H toward that side, H = (k1 + k2) / 2 the mean curvature, and projecting onto
it shrinks a sphere by sigma^2 / rho. Batched numpy over whole chunks of neighbourhoods.
"""

from __future__ import annotations

import numpy as np

from .rpca import _perp_basis

__all__ = ["WAVINESS", "curvature_shift", "curvature_vectors", "mean_curvature"]

#: sigma x |H| below this is read as the residual waviness of the smoothed surface, not as
#: curvature: the correction moves a point by sigma^2 x H along its normal, which for a
#: bump of wavelength l is a fraction (2 pi sigma / l)^2 of its height (more than 80% at
#: the neighbourhood's scale, 1% noise), so applied to every bump it would grow them
WAVINESS = 0.01


def mean_curvature(Y: np.ndarray, normal: np.ndarray, use: np.ndarray) -> np.ndarray:
    """Mean curvature of each neighbourhood along its normal.

    ``Y`` (B, K, 3) the columns (column 0 the centre), ``normal`` (B, 3) unit normals of
    the fitted planes, ``use`` (B, K) bool: the columns to fit (not flagged as outliers).
    Fits h = a + b u + c v + d u^2 + e v^2 + f u v by least squares, (u, v, h) the
    columns' coordinates from the centre in the plane's frame, and returns d + e: positive
    where the surface bends toward +normal. nan where the fit is degenerate (fewer than
    six columns used, no plane, a needle).
    """
    B, K, _ = Y.shape
    D = Y - Y[:, :1, :]
    ea, eb = _perp_basis(normal)
    uvh = D @ np.stack([ea, eb, normal], axis=2)      # (B, K, 3): batched BLAS
    u, v, h = uvh[..., 0], uvh[..., 1], uvh[..., 2]
    # coordinates in units of the neighbourhood's RMS in-plane radius, for conditioning
    wgt = use.astype(np.float64)
    cnt = wgt.sum(1)
    s = np.sqrt((wgt * (u * u + v * v)).sum(1) / np.maximum(cnt, 1.0))
    ok = (cnt >= 6) & (s > 0) & np.isfinite(s)
    s = np.where(ok, s, 1.0)
    u, v = u / s[:, None], v / s[:, None]
    A = np.stack([wgt, u * wgt, v * wgt, u * u * wgt, v * v * wgt, u * v * wgt], axis=1)
    M = A @ A.transpose(0, 2, 1)                      # (B, 6, 6): batched BLAS
    rhs = (A @ h[..., None])[..., 0]
    det = np.linalg.det(M)
    ok &= np.isfinite(det) & (np.abs(det) > 1e-12 * np.maximum(cnt, 1.0) ** 6)
    M[~ok] = np.eye(6)
    coef = np.linalg.solve(M, rhs[..., None])[..., 0]
    H = (coef[:, 3] + coef[:, 4]) / (s * s)
    return np.where(ok, H, np.nan)


def curvature_vectors(Y: np.ndarray, normal: np.ndarray, use: np.ndarray,
                      compiled: bool = False) -> np.ndarray:
    """H x normal of each neighbourhood (B, 3): independent of the normal's sign (an
    unoriented normal flips H with it); nan rows where :func:`mean_curvature` is.
    ``compiled``: the numba kernel (:mod:`.curvature_numba`) instead of numpy."""
    if compiled:
        from .curvature_numba import mean_curvature as kernel

        H = kernel(np.ascontiguousarray(Y), np.ascontiguousarray(normal),
                   np.ascontiguousarray(use))
    else:
        H = mean_curvature(Y, normal, use)
    return H[:, None] * normal


def curvature_shift(hn_sum: np.ndarray, count: np.ndarray, sigma: float) -> np.ndarray:
    """The move (T, 3) that takes back the kNN-ball bias: ``-sigma^2 x H n``.

    ``hn_sum`` (T, 3) and ``count`` (T,) are the sums and counts of the H n vectors of the
    neighbourhoods containing each point; their mean is soft-thresholded by
    ``WAVINESS / sigma`` (a smaller |H| moves nothing, a larger one moves by the excess).
    """
    hv = hn_sum / np.maximum(count, 1.0)[:, None]
    hm = np.sqrt((hv * hv).sum(1))
    h0 = WAVINESS / sigma
    fac = np.where(hm > h0, (hm - h0) / np.where(hm > 0, hm, 1.0), 0.0)
    return -(sigma * sigma) * fac[:, None] * hv
