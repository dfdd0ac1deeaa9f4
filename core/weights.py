"""Eq. (2): the normal-similarity weights of a neighbourhood's columns."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["normal_weights"]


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
