"""The spreading step (mrpca.core.spread): it evens out clumps within the surface, moves
nothing off it, leaves open rims and creases where they are, and its reach is all a
point's result depends on (what lets a tile compute it with a halo)."""

from __future__ import annotations

import numpy as np
from mrpca.core import Params, denoise, synthetic
from mrpca.core.knn import KnnIndex
from mrpca.core.spread import spread, spread_once


def clumped_sheet(n: int = 4000, seed: int = 0):
    """A unit square in z = 0 whose points come in tight pairs: the clumping projection
    leaves, exaggerated."""
    rng = np.random.default_rng(seed)
    half = rng.uniform(0, 1, (n // 2, 2))
    xy = np.vstack([half, half + rng.normal(0, 0.002, half.shape)])
    pts = np.column_stack([xy, np.zeros(len(xy))])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return pts, nrm


def nn_distance(pts: np.ndarray) -> np.ndarray:
    return KnnIndex(pts).query(2).radius


def test_clumps_spread_out_within_the_plane():
    pts, nrm = clumped_sheet()
    got = spread(pts, nrm, 3)
    before, after = nn_distance(pts), nn_distance(got)
    # as many points drawn uniformly, with no pairs: the spacing spreading should reach
    rng = np.random.default_rng(1)
    uniform = np.median(nn_distance(np.column_stack([rng.uniform(0, 1, (len(pts), 2)),
                                                     np.zeros(len(pts))])))
    assert np.median(before) < 0.4 * uniform
    assert np.median(after) > 0.8 * uniform
    np.testing.assert_array_equal(got[:, 2], 0.0)  # moves stay in the tangent plane


def test_no_iterations_change_nothing_and_the_faithful_preset_has_none():
    pts, nrm = clumped_sheet(400)
    np.testing.assert_array_equal(spread(pts, nrm, 0), pts)
    assert Params.faithful().spread_iterations == 0


def test_auto_spreads_where_the_noise_has_moved_points_off_their_samples():
    """'auto': the moves where the measured noise is half the spacing or more; below,
    the input's in-plane positions are still near the true samples and stay."""
    assert Params().spread_iterations == "auto"
    chosen = {}
    for sigma in (0.0005, 0.01):
        cloud = synthetic.two_planes(6000, angle=150, noise=sigma, seed=2)
        res = denoise(cloud.points, Params(k=30, iterations=1))
        chosen[sigma] = (res.frame.noise.ratio, res.params.spread_iterations)
    assert chosen[0.0005][0] < 0.5 and chosen[0.0005][1] == 0, chosen
    assert chosen[0.01][0] >= 0.5 and chosen[0.01][1] == 5, chosen


def test_an_open_rim_is_not_pushed_outward():
    # an even grid: nothing to spread inside, and the rim, whose neighbours all lie on
    # one side, must not be pushed off the sheet
    g = np.linspace(0, 1, 60)
    xy = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    pts = np.column_stack([xy, np.zeros(len(xy))])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    got = spread(pts, nrm, 5)
    assert got[:, :2].min() >= -1e-12 and got[:, :2].max() <= 1 + 1e-12


def test_points_next_to_a_crease_or_a_rim_stay_on_the_surface():
    cloud = synthetic.two_planes(8000, angle=120, noise=0.0, seed=1)
    pts, nrm = cloud.clean, cloud.normals  # points exactly on the faces
    spacing = np.median(nn_distance(pts))
    got = spread(pts, nrm, 5)
    moved = np.linalg.norm(got - pts, axis=1)
    assert np.median(moved) > 0.05 * spacing  # random sampling has clumps to spread
    # every move is along the point's own face, none past the crease onto the other
    # face's plane, nor past the squares' rims
    np.testing.assert_allclose(((got - pts) * nrm).sum(axis=1), 0.0, atol=1e-12)
    assert np.abs(cloud.surface.distance(got)).max() < 1e-3 * spacing
    # where a point's neighbours straddle the crease (normals 60 deg apart) the step
    # fades to almost nothing
    first = spread(pts, nrm, 1)
    dots = np.abs((nrm[KnnIndex(pts).query(11).idx] * nrm[:, None]).sum(axis=2)).min(axis=1)
    straddling = dots < np.cos(np.deg2rad(30))
    assert straddling.sum() > 50
    assert np.linalg.norm(first - pts, axis=1)[straddling].max() < 1e-3 * spacing


def test_a_move_depends_only_on_the_points_within_the_radius_returned():
    """Keep only the points within some target's returned radius: the targets move by
    the same bits (what a tile with that halo computes); with the balls cut short they
    do not."""
    pts, nrm = clumped_sheet(6000, seed=3)
    ids = np.arange(len(pts))
    targets = np.flatnonzero((np.abs(pts[:, :2] - 0.5) < 0.1).all(axis=1))
    full, radius = spread_once(pts, nrm, ids=ids, targets=targets)
    assert np.isfinite(radius).all() and (radius > 0).all()
    d = np.linalg.norm(pts[:, None, :] - pts[None, targets, :], axis=2)  # (M, T)
    for scale, same in ((1.0, True), (0.5, False)):
        keep = np.flatnonzero((d <= scale * radius).any(axis=1))
        t_in = np.searchsorted(keep, targets)
        part, _ = spread_once(pts[keep], nrm[keep], ids=ids[keep], targets=t_in)
        assert np.array_equal(part[t_in], full[targets]) == same


def test_too_few_points_to_know_a_neighbourhood_move_nothing_and_say_so():
    pts, nrm = clumped_sheet(10)
    got, radius = spread_once(pts, nrm)
    np.testing.assert_array_equal(got, pts)
    assert np.isinf(radius).all()  # the cloud around them may hold nearer points


def test_a_duplicate_neighbour_closes_no_gap():
    """A rim point's neighbours all lie on one side: a copy of the point itself among them
    has no direction and must not count as a neighbour on the open side."""
    from mrpca.core.spread import _largest_gap

    offsets = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
                        [0.7, 0.7, 0.0], [-0.7, 0.7, 0.0]])  # neighbour - point: y >= 0
    n = np.array([[0.0, 0.0, 1.0]])
    alone = _largest_gap(-offsets[None], n)
    with_copy = _largest_gap(-np.vstack([offsets, np.zeros(3)])[None], n)
    np.testing.assert_allclose([alone[0], with_copy[0]], np.pi)
    assert _largest_gap(np.zeros((1, 4, 3)), n)[0] == 2 * np.pi  # nothing but copies


