"""The spreading step (mrpca.core.spread): it evens out clumps within the surface, moves
nothing off it, leaves open rims and creases where they are, and its reach is all a
point's result depends on (what lets a tile compute it with a halo)."""

from __future__ import annotations

import numpy as np
from mrpca.core import Params, denoise, synthetic
from mrpca.core.knn import KnnIndex
from mrpca.core.spread import spread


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
    got = spread(pts, nrm, 3).positions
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
    np.testing.assert_array_equal(spread(pts, nrm, 0).positions, pts)
    assert Params.faithful().spread_iterations == 0
    assert Params().spread_iterations > 0


def test_an_open_rim_is_not_pushed_outward():
    # an even grid: nothing to spread inside, and the rim, whose neighbours all lie on
    # one side, must not be pushed off the sheet
    g = np.linspace(0, 1, 60)
    xy = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    pts = np.column_stack([xy, np.zeros(len(xy))])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    got = spread(pts, nrm, 5).positions
    assert got[:, :2].min() >= -1e-12 and got[:, :2].max() <= 1 + 1e-12


def test_points_next_to_a_crease_or_a_rim_stay_on_the_surface():
    cloud = synthetic.two_planes(8000, angle=120, noise=0.0, seed=1)
    pts, nrm = cloud.clean, cloud.normals  # points exactly on the faces
    spacing = np.median(nn_distance(pts))
    got = spread(pts, nrm, 5).positions
    moved = np.linalg.norm(got - pts, axis=1)
    assert np.median(moved) > 0.05 * spacing  # random sampling has clumps to spread
    # every move is along the point's own face, none past the crease onto the other
    # face's plane, nor past the squares' rims
    np.testing.assert_allclose(((got - pts) * nrm).sum(axis=1), 0.0, atol=1e-12)
    assert np.abs(cloud.surface.distance(got)).max() < 1e-3 * spacing
    # where a point's neighbours straddle the crease (normals 60 deg apart) the step
    # fades to almost nothing
    first = spread(pts, nrm, 1).positions
    dots = np.abs((nrm[KnnIndex(pts).query(11).idx] * nrm[:, None]).sum(axis=2)).min(axis=1)
    straddling = dots < np.cos(np.deg2rad(30))
    assert straddling.sum() > 50
    assert np.linalg.norm(first - pts, axis=1)[straddling].max() < 1e-3 * spacing


def test_a_target_depends_only_on_points_within_its_reach():
    """Drop every point further from all targets than their reach: the targets' results
    are the same bits (what a tile with that halo computes), but not with a halo cut
    shorter than the reach."""
    pts, nrm = clumped_sheet(6000, seed=3)
    ids = np.arange(len(pts))
    targets = np.flatnonzero((np.abs(pts[:, :2] - 0.5) < 0.1).all(axis=1))
    full = spread(pts, nrm, 3, ids=ids, targets=targets)
    reach = float(full.reach.max())
    assert reach > 0
    d = np.abs(pts[:, :2] - 0.5).max(axis=1)
    keep = np.flatnonzero(d <= 0.1 + reach)
    t_in = np.searchsorted(keep, targets)
    part = spread(pts[keep], nrm[keep], 3, ids=ids[keep], targets=t_in)
    np.testing.assert_array_equal(part.positions[t_in], full.positions[targets])
    short = np.flatnonzero(d <= 0.1 + 0.2 * reach)
    t_short = np.searchsorted(short, targets)
    cut = spread(pts[short], nrm[short], 3, ids=ids[short], targets=t_short)
    assert not np.array_equal(cut.positions[t_short], full.positions[targets])


def test_ids_not_the_input_order_decide_the_result():
    pts, nrm = clumped_sheet(3000, seed=4)
    ref = spread(pts, nrm, 2).positions
    perm = np.random.default_rng(0).permutation(len(pts))
    got = spread(pts[perm], nrm[perm], 2, ids=perm).positions
    np.testing.assert_array_equal(got, ref[perm])


def test_denoise_spreads_after_its_last_iteration():
    """The default's output is the last iteration's, spread: on a noisy plane pair its
    points sit further from their nearest neighbours than without the step, as far
    from the true surface."""
    cloud = synthetic.two_planes(6000, angle=150, noise=0.01, seed=2)
    on = denoise(cloud.points, Params(k=30, iterations=2))
    off = denoise(cloud.points, Params(k=30, iterations=2, spread_iterations=0))
    assert np.median(nn_distance(on.positions)) > 1.05 * np.median(nn_distance(off.positions))
    err_on = np.abs(cloud.surface.distance(on.positions)).mean()
    err_off = np.abs(cloud.surface.distance(off.positions)).mean()
    assert err_on <= 1.05 * err_off
    np.testing.assert_array_equal(on.normals, off.normals)


def test_moves_made_a_chunk_at_a_time_are_the_same(monkeypatch):
    import mrpca.core.spread as S

    pts, nrm = clumped_sheet(3000, seed=5)
    ref = spread(pts, nrm, 2).positions
    monkeypatch.setattr(S, "CHUNK", 7)
    np.testing.assert_array_equal(spread(pts, nrm, 2).positions, ref)
