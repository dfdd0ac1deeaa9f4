"""A tiled run gives the untiled result: same positions (to 1e-9 d_bb, in practice the same
bits), normals equal up to sign, whatever the tiles, the split or a halo chosen too narrow.
The tiled runs go through a real two-process Dask cluster started here."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.worker import denoise_tiled, local_client
from mrpca.worker.graph import stage_name

# every step of the default (the cube's flat faces turn the crease step on), and the
# curvature correction (off by default: isotropic noise is assumed) given a noise figure,
# so that its last-stage quadrics and two-plane fits cross tiles too; the spreading moves
# after the last iteration (on by default) cross them too, a stage each, and a bilateral
# pass (on by default on curved surfaces only), whose balls are its neighbours' balls
PARAMS = Params(k=20, iterations=3, curvature_sigma=0.015, bilateral_passes=1)


@pytest.fixture(scope="module")
def client():
    with local_client(2) as c:
        yield c


@cache
def cube():
    pts = synthetic.cube(15_000, noise=0.01, seed=0).points
    return pts, denoise(pts, PARAMS)


@cache
def one_tile():
    """The cube as a single tile: runs in this process, no cluster, no halo."""
    pts, _ = cube()
    seen = []
    got = denoise_tiled(pts, PARAMS, tile_points=10 * len(pts),
                        progress=lambda done, total, info: seen.append((done, total, info)))
    return got, seen


def assert_same_result(got, ref, points) -> None:
    d_bb = float(np.linalg.norm(np.ptp(points, axis=0)))
    assert np.abs(got.positions - ref.positions).max() <= 1e-9 * d_bb
    dots = np.abs((got.normals * ref.normals).sum(axis=1))
    assert dots.min() >= 1 - 1e-12, "normals differ by more than sign"
    np.testing.assert_array_equal(got.outlier_score, ref.outlier_score)


@pytest.mark.parametrize("split", ["2d", "3d"])
def test_tiled_result_equals_untiled(client, split):
    pts, ref = cube()
    one, _ = one_tile()
    many = denoise_tiled(pts, PARAMS, client, tile_points=1_500, split=split)
    assert many.tiles >= 9
    assert ref.params.crease_k > 0 and many.params.crease_k == ref.params.crease_k
    assert min(many.halo_overhead) > 0, "the tiles exchanged no halo"
    # three iterations, then the spreading moves' stages ('auto' chose them here), then
    # the bilateral pass's
    assert ref.params.spread_iterations > 0
    assert len(many.halo_overhead) == 3 + ref.params.spread_iterations + 1
    assert_same_result(many, one, pts)
    assert_same_result(many, ref, pts)
    assert [s.iteration for s in many.stats] == [1, 2, 3]
    assert many.stats[-1].rpca_iters_max == ref.stats[-1].rpca_iters_max


def test_one_tile_cloud_runs_in_process_without_a_cluster():
    pts, ref = cube()
    got, seen = one_tile()
    assert got.tiles == 1
    assert_same_result(got, ref, pts)
    # three outer iterations, then a stage per spreading move, then the bilateral pass,
    # named so
    m = 3 + got.params.spread_iterations
    n = m + 1
    assert [(d, t, i["stage"], i["spreading"], i["bilateral"]) for d, t, i in seen] == \
        [(k, n, k, 3 < k <= m, k > m) for k in range(1, n + 1)]
    assert stage_name(seen[-1][2]) == "bilateral pass 1 of 1"
    assert stage_name(seen[-2][2]) == f"spreading {m - 3} of {m - 3}"


def test_too_narrow_initial_halo_grows_and_result_stays_exact(client):
    pts, ref = cube()
    got = denoise_tiled(pts, PARAMS, client, tile_points=2_500, split="3d", halo=1e-4)
    assert got.reruns >= got.tiles, "a halo of 1e-4 cannot hold any kNN ball"
    assert_same_result(got, ref, pts)


def gap_cloud() -> np.ndarray:
    """A dense sheet and a 40x sparser one across a gap: the sparse side's kNN balls reach
    over the gap into the dense tile while the dense tile's halo holds none of its points,
    so only the neighbour's report (check (a)) can reveal the halo is too narrow."""
    rng = np.random.default_rng(5)
    n = 20_000
    dense = np.c_[rng.random(n), rng.random(n), 0.002 * rng.standard_normal(n)]
    sparse = np.c_[1.1 + 40 * rng.random(n), rng.random(n), 0.002 * rng.standard_normal(n)]
    return np.vstack([dense, sparse])


@pytest.mark.parametrize("first_halo", [
    # the dense tile's halo holds none of the sparse points
    pytest.param(0.07, id="none-in-halo"),
    # it holds the nearest sparse points (1.1 to 1.15), but only in the outer half of
    # the halo, where no centre is queried (worker.halo.centre_candidates): their balls
    # reach the dense box, and only the owner's check (a), which asks for twice the
    # distance, can tell
    pytest.param(0.15, id="beyond-half-the-halo"),
])
def test_neighbour_balls_reaching_across_a_gap_widen_the_halo(client, first_halo):
    pts = gap_cloud()
    params = Params(k=20, iterations=2)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=len(pts) // 2, split="2d",
                        halo=first_halo)
    assert got.tiles == 2 and got.reruns >= 1
    assert_same_result(got, ref, pts)


