"""The two sides of a thin part (mrpca.core.sides, docs/algorithm.md step 15): a slab a
few noise widths thick comes out as two sheets, not one plane through its middle; one
noisy sheet is not split; the paper's neighbourhoods stay available. A slab is a flat
cloud without needles, where 'auto' leaves the test off: these tests turn it on."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from mrpca.core import Params, denoise
from mrpca.core.mrpca import CloudFrame, iterate
from mrpca.core.sides import SIDE_GATE, SIDE_WIDTH, side_members, two_sheets

SIGMA = 0.01
ON = Params(side_gate=SIDE_GATE)


def slab(n: int, thickness: float, seed: int = 0) -> np.ndarray:
    """A unit square's two faces ``thickness`` apart, noise SIGMA along their normal."""
    rng = np.random.default_rng(seed)
    side = np.where(rng.random(n) < 0.5, -0.5, 0.5)
    return np.c_[rng.random((n, 2)), side * thickness + SIGMA * rng.standard_normal(n)]


def off_the_faces(points: np.ndarray, thickness: float) -> np.ndarray:
    """Each point's distance to the nearer face, away from the square's rim."""
    inner = np.abs(points[:, :2] - 0.5).max(axis=1) < 0.4
    z = points[inner, 2]
    return np.minimum(np.abs(z - thickness / 2), np.abs(z + thickness / 2))


@cache
def slab_runs(thickness_sigmas: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = thickness_sigmas * SIGMA
    pts = slab(3_000, t)
    return (pts, denoise(pts, ON).positions, denoise(pts, Params(side_gate=0.0)).positions)


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a * a)))


def test_a_slab_three_noise_widths_thick_keeps_both_faces():
    t = 3 * SIGMA
    pts, sides, one_plane = slab_runs(3.0)
    # without the step the K nearest straddle both faces and every point is pulled to
    # the middle, further off the surface than the noise left it
    assert rms(off_the_faces(one_plane, t)) > rms(off_the_faces(pts, t))
    assert np.abs(one_plane[:, 2]).mean() < 0.2 * t / 2
    # with it each face is fitted on its own: a tenth of the noise left, the thickness kept
    assert rms(off_the_faces(sides, t)) < 0.15 * SIGMA
    inner = np.abs(sides[:, :2] - 0.5).max(axis=1) < 0.4
    assert np.abs(sides[inner, 2]).mean() == pytest.approx(t / 2, rel=0.1)


def test_faces_closer_than_the_noise_can_tell_apart_are_left_as_without_the_step():
    """Two noise widths apart the heights are one hump, not two: nothing to separate,
    and the step must not make it worse."""
    t = 2 * SIGMA
    _, sides, one_plane = slab_runs(2.0)
    assert rms(off_the_faces(sides, t)) <= 1.02 * rms(off_the_faces(one_plane, t))


@pytest.mark.parametrize("k, most", [("auto", 0.005), (50, 0.04), (16, 0.3)])
def test_one_noisy_sheet_is_rarely_split(k, most):
    """The first iteration on a plane with Gaussian noise: with many members its
    heights' best split is about 2.7 pooled deviations apart, under the gate of 3, so
    every neighbourhood stays the K nearest at the K the default picks here (165); with
    few members chance passes the gate more often (48 at K = 16: a fifth of them,
    docs/algorithm.md step 15)."""
    pts = slab(20_000, 0.0, seed=2)
    frame = CloudFrame.of(pts, Params())
    params = frame.resolve(ON)
    res = iterate(pts, pts, None, frame.lam, params if k == "auto" else params.replace(k=k))
    assert res.n_one_side <= most * res.n_solved


