"""Gross outliers: they do not spoil the denoising of the surface, and the outlier score
finds them (the RPCA outlier component O, read as how often a point was thresholded)."""

from __future__ import annotations

from functools import cache

import numpy as np
from mrpca.core import Params, denoise, metrics, synthetic


@cache
def _run():
    """Two planes at 150 degrees, 20K points, 1% noise, plus 5% uniform gross outliers."""
    cloud = synthetic.two_planes(20000, 150.0, noise=0.01, outliers=0.05, seed=0)
    return cloud, denoise(cloud.points, Params())


def test_inliers_are_denoised_fourfold_despite_gross_outliers():
    cloud, result = _run()
    inl = ~cloud.is_outlier
    before = metrics.rmse(cloud.surface.distance(cloud.points[inl]))
    after = metrics.rmse(cloud.surface.distance(result.positions[inl]))
    assert after <= before / 4, f"inlier RMSE {before:.3g} -> {after:.3g} ({before / after:.2f}x)"


def _share_in_top_five_percent(members: np.ndarray, score: np.ndarray) -> float:
    """Fraction of the points ``members`` among the 5% highest scores; ties go by point
    order, which the generator shuffled, so they favour neither inliers nor outliers."""
    top = np.argsort(-score, kind="stable")[:int(round(0.05 * len(score)))]
    return float(members[top].sum() / members.sum())


def test_gross_outliers_rank_in_the_top_five_percent_of_the_outlier_score():
    """The generator draws outliers uniformly in the (thin) bounding box of the roof, so
    about 40% of them land within 3 sigma of a plane, where nothing can tell them from
    noisy inliers (ranking by the true distance finds only ~70% of all outliers). The
    claim is made for the gross ones, farther than 3 sigma from the true surface."""
    cloud, result = _run()
    true_dist = cloud.surface.distance(cloud.points)
    gross = cloud.is_outlier & (true_dist > 3 * cloud.sigma)
    assert gross.sum() >= 0.5 * cloud.is_outlier.sum()
    assert _share_in_top_five_percent(gross, true_dist) == 1.0  # an oracle meets the claim
    found = _share_in_top_five_percent(gross, result.outlier_score)
    assert found >= 0.9, f"only {found:.1%} of the gross outliers are in the top 5% of the score"
