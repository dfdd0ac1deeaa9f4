"""The studies that docs/benchmarks/README.md quotes. benchmarks/recentre.py: with noise
along the normals the default's output sits inside a sphere, and re-centring it in the
input's noise band takes that bias out, gross outliers left out. benchmarks/oracles.py:
the bend it ranks points by is |H| r_K of the noise-free surface, and the thickness is
the distance to the other side of a part."""

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic

from benchmarks.oracles import bend, thickness
from benchmarks.recentre import recentre


def _radial(cloud, pos):
    rho = np.linalg.norm(cloud.clean[~cloud.is_outlier], axis=1).mean()
    return (np.linalg.norm(pos[~cloud.is_outlier], axis=1) - rho) / cloud.d_bb


def test_recentring_takes_out_the_default_s_inward_bias():
    cloud = synthetic.sphere(6000, noise=0.02, seed=3)             # noise along the normals
    res = denoise(cloud.points, Params())
    sigma = res.frame.noise.measured_sigma
    before = _radial(cloud, res.positions).mean()
    moved = recentre(cloud.points, res.positions, res.normals, res.outlier_score > 0.5, sigma)
    after = _radial(cloud, moved).mean()
    assert before < -0.5e-3                       # inside the sphere by sigma^2 / rho or so
    assert abs(after) < 0.25 * abs(before)


def test_gross_outliers_do_not_pull_the_surface():
    """Most of the outliers' residuals are far over 3 sigma: they give nothing, whether
    or not the run's score flags them (RMSE 0.95 of the default's here; with every
    residual counted 1.02)."""
    cloud = synthetic.sphere(6000, noise=0.01, outliers=0.05, seed=5)
    res = denoise(cloud.points, Params())
    sigma = res.frame.noise.measured_sigma
    moved = recentre(cloud.points, res.positions, res.normals, res.outlier_score > 0.5, sigma)
    keep = ~cloud.is_outlier
    rmse = lambda x: np.sqrt((cloud.surface.distance(x[keep]) ** 2).mean())  # noqa: E731
    assert rmse(moved) <= 0.99 * rmse(res.positions)


def test_the_oracle_reads_a_sphere_s_bend_as_r_k_over_its_radius():
    cloud = synthetic.sphere(6000, noise=0.0, seed=2)
    rho = np.linalg.norm(cloud.clean, axis=1).mean()
    q = bend(cloud.clean, cloud.normals, 40)
    r_k = np.median(np.sort(np.linalg.norm(cloud.clean[:200, None] - cloud.clean[None], axis=2),
                            axis=1)[:, 40])
    assert np.median(q) == pytest.approx(r_k / rho, rel=0.1)
    plane = synthetic.two_planes(6000, 180.0, noise=0.0, seed=2)
    assert np.median(bend(plane.clean, plane.normals, 40)) < 1e-6


def test_the_oracle_reads_a_slab_s_thickness_and_no_other_side_on_a_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1, (4000, 2))
    top = np.c_[xy[:2000], np.full(2000, 0.05)]
    bottom = np.c_[xy[2000:], np.zeros(2000)]
    n = np.r_[np.tile([0, 0, 1.0], (2000, 1)), np.tile([0, 0, -1.0], (2000, 1))]
    t = thickness(np.r_[top, bottom], n)
    assert np.median(t) == pytest.approx(0.05, rel=0.1)       # the gap, plus in-plane reach
    assert np.isinf(thickness(bottom, n[2000:])).all()