def test_a_crease_and_a_cap_are_not_two_sheets():
    """Heights that split in two but over different patches of the plane (the strip
    along a crease against the faces beyond it; a cap's middle against its rim) do not
    fire, however far apart the groups' means are."""
    u = np.linspace(-1, 1, 31)
    x, y = np.meshgrid(u, u)
    x, y = x.ravel(), y.ravel()
    shapes = {"crease": np.c_[x, y, 0.3 * np.abs(x)], "cap": np.c_[x, y, -0.3 * (x * x + y * y)]}
    for name, pts in shapes.items():
        order = np.argsort(x * x + y * y)  # nearest the middle first, the middle itself
        fire, _ = two_sheets(pts, order[None, :], gate=3.0)
        assert not fire[0], name
    two = np.r_[np.c_[x, y, np.zeros_like(x)], np.c_[x, y, np.full_like(x, 0.05)]]
    order = np.argsort(two[:, 0] ** 2 + two[:, 1] ** 2, kind="stable")
    fire, same = two_sheets(two, order[None, :], gate=3.0)
    assert fire[0] and same[0].sum() == len(x)


def test_the_neighbourhood_is_the_k_nearest_of_the_centres_side_in_order():
    rng = np.random.default_rng(1)
    xy = rng.random((600, 2))
    pts = np.c_[xy, np.where(np.arange(600) % 2, 0.05, 0.0) + 1e-3 * rng.standard_normal(600)]
    d = np.linalg.norm(pts[:, :2] - pts[0, :2], axis=1)
    near = np.argsort(d, kind="stable")[:SIDE_WIDTH * 20][None, :]
    got, kept = side_members(pts, near, 20, gate=3.0)
    assert kept == 1 and got[0, 0] == 0
    want = [j for j in near[0] if j % 2 == 0][:20]  # the centre's (even) sheet, nearest first
    assert got[0].tolist() == want


def test_off_is_the_k_nearest():
    """side_gate=0: the neighbourhoods of Algorithm 2 (and of the paper presets); 'auto'
    on a slab (no needles: no thin parts to the noise estimate) is off too."""
    assert Params.paper().side_gate == 0 and Params.faithful().side_gate == 0
    assert Params.faithful().is_faithful and not Params().is_faithful
    pts = slab(10_000, 3 * SIGMA)
    frame = CloudFrame.of(pts, Params())
    assert frame.resolve(Params()).side_gate == 0
    on = iterate(pts, pts, None, frame.lam, frame.resolve(ON))
    off = iterate(pts, pts, None, frame.lam, frame.resolve(Params(side_gate=0.0)))
    assert on.n_one_side > 0.3 * on.n_solved and off.n_one_side == 0
    assert not np.array_equal(on.positions, off.positions)


def test_a_tile_that_cannot_hold_the_3k_nearest_is_refused_not_answered_from_fewer():
    """A tile and its halo with fewer points than the test reads (3K, capped at the
    whole cloud's count) would choose its neighbourhoods from fewer points than the
    untiled run: iterate() says how many it needs (the tiled stage widens the halo)
    instead of returning a result that differs."""
    from mrpca.core.errors import TooFewPoints

    pts = slab(1_000, 3 * SIGMA)
    frame = CloudFrame.of(pts, Params())
    params = frame.resolve(ON).replace(k=30)
    part = pts[:60]
    with pytest.raises(TooFewPoints, match="hold 60 points, fewer than the 90 nearest") as e:
        iterate(part, part, None, frame.lam, params, n_total=len(pts))
    assert (e.value.needed, e.value.held) == (90, 60)
    # the whole cloud of 60 points: 60 is all there is, the same as untiled
    assert iterate(part, part, None, frame.lam, params).positions.shape == part.shape


def test_the_radius_a_tiled_halo_must_hold_is_the_3k_th_neighbours():
    """iterate() reports, per centre, the ball its neighbourhood was chosen from: with
    the test on, the 3K-th nearest's distance, bit for bit as a 3K query gives it, also
    where the crease step's wider query supplies the members."""
    from mrpca.core.knn import KnnIndex

    pts = slab(2_000, 3 * SIGMA)
    frame = CloudFrame.of(pts, Params())
    params = frame.resolve(ON).replace(k=20)
    want = KnnIndex(pts).query(60).radius
    plain = iterate(pts, pts, None, frame.lam, params)
    np.testing.assert_array_equal(plain.radius, want)
    wide = iterate(pts, pts, plain.normals, frame.lam,
                   params.replace(iterations=2, crease_k=100), iteration=2)
    np.testing.assert_array_equal(wide.radius, want)
    assert wide.crease_radius is not None