def test_automatic_k_is_chosen_once_for_the_whole_cloud(client):
    pts = synthetic.two_planes(8_000, 150.0, noise=0.01, seed=4).points
    params = Params(iterations=2)  # k="auto": picked from the whole cloud's noise
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=1_000)
    assert got.tiles >= 8 and got.params.k == ref.params.k != "auto"
    # so are the spreading moves (the noise reads over half the spacing here)
    assert got.params.spread_iterations == ref.params.spread_iterations > 0
    assert_same_result(got, ref, pts)


def test_curved_surfaces_get_the_same_weights_in_tiles(client):
    """On a curved surface the weights use the fitted normal field and the points' own
    normals (docs/algorithm.md step 12): chosen once for the whole cloud, and a point's own
    fit against its best one is read from the tile and its halo as from the whole cloud."""
    pts = synthetic.sphere(15_000, noise=0.01, seed=5).points
    params = Params(k=30, iterations=3)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=2_000, split="3d")
    assert (ref.params.similarity, ref.params.normal_source) == ("curved", "own")
    assert ref.params.bilateral_passes == 1       # 'auto': a curved surface, no thin parts
    assert got.params == ref.params
    assert got.tiles >= 6
    assert_same_result(got, ref, pts)


def test_crease_fits_wider_than_k_widen_the_last_halo(client):
    """The crease step's fits may reach past the K nearest (crease_k > K): their balls
    count in the halo check too. Here they hold 20 times K's points, about 4.5 times as
    wide, past what the K balls ask of the halo; without counting them 49 points near
    the tiles' faces came out up to 8e-4 d_bb off the untiled result (with two
    iterations instead of three, none: the step then moves no point the halo misses)."""
    pts = synthetic.two_planes(8_000, 150.0, noise=0.005, seed=1).points
    # the two-sides test off ('auto' is off here too): its 3K-balls would size the first
    # halo wide enough for these fits from the start
    params = Params(k=30, iterations=3, crease_k=600, side_gate=0.0)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=1_000, split="2d")
    assert got.params.crease_k == 600 and got.tiles >= 8
    assert got.reruns >= 1
    assert_same_result(got, ref, pts)


def test_a_tile_with_too_few_points_for_a_spreading_neighbourhood_widens_its_halo(client):
    """A clump of six points alone in a hole of a sheet, tiles of six points: a tile
    and its K-halo (K = 5) hold fewer than the 11 points a spreading move looks at, so
    the move's neighbourhood is unknown there; the halo grows until it is known."""
    rng = np.random.default_rng(0)
    sheet = rng.uniform(0, 1, (400, 2))
    sheet = sheet[np.linalg.norm(sheet - 0.5, axis=1) > 0.2][:200]
    clump = 0.5 + rng.normal(0, 0.003, (6, 2))
    pts = np.c_[np.vstack([sheet, clump]), rng.normal(0, 0.002, 206)]
    # 'auto' reads too little noise for spreading; the bilateral pass's 33 nearest need a
    # wider halo still
    params = Params(k=5, iterations=1, spread_iterations=2, bilateral_passes=1)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=6)
    assert got.tiles >= 30 and got.reruns > 0
    assert_same_result(got, ref, pts)


def test_tiles_smaller_than_k_and_the_crease_fits_widen_their_halos(client):
    """Tiles of 20 points with K = 30 and crease fits of 100: a tile holds fewer points
    than one neighbourhood, so most of every tile's neighbourhoods, and of its crease
    fits, come from the halo; the result is the untiled one."""
    pts = synthetic.two_planes(1_000, 150.0, noise=0.005, seed=3).points
    params = Params(k=30, iterations=2, crease_k=100, spread_iterations=0)
    ref = denoise(pts, params)
    assert not np.array_equal(ref.positions,
                              denoise(pts, params.replace(crease_k=0)).positions), \
        "the crease step moved nothing here"
    got = denoise_tiled(pts, params, client, tile_points=20)
    assert got.tiles >= 40
    assert_same_result(got, ref, pts)


def slab(n: int, seed: int) -> np.ndarray:
    """A unit square's two faces 0.03 apart, noise 0.01 along their normal: every
    neighbourhood's heights split into the two faces."""
    rng = np.random.default_rng(seed)
    side = np.where(rng.random(n) < 0.5, -0.015, 0.015)
    return np.c_[rng.random((n, 2)), side + 0.01 * rng.standard_normal(n)]


