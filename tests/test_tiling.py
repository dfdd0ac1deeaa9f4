"""The tile planner (mrpca.worker.tiling): every point owned by exactly one tile, and
tiles balanced by point count, duplicates on a split value included, so that a worker's
memory stays bounded by ``tile_points``."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.worker.tiling import plan_tiles


def _counts(pts, tile_points, split):
    plan = plan_tiles(pts, len(pts), tile_points, split)
    owner = plan.assign(pts)
    return plan, np.bincount(owner, minlength=len(plan))


def test_a_uniform_cloud_gets_the_tiles_it_asks_for_each_near_the_target():
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 100, (40_000, 2)), rng.normal(0, 0.1, 40_000)]
    plan, counts = _counts(pts, 3_000, "auto")
    assert plan.split == "2d" and len(plan) == 14
    assert counts.sum() == len(pts) and counts.min() > 0
    assert counts.max() <= 1.05 * 40_000 / 14


def test_points_on_a_split_value_are_owned_once():
    grid = np.c_[np.repeat(np.arange(60.0), 60), np.tile(np.arange(60.0), 60), np.zeros(3600)]
    plan, counts = _counts(grid, 7, "2d")
    assert counts.sum() == len(grid) and (counts > 0).all()
    # every tile's region holds exactly the points assigned to it
    owner = plan.assign(grid)
    for t in (0, len(plan) // 2, len(plan) - 1):
        b = plan.tiles[t].bounds
        inside = ((grid >= b.lo_array) & (grid < b.hi_array)).all(axis=1)
        assert np.array_equal(inside, owner == t)


def test_tiles_stay_near_the_target_where_half_the_cloud_shares_one_xy():
    """A pole (20K points at one x, y, spread in z) beside a 20K-point plane, cut in 3-D:
    the split through the pole's x puts far more than half of a node's points on one
    side; that side now takes its share of the tiles (it took half: two tiles of 10K)."""
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 100, (20_000, 2)), rng.normal(0, 0.1, 20_000)]
    pole = np.c_[np.full(20_000, 50.0), np.full(20_000, 50.0), rng.uniform(0, 5, 20_000)]
    _, counts = _counts(np.vstack([plane, pole]), 2_000, "3d")
    assert counts.sum() == 40_000 and counts.max() <= 1.5 * 2_000, counts.max()


@pytest.mark.parametrize("copies", [2_000, 6_000])
def test_a_pile_of_copies_is_one_tile_and_the_rest_stays_balanced(copies):
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0, 100, (8_000, 2)), rng.normal(0, 0.1, 8_000)]
    pile = np.tile([[50.0, 50.0, 0.0]], (copies, 1))  # cannot be split at all
    plan, counts = _counts(np.vstack([plane, pile]), 1_000, "2d")
    assert counts.max() == copies  # the copies' tile, nothing else in it
    others = np.sort(counts)[:-1]
    assert others.max() <= 1.5 * 1_000
