"""Eq. (2): the normal-similarity weights of a neighbourhood's columns."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["curved_weights", "fit_weights", "normal_weights", "shape_operator"]


def normal_weights(normals_i: np.ndarray, normals_l: np.ndarray, sigma_theta_deg: float):
    """Eq. (2): w = exp(-theta^2 / sigma^2), theta = arccos|n_i . n_l| (unoriented).

    Column 0 is the centre itself, whose angle is 0: its weight is exactly 1 (computing it
    would give arccos of a rounded 1, about 1.5e-8 rad, and a zero weight for tiny sigma).
    """
    return _angle_weights(np.abs((normals_l * normals_i[:, None, :]).sum(-1)),
                          sigma_theta_deg)


def bandwidth(sigma_theta_deg: float) -> float:
    """sigma_theta in radians, at least :data:`SIGMA_FLOOR` (below it sigma^2 underflows
    to 0, and eq. (2) would divide by it; at the floor every angle a rounded dot
    product leaves, 1e-8 rad and up, already weighs 0)."""
    return max(math.radians(sigma_theta_deg), SIGMA_FLOOR)


#: the least bandwidth, radians (sigma_theta of 1e-300 degrees is this)
SIGMA_FLOOR = 1e-150


def _angle_weights(dot: np.ndarray, sigma_theta_deg: float) -> np.ndarray:
    """exp(-theta^2 / sigma^2) of theta = arccos(dot) (B, K), column 0 exactly 1."""
    theta = np.arccos(np.minimum(dot, 1.0))
    sig = bandwidth(sigma_theta_deg)
    w = np.exp(-(theta * theta) / (sig * sig))
    w[:, 0] = 1.0
    return w


def shape_operator(Y: np.ndarray, normals_i: np.ndarray, normals_l: np.ndarray,
                   w: np.ndarray):
    """The linear normal field around each centre, fitted to its columns' normals.

    In the frame (ea, eb) of the centre's tangent plane, a column at (u, v) from the
    centre (``Y`` (B, K, 3), column 0 the centre) whose normal, turned to the centre's
    side, has tangential part (ga, gb) is modelled as ga = p u + q v, gb = q u + r v: the
    centre's normal turned by a symmetric operator (the shape operator of a smooth
    surface: on a sphere of radius rho, p = r = 1 / rho, q = 0). Weighted least squares
    with weights ``w`` (B, K). Returns the predicted unit normal of every column (B, K, 3),
    the centre's own normal where the columns do not span the plane (a needle, all weight
    on the centre).
    """
    from .rpca import _perp_basis

    nl = normals_l * np.where((normals_l * normals_i[:, None, :]).sum(-1) < 0, -1.0,
                              1.0)[..., None]
    ea, eb = _perp_basis(normals_i)
    u = (Y * ea[:, None, :]).sum(-1)
    v = (Y * eb[:, None, :]).sum(-1)
    s = np.sqrt((u * u + v * v).mean(1))
    s = np.where(s > 0, s, 1.0)[:, None]
    u, v = u / s, v / s
    ga = (nl * ea[:, None, :]).sum(-1)
    gb = (nl * eb[:, None, :]).sum(-1)
    a11, a12, a22 = (w * u * u).sum(1), (w * u * v).sum(1), (w * v * v).sum(1)
    r1, r2, r3 = (w * ga * u).sum(1), (w * (ga * v + gb * u)).sum(1), (w * gb * v).sum(1)
    p, q, r = _solve_operator(a11, a12, a22, r1, r2, r3)
    pa = p[:, None] * u + q[:, None] * v
    pb = q[:, None] * u + r[:, None] * v
    m = normals_i[:, None, :] + pa[..., None] * ea[:, None, :] + pb[..., None] * eb[:, None, :]
    return m / np.sqrt((m * m).sum(-1))[..., None]


def _solve_operator(a11, a12, a22, r1, r2, r3):
    """(p, q, r) of :func:`shape_operator` by Cramer's rule (the compiled kernel uses the
    same expressions); zero where the weighted columns do not span the plane."""
    t = a11 + a22
    d2 = a11 * a22 - a12 * a12
    ok = (t > 0) & (d2 > SPAN_FLOOR * t * t)
    det = np.where(ok, t * d2, 1.0)
    # the system [[a11, a12, 0], [a12, t, a12], [0, a12, a22]] (p, q, r) = (r1, r2, r3)
    p = (r1 * (t * a22 - a12 * a12) - a12 * (r2 * a22 - a12 * r3)) / det
    q = (a11 * (r2 * a22 - a12 * r3) - r1 * a12 * a22) / det
    r = (a11 * (t * r3 - a12 * r2) - a12 * (a12 * r3) + a12 * a12 * r1) / det
    return np.where(ok, p, 0.0), np.where(ok, q, 0.0), np.where(ok, r, 0.0)


#: the weighted columns span the tangent plane when the determinant of their (u, v)
#: second moments is above this fraction of its trace squared (a needle is below)
SPAN_FLOOR = 1e-12


def curved_weights(Y: np.ndarray, normals_i: np.ndarray, normals_l: np.ndarray,
                   sigma_theta_deg: float) -> np.ndarray:
    """Eq. (2) with the curvature taken out (``similarity='curved'``, a departure).

    On a curved surface the angle between two normals grows with the distance between
    the points, so eq. (2) down-weights a neighbourhood's far columns for the curvature
    alone, the nearby centres' estimates (biased inward on a sphere) outweigh the far
    ones and the output gathers into facets. Here the angle is measured between each
    column's normal and the normal the centre's linear normal field predicts there
    (:func:`shape_operator`, fitted with eq. (2)'s own weights, so the columns across a
    crease, already down-weighted, do not bend it): a smooth surface's columns keep their
    weight, a crease's other face still loses it. Column 0 keeps exactly 1.
    """
    w0 = normal_weights(normals_i, normals_l, sigma_theta_deg)
    m = shape_operator(Y, normals_i, normals_l, w0)
    return _angle_weights(np.abs((normals_l * m).sum(-1)), sigma_theta_deg)


def fit_weights(fit: np.ndarray, ref: np.ndarray, ratio: float) -> np.ndarray:
    """Down-weighting of planes that fit far worse than a point's best (a departure).

    ``fit`` (B,) is each neighbourhood's relative thickness (:func:`mrpca.core.rpca`'s
    fit quality, inf where there is no plane), ``ref`` (B, K) each column point's best
    (thinnest) fit among the neighbourhoods that contained it in the previous outer
    iteration. A column whose neighbourhood is at most ``ratio`` times thicker than its
    point's reference keeps weight 1; a thicker one gets ``(ratio * ref / fit)**2``, the
    ratio of the two planes' residual variances, so a plane straddling a crease stops
    outvoting the planes of the crease's two sides. A plane-less neighbourhood (fit inf)
    gets 0 where the point had a finite reference and 1 where it had none. The centre's
    own column keeps at least ``CENTRE_FLOOR`` so that every point has an estimate.
    """
    lim = ratio * ref
    fit = np.broadcast_to(fit[:, None], ref.shape)
    keep = fit <= lim                      # also inf <= inf: no reference, no change
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(keep, 1.0, np.square(lim / fit))
    g[:, 0] = np.maximum(g[:, 0], CENTRE_FLOOR)
    return g


#: the smallest weight :func:`fit_weights` leaves on a neighbourhood's own centre
CENTRE_FLOOR = 1e-3