def test_neighbourhoods_that_keep_one_side_of_a_thin_slab_are_the_same_in_tiles(client):
    """The two-sides test reads each centre's 3K nearest (mrpca.core.sides): that wider
    ball is what the halos must hold, so a slab whose faces are told apart in every
    neighbourhood comes out of the tiles as out of one process."""
    pts = slab(8_000, seed=7)
    params = Params(k=30, iterations=3, side_gate=3.0)  # 'auto' sees no thin parts here
    ref = denoise(pts, params)
    assert not np.array_equal(ref.positions,
                              denoise(pts, params.replace(side_gate=0.0)).positions)
    got = denoise_tiled(pts, params, client, tile_points=1_000, split="2d")
    assert got.tiles >= 8
    assert_same_result(got, ref, pts)


def test_the_two_sides_test_with_crease_fits_wider_than_its_query_is_exact_in_tiles(client):
    """crease_k (100) past the test's 3K (60): the last stage's members come from the
    crease step's wider query, its first 3K the test's; tiles give the untiled bits."""
    pts = slab(6_000, seed=8)
    params = Params(k=20, iterations=3, side_gate=3.0, crease_k=100)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=1_000, split="2d")
    assert got.tiles >= 6 and got.params.crease_k == 100
    assert_same_result(got, ref, pts)


@cache
def scanned_planes():
    """Two noisy planes at 150 deg as a scanner off a corner sees them: each point kept
    with probability (r_min / r)^2, so that the density varies past the per-point K's
    gate (about 7K of the 40K kept)."""
    pts = synthetic.two_planes(40_000, 150.0, noise=0.005, seed=6).points
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    r = np.linalg.norm(pts - (lo - 0.2 * (hi - lo)), axis=1)
    return pts[np.random.default_rng(6).random(len(r)) < (r.min() / r) ** 2]


def test_per_point_k_levels_are_the_same_in_tiles(client):
    """Where the density varies, each point's K level is read in the first stage on the
    input, from balls two hops wide (its 16 nearest's 64 nearest) that the halo must
    hold, and carried through the later stages: the tiled result is the untiled one."""
    pts = scanned_planes()
    params = Params(iterations=2)
    ref = denoise(pts, params)
    assert ref.params.density_ref > 0, "the scanned planes' density should vary enough"
    got = denoise_tiled(pts, params, client, tile_points=len(pts) // 6)
    assert got.tiles >= 6 and got.params.density_ref == ref.params.density_ref
    assert_same_result(got, ref, pts)


def test_a_tile_too_small_for_its_densest_k_widens_its_halo(client):
    """A far patch of 40 points alone in its tile, read four times denser than the
    reference: its K level wants more points than the tile and its halo hold. The
    untiled run takes them from the rest of the cloud; the tile's halo is widened until
    it holds them, never solved with fewer."""
    rng = np.random.default_rng(1)
    plane = np.c_[rng.random((1960, 2)), 0.003 * rng.standard_normal(1960)]
    patch = np.c_[5 + 0.05 * rng.random((40, 2)), 5 + 0.0005 * rng.standard_normal(40)]
    pts = np.r_[plane, patch]
    params = Params(k=20, iterations=1, spread_iterations=0, density_ref=2000.0)
    got = denoise_tiled(pts, params, client, tile_points=40)
    assert got.reruns > 0
    assert_same_result(got, denoise(pts, params), pts)


def wall_and_stray(n_stray: int, seed: int) -> np.ndarray:
    """A face sampled exactly on x = 0 (3000 points: the split's ties put a tile's face
    on it) and a small tilted clump of ``n_stray`` points far off at x = 5, which tiles
    of 1500 leave alone in a tile of their own."""
    rng = np.random.default_rng(seed)
    wall = np.c_[np.zeros(3000), rng.random((3000, 2))]
    u = rng.random((n_stray, 2)) * 0.08
    a = np.deg2rad(60)
    clump = np.c_[5 + u[:, 0] * np.cos(a), 0.5 + u[:, 1], 0.5 + u[:, 0] * np.sin(a)]
    return np.r_[wall, clump + 0.0005 * rng.standard_normal((n_stray, 3))]


@pytest.mark.parametrize("n_stray, params", [
    # fewer points than K: the query itself needs the halo (was a bare ValueError)
    (3, Params(k=30, iterations=1, spread_iterations=0, crease_k=0)),
    # fewer than the crease fits' 24: the step was cut to the tile's 12, i.e. skipped
    (12, Params(k=5, iterations=2, spread_iterations=0, crease_k=24, side_gate=0.0)),
    # between 16 and the fits' 60: they were read from the tile's 30 alone
    (30, Params(k=5, iterations=2, spread_iterations=0, crease_k=60, side_gate=0.0)),
], ids=["k", "crease-skipped", "crease-cut"])
def test_a_tile_of_fewer_points_than_a_query_widens_its_halo(client, n_stray, params):
    """Found by review: every query's count is the whole cloud's (min(K, N), the crease
    fits' min(crease_k, N)), never the tile's, and a tile and halo holding fewer points
    than one needs is run again with a wider halo."""
    pts = wall_and_stray(n_stray, seed=n_stray)
    ref = denoise(pts, params)
    got = denoise_tiled(pts, params, client, tile_points=1500)
    assert got.tiles == 3 and got.reruns > 0
    assert_same_result(got, ref, pts)
