"""The open-boundary step (mrpca.core.boundary): where a surface ends, points that noise
carried past its edge are put back on it, and nothing else moves."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, boundary, denoise, synthetic
from mrpca.core.boundary import boundary_shift
from mrpca.core.rpca import numba_available

SIGMA = 0.1


def _neighbourhoods(kind: str, n: int = 64, k: int = 120, seed: int = 0,
                    past: tuple[float, float] = (-3.0, 3.0)):
    """Neighbourhoods in the plane z = 0 (plus noise), centre first, as a solver would
    hand them over: columns Y relative to the centre, estimates L on the plane, normals.

    kind: 'edge' (the surface is x <= 0, blurred in-plane by SIGMA, centres at x = c,
    c in ``past`` x SIGMA), 'interior' (a full disk), 'strip' (0.1 <= x <= 0.4 of a
    disk of radius 1, the centre a sigma beside it: a thin part seen flat) or 'fold'
    (x <= 0 in the plane and, past x = 0, the surface turns down by 90 degrees)."""
    rng = np.random.default_rng(seed)
    Y = np.empty((n, k, 3))
    truth_edge = np.empty(n)
    for b in range(n):
        pts = []
        c = rng.uniform(past[0] * SIGMA, past[1] * SIGMA) if kind == "edge" else 0.0
        while len(pts) < k - 1:
            q = rng.uniform(-1, 1, 2)
            if q @ q > 1:
                continue
            x, y = q
            if kind == "edge" and x + c > 0:
                continue
            if kind == "strip" and not 0.1 <= x <= 0.4:
                continue
            p = np.array([x, y, 0.0])
            if kind == "fold" and x > 0:
                p = np.array([0.0, y, -x])
            pts.append(p + rng.normal(0, SIGMA, 3) * ((1, 1, 1) if kind != "fold" else 1))
        P = np.vstack([[0.0, 0.0, rng.normal(0, SIGMA)], pts])
        Y[b] = P - P[0]
        truth_edge[b] = -c                      # the edge's x relative to the centre
    L = Y.copy()
    L[..., 2] = Y[:, :1, 2]                     # the plane through the centre, z = const
    normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    return Y, L, normal, truth_edge


def test_a_centre_past_an_open_edge_is_moved_back_onto_it():
    Y, L, normal, edge = _neighbourhoods("edge")
    shift = boundary_shift(Y, L, normal, SIGMA)
    assert np.abs(shift[:, 2]).max() == 0.0           # in the plane
    # across the edge (the direction is the centroid's, off by its sampling noise)
    assert (np.abs(shift[:, 1]) <= 0.2 * np.abs(shift[:, 0])).all()
    moved_to = shift[:, 0]                            # the centre sits at x = 0
    past = edge < -2 * SIGMA                          # the centre is past the edge
    inside = edge > 2 * SIGMA
    # moved back to the edge (from 2-3 sigma past it to within half a sigma on average;
    # the centroid's direction is off by its sampling noise, which reads as a little
    # extra blur), and nothing inside moves
    err = moved_to[past] - edge[past]
    assert np.abs(err).mean() < 0.5 * SIGMA and np.abs(err).max() < SIGMA, err / SIGMA
    assert np.abs(moved_to[inside]).max() == 0.0


def test_no_point_is_moved_further_than_noise_carries_one():
    """A centre 5-7 sigma past the edge (not noise: the edge's own point, or an
    outlier) is moved by at most MAX_OVERSHOOT sigmas."""
    Y, L, normal, edge = _neighbourhoods("edge", n=16, past=(5.0, 7.0))
    moved = np.linalg.norm(boundary_shift(Y, L, normal, SIGMA), axis=1)
    cap = boundary.MAX_OVERSHOOT * SIGMA
    assert (moved > 0).sum() >= len(moved) // 2  # the edge is seen, the centres moved
    assert moved[moved > 0] == pytest.approx(cap)  # each by the cap, not 5-7 sigma


def test_a_sparse_neighbourhood_is_left_alone():
    """Columns many noise widths apart (8 in the disk: the edge's expected gap to the
    nearest column is 2 sigma) cannot tell a centre carried past the edge from the
    outermost point: nothing moves. 16 columns (1 sigma) still place the edge."""
    Y, L, normal, _ = _neighbourhoods("edge", k=8, past=(2.0, 3.0))
    assert not boundary_shift(Y, L, normal, SIGMA).any()
    Y, L, normal, _ = _neighbourhoods("edge", k=17, past=(2.0, 3.0))
    assert boundary_shift(Y, L, normal, SIGMA).any()


def test_a_cloud_of_a_few_hundred_points_keeps_its_rim():
    """200 points on a unit square, noise 1% along z: the spacing (0.07) is seven noise
    widths, so the step has no say; it had moved rim points in-plane by up to 0.05 (0.45
    of the square with 4 points)."""
    rng = np.random.default_rng(0)
    for n in (4, 10, 50, 200):
        pts = np.c_[rng.uniform(0, 1, (n, 2)), rng.normal(0, 0.01, n)]
        got = denoise(pts, Params())
        assert got.params.boundary_blur > 0
        assert np.abs(got.positions[:, :2] - pts[:, :2]).max() < 0.005, n


@pytest.mark.parametrize("kind", ["interior", "strip", "fold"])
def test_no_boundary_no_move(kind):
    """A full disk has no boundary; a strip narrower than the disk (a thin part) and a
    crease (the surface goes on, off the plane) are not open boundaries."""
    Y, L, normal, _ = _neighbourhoods(kind)
    assert np.abs(boundary_shift(Y, L, normal, SIGMA)).max() == 0.0


def test_zero_sigma_turns_the_step_off():
    Y, L, normal, _ = _neighbourhoods("edge", n=8)
    assert not boundary_shift(Y, L, normal, 0.0).any()


def test_a_neighbourhood_without_a_plane_has_no_boundary():
    """The solver scores a needle or a cluster of copies with fit = inf."""
    Y, L, normal, edge = _neighbourhoods("edge", n=16)
    fit = np.zeros(len(Y))
    assert boundary_shift(Y, L, normal, SIGMA, fit).any()
    fit[:] = np.inf
    assert not boundary_shift(Y, L, normal, SIGMA, fit).any()


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
@pytest.mark.parametrize("kind, k, past", [
    ("edge", 120, (-3.0, 3.0)), ("interior", 120, None), ("strip", 120, None),
    ("fold", 120, None), ("edge", 120, (5.0, 7.0)), ("edge", 12, (2.0, 3.0))])
def test_compiled_step_equals_numpy(kind, k, past):
    from mrpca.core.boundary_numba import shift_numba

    Y, L, normal, _ = _neighbourhoods(kind, n=48, k=k, seed=3, past=past or (-3.0, 3.0))
    n, k, _ = Y.shape
    # the compiled kernel reads columns by index: lay the neighbourhoods out as points
    points = Y.reshape(-1, 3)
    idx = np.arange(n * k).reshape(n, k)
    c = idx[:, 0].copy()
    a = boundary_shift(Y, L, normal, SIGMA)
    b = shift_numba(points, c, idx, L.copy(), normal, SIGMA, np.zeros(n))
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-12)


@pytest.mark.skipif(not numba_available(), reason="numba is not installed")
def test_engines_agree_with_the_step_on():
    """Both engines denoise a cloud with open edges and a crease to the same points (the
    crease step off: its per-point decisions can tip on the engines' rounding, which
    tests/test_engines_agree.py bounds)."""
    cloud = synthetic.two_planes(4000, 150.0, noise=0.01, noise_kind="isotropic", seed=2)
    a, b = (denoise(cloud.points, Params(engine=e, iterations=3, crease_k=0))
            for e in ("numpy", "numba"))
    assert a.params.boundary_blur > 0
    assert np.abs(a.positions - b.positions).max() <= 1e-9 * cloud.d_bb


def _strips(cloud, sigma):
    t, q = cloud.clean[:, 1], np.abs(cloud.clean[:, 0]) / np.cos(np.radians(15))
    near = (t < 3 * sigma) | (t > 1 - 3 * sigma) | (q > 1 - 3 * sigma)
    return near


@pytest.fixture(scope="module")
def iso_planes():
    # 10K points (K 194): the conclusions of the 20K benchmark row (3.08 -> 0.81 near the
    # edges, 0.63 inside; here 2.96 -> 0.93 and 0.70) at a third of the time
    cloud = synthetic.two_planes(10000, 150.0, noise=0.01, noise_kind="isotropic", seed=0)
    on = denoise(cloud.points, Params())
    off = denoise(cloud.points, Params(boundary_blur=0))
    return cloud, on, off


def test_isotropic_noise_at_open_edges_is_pulled_back(iso_planes):
    """Two squares at 150 deg, isotropic noise 1% of d_bb: within 3 sigma of the outer
    edges the step cuts the RMSE to the true surface at least 2x (measured 2.96 -> 0.93
    x 1e-3 d_bb) and leaves the rest of the cloud as it was (0.70)."""
    cloud, on, off = iso_planes
    near = _strips(cloud, 0.01 * cloud.d_bb)
    d_on = cloud.surface.distance(on.positions)
    d_off = cloud.surface.distance(off.positions)
    rms = lambda d: float(np.sqrt((d * d).mean()))  # noqa: E731
    assert rms(d_on[near]) < 0.5 * rms(d_off[near]), (rms(d_on[near]), rms(d_off[near]))
    assert rms(d_on[~near]) <= 1.02 * rms(d_off[~near]), (rms(d_on[~near]), rms(d_off[~near]))
    assert on.params.boundary_blur == pytest.approx(0.01 * cloud.d_bb, rel=0.2)


def test_the_step_moves_points_in_their_plane_only(iso_planes):
    """The move is along the surface: the interior's positions are the same to within
    a tenth of the noise, and no point is moved more than 5 sigma."""
    cloud, on, off = iso_planes
    sigma = 0.01 * cloud.d_bb
    moved = np.linalg.norm(on.positions - off.positions, axis=1)
    near = _strips(cloud, sigma)
    assert np.percentile(moved[~near], 99) < 0.1 * sigma
    assert moved.max() < 5 * sigma


def test_the_faithful_preset_has_no_boundary_step():
    assert Params.faithful().boundary_blur == 0.0
    assert Params.table1("fandisk").boundary_blur == 0.0
    assert Params().boundary_blur == "auto"


def test_the_likelihood_table_is_the_integral_it_names():
    """log Z(e, sigma) = log int_{-1}^{1} sqrt(1 - s^2) Phi((e - s) / sigma) ds, tabulated
    once per process from Phi at the distinct values of e - s: the same bits as the
    midpoint rule over the whole (e, s) grid (checked on three columns), and the integral
    itself to the rule's accuracy (the square root at the ends limits it to about 1e-5)."""
    from scipy import integrate, special

    table = boundary.log_z_table()
    cells = 2000
    s = -1.0 + (np.arange(cells) + 0.5) * (2.0 / cells)
    chord = np.sqrt(1.0 - s * s) * (2.0 / cells)
    for j in (0, 35, len(boundary._SIG) - 1):
        z = np.exp(boundary._log_phi((boundary._E[:, None] - s[None, :]) / boundary._SIG[j]))
        np.testing.assert_array_equal(table[:, j], np.log((z * chord).sum(-1)))
    for i, j in ((250, 35), (500, 50), (900, 10)):
        e, sig = boundary._E[i], boundary._SIG[j]
        exact, _ = integrate.quad(lambda t, e=e, sig=sig: np.sqrt(1 - t * t)
                                  * special.ndtr((e - t) / sig), -1, 1, points=[e], limit=200)
        assert table[i, j] == pytest.approx(np.log(exact), abs=5e-5)  # measured: 2e-6-9e-6
