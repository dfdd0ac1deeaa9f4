"""Noise level and point spacing of a cloud, measured from a deterministic subsample.

The default parameters adapt to the cloud: the neighbourhood size K follows the ratio of
the noise sigma to the point spacing h (a noisy cloud needs wider neighbourhoods before a
plane fit averages the noise away; a clean one keeps them small so features stay sharp).

Both are measured on the points whose global id is a multiple of a stride s (at most
:data:`MAX_SAMPLE` points), so that the in-memory engine and a tiled run, which streams
the file once to collect those points, measure exactly the same thing:

* spacing: h = 1 / sqrt(rho), rho = K / (pi R_K^2) the surface density from the median
  K-th-neighbour radius at a scale wide enough to see the surface, not the noise slab;
  scaled by s back to the full cloud's density;
* noise: the median over sample centres of the RMS distance of a neighbourhood to its PCA
  plane, sqrt(lambda_3 / K), at the smallest scale where the neighbourhood is flat (its
  radius at least :data:`FLATNESS` times that thickness). Curvature and creases inflate
  the thickness of some neighbourhoods; the median ignores them.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["NoiseEstimate", "estimate_noise", "sample_stride", "auto_k", "MAX_SAMPLE"]

#: at most this many points are used for the estimate. The subsample must stay dense:
#: its smallest scale (16 sample points) covers 16 x stride points of the cloud, and once
#: that patch is wide enough to see the terrain's relief the "noise" is the relief. On the
#: synthetic aerial terrain of benchmarks/scale.py a stride of 334 (2e7 points, 60K
#: sampled) measured sigma = 1.8 (true 0.05) and chose K = 303; strides up to 34 measure
#: it within 10%. 1M points (24 MB) keeps the stride at 20 for 2e7 points.
MAX_SAMPLE = 1_000_000
#: at most this many of them serve as neighbourhood centres
MAX_CENTRES = 6_000
#: neighbourhood scales tried, smallest first
SCALES = (16, 32, 64, 128, 256, 512)
#: a neighbourhood is flat when its radius is at least this many times its thickness
FLATNESS = 4.0
#: K = K_REF * (sigma / h) ** K_EXPONENT, clipped to [K_MIN, K_MAX] (docs/algorithm.md)
K_REF, K_EXPONENT, K_MIN, K_MAX = 100.0, 0.85, 20, 400


@dataclass(frozen=True)
class NoiseEstimate:
    """What :func:`estimate_noise` measured."""

    sigma: float      # noise standard deviation across the surface (same units as points)
    spacing: float    # mean point spacing h of the full cloud
    scale_k: int      # subsample neighbourhood size at which the surface looked flat
    sample: int       # points in the subsample
    stride: int       # every stride-th point (by global id) was sampled
    feature_k: int = 0  # full-cloud K beyond which features dominate (0: none seen)

    @property
    def ratio(self) -> float:
        return self.sigma / self.spacing if self.spacing > 0 else 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def sample_stride(n: int) -> int:
    """The id stride s of the subsample for a cloud of n points."""
    return max(1, -(-n // MAX_SAMPLE))


def auto_k(est: NoiseEstimate, n: int) -> int:
    """The neighbourhood size for a measured noise-to-spacing ratio, no larger than the
    scale at which the cloud's features start to show (``feature_k``)."""
    k = K_REF * est.ratio ** K_EXPONENT
    if est.feature_k:
        k = min(k, est.feature_k)
    return int(min(max(round(k), K_MIN), K_MAX, n - 1))


def estimate_noise(sample: np.ndarray, n_total: int) -> NoiseEstimate:
    """Measure noise and spacing on the subsample (points with id % stride == 0, in id order).

    Parameters
    ----------
    sample : (S, 3) float64
        the subsample, in the cloud's local frame.
    n_total : int
        the number of points in the whole cloud.
    """
    sample = np.ascontiguousarray(sample, dtype=np.float64)
    s = len(sample)
    stride = sample_stride(n_total)
    scales = [k for k in SCALES if k < s] or [s - 1]
    step = max(1, -(-s // MAX_CENTRES))
    centres = sample[::step]
    tree = cKDTree(sample)
    _, idx = tree.query(centres, k=scales[-1] + 1, workers=-1)
    nbr = sample[idx]                      # (C, Kmax+1, 3), self first
    rows = []
    for k in scales:
        Y = nbr[:, : k + 1]
        Yo = Y - Y.mean(axis=1, keepdims=True)
        C = np.einsum("cki,ckj->cij", Yo, Yo) / (k + 1)
        t = np.sqrt(np.maximum(np.linalg.eigvalsh(C)[:, 0], 0.0))
        p50, p90 = np.percentile(t, [50, 90])
        radius = float(np.median(np.linalg.norm(Y[:, -1] - Y[:, 0], axis=1)))
        rows.append((k, float(p50), radius, float(p90 / p50) if p50 > 0 else math.inf))
    # noise: the first scale at which the neighbourhoods are flat
    k, thick, radius, _ = next((r for r in rows if r[2] >= FLATNESS * r[1]), rows[-1])
    # features: the spread of the thickness across neighbourhoods narrows with scale as
    # long as the surface is flat at that scale (less sampling noise), and widens again
    # once curvature and creases reach into the neighbourhoods; where it is narrowest,
    # larger neighbourhoods stop helping
    spread = [r[3] for r in rows]
    best = int(np.argmin(spread))
    feature_k = 0 if best == len(rows) - 1 else rows[best][0] * stride
    rho_sample = (k + 1) / (math.pi * radius * radius) if radius > 0 else math.inf
    spacing = 1.0 / math.sqrt(rho_sample * n_total / s) if radius > 0 else 0.0
    return NoiseEstimate(sigma=thick, spacing=spacing, scale_k=k, sample=s, stride=stride,
                         feature_k=int(feature_k))
