"""Default settings denoise the paper's Figure 1 clouds: two planes at shallow angles."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, denoise, metrics, synthetic


@pytest.mark.parametrize("angle", [140.0, 150.0, 160.0])
def test_default_denoising_cuts_the_error_of_two_planes_fivefold(angle):
    """20K points, noise along the normals with sigma = 1% of d_bb (Figure 1)."""
    cloud = synthetic.two_planes(20000, angle, noise=0.01, seed=0)
    result = denoise(cloud.points, Params())
    before = metrics.rmse(cloud.surface.distance(cloud.points))
    after = metrics.rmse(cloud.surface.distance(result.positions))
    assert after <= before / 5, f"RMSE {before:.3g} -> {after:.3g} ({before / after:.2f}x)"
    # denoising must not buy its RMSE by collapsing or tearing the sampling
    sample, _ = cloud.surface.sample(20000, np.random.default_rng(1))
    assert metrics.chamfer(result.positions, sample) <= metrics.chamfer(cloud.points, sample)
