"""The noise estimate behind K='auto' holds for huge clouds, not only for small ones.

The estimate runs on every s-th point (s = ``sample_stride(N)``), and its smallest scale
covers 16 x s points of the cloud: when s is so large that this patch sees the terrain's
relief, the relief is taken for noise and K is wildly too large (measured on this terrain
at 2e7 points with a 60K sample: sigma 1.8 instead of 0.05, K = 303 instead of 20).
"""

from __future__ import annotations

import sys

import laspy
import numpy as np
from conftest import REPO
from mrpca.core.noise import auto_k, estimate_noise, sample_stride

sys.path.insert(0, str(REPO))  # the benchmarks folder is not an installed package

from benchmarks.scale import NOISE, synthetic_aerial  # noqa: E402


def test_the_sample_of_a_2e7_point_cloud_is_dense_enough_to_measure_its_noise(tmp_path):
    # The terrain has a fixed density, so every s-th point of 2e6 of it is as dense as
    # every s-th point of 2e7: the sample the default takes of a 2e7-point cloud.
    path = tmp_path / "terrain.laz"
    synthetic_aerial(path, 2_000_000)
    las = laspy.read(path)
    pts = np.column_stack([las.x, las.y, las.z])
    pts -= pts.mean(axis=0)
    s = sample_stride(20_000_000)
    est = estimate_noise(pts[::s], len(pts))
    assert abs(est.sigma - NOISE) <= 0.25 * NOISE, f"sigma {est.sigma:.4f} vs {NOISE}"
    dense = estimate_noise(pts[:200_000], 200_000)
    assert auto_k(est, len(pts)) == auto_k(dense, 200_000)
