"""Gross outliers: they do not spoil the denoising of the surface, and the outlier score
finds them (the RPCA outlier component O, read as how often a point was thresholded)."""

from __future__ import annotations

from functools import cache

import numpy as np
from mrpca.core import Params, denoise, metrics, synthetic


@cache
def _run():
    """Two planes at 150 degrees, 10K points, 1% noise, plus 5% uniform gross outliers
    (inliers 12.8x cleaner, 97.5% of the gross outliers in the top 5% of the score)."""
    cloud = synthetic.two_planes(10_000, 150.0, noise=0.01, outliers=0.05, seed=0)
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


def test_a_stray_point_far_from_the_rest_scores_one_and_the_surface_none():
    # a point no other point has among its K nearest: its own neighbourhood's plane, the
    # one spanned by it and its far neighbours, passes through it, so no neighbourhood
    # flagged it (score 0 at 1 and at 1000 above a plane 0.005 thick, 1 at 0.05)
    rng = np.random.default_rng(0)
    plane = np.c_[rng.random(4000), rng.random(4000), 0.005 * rng.standard_normal(4000)]
    for height in (0.2, 1.0, 1000.0):
        res = denoise(np.vstack([plane, [[0.5, 0.5, height]]]))
        assert res.outlier_score[-1] == 1.0, height
        assert res.outlier_score[:-1].max() < 1.0, height
    paper = denoise(np.vstack([plane, [[0.5, 0.5, 1.0]]]), Params(outlier_rule="lambda"))
    assert paper.outlier_score[-1] < 1.0  # the paper's rule as it was


def test_a_stray_point_stored_twice_still_scores_one():
    # each copy's neighbourhood holds the other copy: counted, those hid the stray
    rng = np.random.default_rng(0)
    plane = np.c_[rng.random(4000), rng.random(4000), 0.005 * rng.standard_normal(4000)]
    strays = np.array([[0.1, 0.1, 1.0], [0.9, 0.9, 1.0]])  # nearer the plane than each other
    for cloud in (np.vstack([plane, strays, strays]), np.repeat(np.vstack([plane, strays]),
                                                                2, axis=0)):
        res = denoise(cloud)
        at = np.flatnonzero(cloud[:, 2] >= 1.0)
        assert (res.outlier_score[at] == 1.0).all(), res.outlier_score[at]
        assert res.outlier_score[cloud[:, 2] < 1.0].max() < 1.0
