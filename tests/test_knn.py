"""KnnIndex neighbourhoods are exactly the brute-force (squared distance, global id) order:
the point itself first, whatever the ties, the duplicates or the subset indexed."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core.knn import KnnIndex
from reference_mrpca import brute_force_knn

K = 16


def _noisy_cloud(n: int = 3000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.random((n, 3)) * (1.0, 1.0, 0.05)


def _dyadic_grid_cloud(n: int = 3000, seed: int = 1) -> np.ndarray:
    """Coordinates on a quarter grid: differences and squared distances are exact, so
    many neighbours tie exactly (and many points coincide)."""
    rng = np.random.default_rng(seed)
    return rng.integers(0, 14, size=(n, 3)) * 0.25 - 1.0


def _las_quantised_cloud(n: int = 3000, seed: int = 2) -> np.ndarray:
    """LAS-like storage: integers times a 0.01 scale, in a frame near the origin."""
    rng = np.random.default_rng(seed)
    ints = rng.integers(0, 40, size=(n, 3)) * np.array([1, 1, 0]) + rng.integers(0, 3, (n, 3))
    return ints * 0.01


CLOUDS = {"noisy": _noisy_cloud, "dyadic-grid": _dyadic_grid_cloud,
          "las-quantised": _las_quantised_cloud}


@pytest.mark.parametrize("compiled", [True, False], ids=["numba-order", "numpy-order"])
@pytest.mark.parametrize("cloud", CLOUDS)
def test_neighbourhoods_equal_the_brute_force_order(cloud, compiled):
    """Either row ordering (the compiled one runs wherever numba is installed, whatever
    the engine parameter: both are exact, so they give the same neighbourhoods)."""
    pts = CLOUDS[cloud]()
    index = KnnIndex(pts)
    index.compiled = index.compiled and compiled
    nbh = index.query(K)
    expected = brute_force_knn(pts, K)
    np.testing.assert_array_equal(nbh.idx, expected)
    assert (nbh.idx[:, 0] == np.arange(len(pts))).all()
    far = np.linalg.norm(pts[expected[:, -1]] - pts, axis=1)
    np.testing.assert_allclose(nbh.radius, far, rtol=1e-15, atol=0)


def test_more_duplicates_than_k_come_self_first_then_by_id():
    rng = np.random.default_rng(3)
    pts = np.vstack([rng.random((400, 3)), np.repeat([[0.5, 0.5, 0.5]], 50, axis=0)])
    pts = pts[rng.permutation(len(pts))]
    copies = np.flatnonzero((pts == 0.5).all(axis=1))
    nbh = KnnIndex(pts).query(10, copies)
    for row, c in zip(nbh.idx, copies, strict=True):
        others = copies[copies != c]
        np.testing.assert_array_equal(row, np.concatenate([[c], others[:9]]))
    assert (nbh.radius == 0).all()
    np.testing.assert_array_equal(nbh.idx, brute_force_knn(pts, 10)[copies])


@pytest.mark.parametrize("compiled", [True, False], ids=["numba-order", "numpy-order"])
def test_a_pile_of_copies_is_answered_from_the_copies_not_by_scanning_them(compiled):
    """Found by review: 5000 returns at one spot (and 2500 at another) made the query
    quadratic in their number (each copy queried until the tree returned every copy:
    about 100 s and 1 GB for 4000 copies on 20K points). The copies take their lowest-id
    copies at once, and the points next to a pile, whose candidates tie, are sorted
    without the insertion sort's quadratic cost; the order is the brute-force one."""
    rng = np.random.default_rng(4)
    plane = np.c_[rng.uniform(-1, 1, (6000, 2)), 0.005 * rng.standard_normal(6000)]
    pts = np.vstack([plane, np.zeros((5000, 3)), np.full((2500, 3), 0.5)])
    pts = pts[rng.permutation(len(pts))]
    ids = rng.permutation(len(pts)) * 3 + 7                 # global ids, in no order
    index = KnnIndex(pts, ids=ids)
    index.compiled = index.compiled and compiled
    nbh = index.query(30, inner=10)
    near = np.argsort(np.linalg.norm(pts[:, :2], axis=1) + (pts == 0).all(1))[:40]
    rows = np.r_[np.flatnonzero((pts == 0).all(1))[:30],
                 np.flatnonzero((pts == 0.5).all(1))[:30], near, rng.choice(len(pts), 30)]
    for r in rows:
        d2 = ((pts - pts[r]) ** 2).sum(1)
        d2[r] = -1.0
        want = np.lexsort((ids, d2))[:30]
        np.testing.assert_array_equal(nbh.idx[r], want)
        assert nbh.radius[r] == np.sqrt(max(d2[want[-1]], 0.0))
        assert nbh.inner_radius[r] == np.sqrt(max(d2[want[9]], 0.0))


@pytest.mark.parametrize("shuffle", [False, True], ids=["ascending-ids", "shuffled-ids"])
def test_subset_with_global_ids_gives_the_whole_cloud_neighbourhoods_inside(shuffle):
    """The tiling case: a tile indexes only its points (and halo), carrying their global
    ids; a point whose whole-cloud K-ball lies inside the tile gets the same neighbours."""
    pts = _dyadic_grid_cloud(4000)  # exact ties: the global ids must break them
    whole = brute_force_knn(pts, K)
    inside = pts[:, 0] < 0.6
    ids = np.flatnonzero(inside)
    if shuffle:
        ids = np.random.default_rng(4).permutation(ids)
    sub = KnnIndex(pts[ids], ids=ids).query(K)
    got = ids[sub.idx]  # back to global ids

    radius = np.linalg.norm(pts[whole[:, -1]] - pts, axis=1)
    deep = radius[ids] < 0.6 - pts[ids, 0]  # K-ball strictly inside the subset
    assert deep.sum() > 1000 and (~deep).sum() > 100
    np.testing.assert_array_equal(got[deep], whole[ids[deep]])
    # near the edge the subset's neighbourhoods differ (the halo's reason to exist)
    assert (got[~deep] != whole[ids[~deep]]).any()
    # and they are still the brute-force order within the subset, by global id
    np.testing.assert_array_equal(got, ids[brute_force_knn(pts[ids], K, ids=ids)])


@pytest.mark.parametrize("compiled", [True, False], ids=["numba-order", "numpy-order"])
@pytest.mark.parametrize("cloud", CLOUDS)
def test_a_wide_query_carries_the_narrow_neighbourhoods_bit_for_bit(cloud, compiled):
    """The last iteration's crease fits ask for the 2K nearest and take their first K as
    the K-neighbourhoods instead of a second query: that prefix and its inner radius must
    be the K query's own, ties and duplicates included, with either row ordering."""
    pts = CLOUDS[cloud]()
    index = KnnIndex(pts)
    index.compiled = index.compiled and compiled
    centres = np.arange(0, len(pts), 3)
    narrow, wide = index.query(K, centres), index.query(3 * K, centres, inner=K)
    np.testing.assert_array_equal(wide.idx[:, :K], narrow.idx)
    assert wide.inner_radius.tobytes() == narrow.radius.tobytes()
    assert (wide.radius >= wide.inner_radius).all()
    with pytest.raises(ValueError, match="inner"):
        index.query(K, centres, inner=K + 1)
    # asked for every point (the tree's candidates are the whole cloud)
    few = KnnIndex(pts[:40])
    few.compiled = index.compiled
    np.testing.assert_array_equal(few.query(40, inner=K).idx[:, :K], few.query(K).idx)
