"""Eq. (2): the normal-similarity weights of a neighbourhood's columns."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_weights", "normal_weights"]


def normal_weights(normals_i: np.ndarray, normals_l: np.ndarray, sigma_theta_deg: float):
    """Eq. (2): w = exp(-theta^2 / sigma^2), theta = arccos|n_i . n_l| (unoriented).

    Column 0 is the centre itself, whose angle is 0: its weight is exactly 1 (computing it
    would give arccos of a rounded 1, about 1.5e-8 rad, and a zero weight for tiny sigma).
    """
    dot = np.abs((normals_l * normals_i[:, None, :]).sum(-1))
    theta = np.arccos(np.minimum(dot, 1.0))
    sig = math.radians(sigma_theta_deg)
    w = np.exp(-(theta * theta) / (sig * sig))
    w[:, 0] = 1.0
    return w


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