def test_copies_a_few_ulps_apart_move_as_one_point():
    """Found by a user test: the copies of a point, denoised alike but for their last
    bits, were each pushed a step away from the other by a full unit vector between
    them (a doubled cloud's twins up to 0.9 sigma apart after five moves). A neighbour
    within a billionth of the spacing is the point itself: no direction."""
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 1, (500, 2)), np.zeros(500)]
    twins = pts * (1 + 4 * np.finfo(float).eps)  # a few ulps off
    both = np.vstack([pts, twins])
    nrm = np.tile([0.0, 0.0, 1.0], (len(both), 1))
    moved = spread(both, nrm, 3)
    assert np.abs(moved[:500] - moved[500:]).max() < 1e-12
    assert np.abs(moved - both).max() > 1e-3  # and they do move, as one


def test_ids_not_the_input_order_decide_the_result():
    pts, nrm = clumped_sheet(3000, seed=4)
    ref = spread(pts, nrm, 2)
    perm = np.random.default_rng(0).permutation(len(pts))
    got = spread(pts[perm], nrm[perm], 2, ids=perm)
    np.testing.assert_array_equal(got, ref[perm])


def test_denoise_spreads_after_its_last_iteration():
    """The default's output is the last iteration's, spread: on a noisy plane pair its
    points sit further from their nearest neighbours than without the step, as far
    from the true surface."""
    cloud = synthetic.two_planes(6000, angle=150, noise=0.01, seed=2)
    on = denoise(cloud.points, Params(k=30, iterations=2))
    assert on.params.spread_iterations == 5
    off = denoise(cloud.points, Params(k=30, iterations=2, spread_iterations=0))
    assert np.median(nn_distance(on.positions)) > 1.05 * np.median(nn_distance(off.positions))
    err_on = np.abs(cloud.surface.distance(on.positions)).mean()
    err_off = np.abs(cloud.surface.distance(off.positions)).mean()
    assert err_on <= 1.05 * err_off
    np.testing.assert_array_equal(on.normals, off.normals)


def test_moves_made_a_chunk_at_a_time_are_the_same(monkeypatch):
    import mrpca.core.spread as S

    pts, nrm = clumped_sheet(3000, seed=5)
    ref = spread(pts, nrm, 2)
    monkeypatch.setattr(S, "CHUNK", 7)
    np.testing.assert_array_equal(spread(pts, nrm, 2), ref)
