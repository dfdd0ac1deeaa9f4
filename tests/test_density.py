"""K per point where the density varies (mrpca.core.density): the levels follow the
density read in the surface's plane, the gate leaves uniform clouds at one K, a K given
is every point's, and where the density varies the result is better than one K's."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import CloudFrame, Params, denoise, synthetic
from mrpca.core.density import GAMMA, LEVELS, level_k, levels_of
from mrpca.core.knn import KnnIndex


def two_densities(seed: int = 4):
    """The unit square with 8000 points beside one with 2000 (a quarter as dense)."""
    rng = np.random.default_rng(seed)
    dense = np.c_[rng.uniform(0, 1, (8000, 2)), np.zeros(8000)]
    sparse = np.c_[rng.uniform([1, 0], [2, 1], (2000, 2)), np.zeros(2000)]
    pts = np.r_[dense, sparse]
    inner = ((pts[:, :2] % 1 > 0.2) & (pts[:, :2] % 1 < 0.8)).all(axis=1)
    return pts, inner


def scanned_planes(seed: int = 6):
    """Two noisy planes at 150 deg, each point kept with probability (r_min / r)^2 from a
    scanner off a corner (about 7K of 40K kept), with the planes' exact distances."""
    c = synthetic.two_planes(40_000, 150.0, noise=0.005, seed=seed)
    lo, hi = c.points.min(axis=0), c.points.max(axis=0)
    r = np.linalg.norm(c.points - (lo - 0.2 * (hi - lo)), axis=1)
    keep = np.random.default_rng(seed).random(len(r)) < (r.min() / r) ** 2
    return c.points[keep], c.clean[keep], c.normals[keep]


def test_levels_follow_the_density_to_the_power_gamma():
    pts, inner = two_densities()
    got = levels_of(KnnIndex(pts), np.arange(len(pts)), reference=2000.0)
    dense, sparse = got.level[:8000][inner[:8000]], got.level[8000:][inner[8000:]]
    # at the reference density: K itself; four times as dense: K x 4^(2/3), the level
    # round(2 x (2/3) x log2(4)) = 3
    assert np.median(sparse) == 0
    assert np.median(dense) == min(round(2 * GAMMA * np.log2(4.0)), LEVELS[1]) == 3
    # sparser than the reference: K itself, never smaller (the module docstring)
    low = levels_of(KnnIndex(pts), np.arange(len(pts)), reference=8000.0).level
    assert np.median(low[8000:][inner[8000:]]) == LEVELS[0] == 0
    assert (got.radius > 0).all()
    assert [level_k(40, j) for j in (-2, -1, 0, 1, 2, 3)] == [20, 28, 40, 57, 80, 113]
    assert level_k(40, 3, m=100) == 100 and level_k(10, -2) == 8


def test_the_density_read_in_blocks_is_the_density_read_at_once(monkeypatch):
    """Found by review: the whole tile's 64-neighbourhoods at once took about 3 KB a
    point; read a block of members at a time, the densities and radii are the same."""
    from mrpca.core import density

    pts, _ = two_densities()
    rows = np.random.default_rng(0).permutation(len(pts))[:6000]
    whole = density.inplane_density(KnnIndex(pts), rows)
    monkeypatch.setattr(density, "_BLOCK", 3000)   # blocks of 46 and 187 rows
    blocks = density.inplane_density(KnnIndex(pts), rows)
    for a, b in zip(whole, blocks, strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("cloud", [
    synthetic.sphere(20_000, noise=0.01, seed=1).points,
    synthetic.two_planes(20_000, 150.0, noise=0.01, seed=2).points,
    two_densities()[0][:8000],  # one density: the dense square alone
])
def test_a_uniform_cloud_keeps_one_k(cloud):
    params = CloudFrame.of(cloud, Params()).resolve(Params())
    assert params.density_ref == 0.0


def test_a_scanned_mesh_gets_k_per_point_and_is_denoised_better():
    """The armadillo as a scanner near a corner sees it (benchmarks/density.py): the
    density varies past the gate, and K per point is more accurate than one K (RMSE
    3.87 -> 3.44 at 150K drawn, docs/benchmarks/README.md)."""
    from benchmarks.datasets import Case, mesh_available
    from benchmarks.density import thinned

    why = mesh_available("armadillo")
    if why:
        pytest.skip(why)
    cloud = thinned(Case("armadillo", n=60_000, noise_kind="normal", sigma=0.01), 0.03)
    assert CloudFrame.of(cloud.points, Params()).resolve(Params()).density_ref > 0

    def rmse(params):
        d = cloud.surface.distance(denoise(cloud.points, params).positions)
        return float(np.sqrt(np.mean(d * d)))

    assert rmse(Params()) < 0.95 * rmse(Params(density_ref=0.0))


def test_a_k_given_is_every_points_and_the_presets_keep_one_k():
    pts, _, _ = scanned_planes()
    explicit = Params(k=30, iterations=2, sigma_theta=15.0, similarity="angle",
                      normal_source="best", boundary_blur=0.0, curvature_sigma=0.0,
                      crease_k=0, side_gate=0.0, spread_iterations=0, bilateral_passes=0)
    # no noise estimate is needed for density_ref='auto' then: it is 0
    assert not CloudFrame.needs_sample(explicit)
    assert CloudFrame.of(pts, explicit).resolve(explicit).density_ref == 0.0
    assert Params.paper().density_ref == 0.0 and Params.faithful().density_ref == 0.0
