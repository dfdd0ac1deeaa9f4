"""The crease step (mrpca.core.crease): a point whose neighbourhood holds two flat faces
goes onto the nearer face, not onto their blend; nothing happens on one face or at a
corner, and the default turns it on for flat-face clouds only."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, crease, denoise, metrics, synthetic
from mrpca.core import mrpca as mrpca_module
from mrpca.core.crease import crease_models, crease_project

BEND = np.radians(30.0)  # two planes at 150 degrees


def _roof(k: int = 64, seed: int = 0):
    """k points of a noise-free roof around the crease (the y axis), with their normals:
    z = 0 for x < 0, z = tan(30 deg) x for x > 0."""
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-1, 1, (2, k))
    z = np.where(x > 0, np.tan(BEND) * x, 0.0)
    up = np.array([0.0, 0.0, 1.0])
    tilted = np.array([-np.sin(BEND), 0.0, np.cos(BEND)])
    normals = np.where((x > 0)[:, None], tilted, up)
    return np.stack([x, y, z], axis=1), normals


def _distance_to_roof(p: np.ndarray) -> np.ndarray:
    """Distance to the roof: the nearer of its two half-planes."""
    n_b = np.array([-np.sin(BEND), 0.0, np.cos(BEND)])
    d_a = np.hypot(np.maximum(p[:, 0], 0.0), p[:, 2])            # half-plane x <= 0
    along = p @ np.array([np.cos(BEND), 0.0, np.sin(BEND)])        # in-plane, off the line
    d_b = np.where(along >= 0, np.abs(p @ n_b), np.hypot(along, p @ n_b))
    return np.minimum(d_a, d_b)


def test_a_rounded_point_at_a_crease_goes_back_onto_a_face():
    X, N = _roof()
    # where a one-plane fit puts a point at the crease: below both faces, on their blend
    centres = np.array([[0.02, 0.1, -0.03], [-0.05, -0.2, -0.02], [0.08, 0.3, 0.0]])
    m = crease_models(np.repeat(X[None], 3, 0), np.repeat(N[None], 3, 0),
                      np.tile(N[np.argmax(X[:, 0])], (3, 1)))
    assert m.rows.tolist() == [0, 1, 2]
    out = crease_project(centres, m)
    assert _distance_to_roof(out).max() <= 1e-9
    assert _distance_to_roof(centres).min() > 0.01
    # the nearer face: a point on the flat side stays on the flat side
    assert out[1, 0] <= 1e-9 and out[1, 2] == pytest.approx(0.0, abs=1e-9)


def test_one_face_or_a_corner_is_left_alone():
    X, N = _roof()
    flat = np.tile([0.0, 0.0, 1.0], (len(X), 1))
    m = crease_models(X[None] * [1, 1, 0], flat[None], flat[:1])
    assert len(m.rows) == 0, "one face: no neighbour's normal differs"
    # a cube's corner: three faces, and two planes are the wrong model there
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 1, (2, 90))
    face = np.repeat(np.arange(3), 30)
    P = np.zeros((90, 3))
    for f in range(3):
        sel = face == f
        axes = [a for a in range(3) if a != f]
        P[sel, axes[0]], P[sel, axes[1]] = u[sel], v[sel]
    Nc = np.eye(3)[face]
    m = crease_models(P[None], Nc[None], Nc[:1])
    assert len(m.rows) == 0, "a corner must not get a two-face model"


def test_a_smooth_bend_is_left_alone(monkeypatch):
    """A 30 deg arc of a cylinder: two planes fit it well enough for the other gates, but
    its normals spread over the arc instead of jumping from one face's to the other's."""
    rng = np.random.default_rng(0)
    a, y = np.radians(rng.uniform(-15, 15, 128)), rng.uniform(-0.5, 0.5, 128)
    P = np.stack([np.sin(a), y, np.cos(a)], axis=1)
    N = P * [1.0, 0.0, 1.0]
    assert len(crease_models(P[None], N[None], np.array([[0.0, 0.0, 1.0]])).rows) == 0
    monkeypatch.setattr(crease, "MAX_BETWEEN_SHARE", 1.0)
    assert len(crease_models(P[None], N[None], np.array([[0.0, 0.0, 1.0]])).rows) == 1, \
        "without the jump gate two planes model the bend"


def test_the_default_sharpens_a_crease_and_costs_the_faces_nothing():
    """8K points of two planes at 150 deg, noise along the normals 0.5% of d_bb. Measured:
    edge RMSE (within 2 sigma of the crease) 1.00 -> 0.50 x 1e-3 d_bb, RMSE 0.472 -> 0.438
    (with fits of K/2 instead of 2K: 0.66 and 0.445)."""
    cloud = synthetic.two_planes(8000, 150.0, noise=0.005, seed=3)
    near = synthetic.crease_distance(cloud.clean, cloud.creases) <= 2 * cloud.sigma
    on = denoise(cloud.points, Params())
    off = denoise(cloud.points, Params(crease_k=0))
    assert on.params.crease_k == 2 * on.params.k and off.params.crease_k == 0
    d_on, d_off = (cloud.surface.distance(r.positions) for r in (on, off))
    assert metrics.rmse(d_on[near]) <= 0.6 * metrics.rmse(d_off[near])
    assert metrics.rmse(d_on) <= metrics.rmse(d_off)
    assert metrics.rmse(d_on[~near]) <= 1.01 * metrics.rmse(d_off[~near])


@pytest.mark.parametrize("crease_k", [16, 40])  # within K (its prefix) and wider (a query)
def test_the_step_gives_the_same_bits_whatever_its_pieces(monkeypatch, crease_k):
    """The fits run in pieces of CREASE_CHUNK members, and the wide query (crease_k > K,
    whose first K members are the K-neighbourhoods) in the iteration's chunks of rows;
    each row's neighbours and fit are its own, however the rows are cut."""
    pts = synthetic.two_planes(3000, 150.0, noise=0.005, seed=2).points
    params = Params(k=20, iterations=3, crease_k=crease_k)
    whole = denoise(pts, params)
    assert not np.array_equal(whole.positions, denoise(pts, params.replace(crease_k=0))
                              .positions), "the step moved nothing here"
    monkeypatch.setattr(mrpca_module, "CREASE_CHUNK", 7 * crease_k)
    np.testing.assert_array_equal(denoise(pts, params).positions, whole.positions)
    iterate = mrpca_module.iterate
    monkeypatch.setattr(mrpca_module, "iterate",
                        lambda *a, **kw: iterate(*a, **{**kw, "chunk": 37}))
    cut = denoise(pts, params)
    np.testing.assert_array_equal(cut.positions, whole.positions)
    np.testing.assert_array_equal(cut.normals, whole.normals)


def test_curved_clouds_and_the_faithful_preset_do_without_it():
    sphere = synthetic.sphere(3000, noise=0.01, seed=0).points
    assert denoise(sphere, Params(iterations=1)).params.crease_k == 0
    roof = synthetic.two_planes(3000, 150.0, noise=0.01, seed=0).points
    assert denoise(roof, Params.faithful(iterations=1)).params.crease_k == 0
    assert denoise(roof, Params(iterations=1)).params.crease_k > 0


def test_a_face_of_one_or_two_members_keeps_the_plane_it_had():
    """Two points make no plane: a group the alternating fits leave that small keeps its
    previous plane rather than a normal made of rounding."""
    X, N = _roof()
    mem = crease._Members(X[None])
    lab = (X[:, 0] > 0)[None]
    lab[0, np.flatnonzero(~lab[0])[2:]] = True  # all but two members on the first face
    before = (np.array([[0.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1.0]]))
    (ca, na), (cb, nb) = mem.fit_groups(lab, before, before)
    np.testing.assert_array_equal(cb, before[0])
    np.testing.assert_array_equal(nb, before[1])
    # the first group's plane is its own least-squares plane
    c, n, _ = mem.fit(mem.moments(lab.astype(float)))
    np.testing.assert_allclose(np.abs((na * n).sum()), 1.0, atol=1e-12)
    np.testing.assert_allclose(ca, c, atol=1e-12)


def test_a_crease_k_under_the_floor_turns_the_step_off():
    """The step needs MIN_MEMBERS members: a smaller crease_k, even one above K, leaves the
    points where the iteration put them and asks for no query (nor halo) beyond K."""
    from mrpca.core.mrpca import CloudFrame, iterate

    pts = synthetic.two_planes(2000, 150.0, noise=0.005, seed=1).points
    frame = CloudFrame.of(pts, Params(k=10))
    local = pts - pts.mean(axis=0)
    first = iterate(local, local, None, frame.lam, frame.resolve(Params(k=10, crease_k=0)),
                    iteration=1)
    runs = {}
    for kc in (0, crease.MIN_MEMBERS - 1):
        params = frame.resolve(Params(k=10, iterations=2, crease_k=kc))
        runs[kc] = iterate(first.positions, local, first.normals, frame.lam, params,
                           iteration=2)
    small = runs[crease.MIN_MEMBERS - 1]
    assert small.crease_radius is None
    np.testing.assert_array_equal(small.positions, runs[0].positions)


def _hand_made_neighbourhoods():
    """(X, normals, centre normals) of the cases above, each on its own: the roof seen
    from both faces, one face, a cube's corner, a smooth bend, the roof with all but two
    members' normals the tilted face's (the seeds' split leaves two members on the flat
    face; the fits, which go by the positions, find it again)."""
    X, N = _roof()
    cases = [(X, N, N[np.argmax(X[:, 0])]), (X, N, N[np.argmin(X[:, 0])]),
             (X * [1, 1, 0], np.tile([0.0, 0.0, 1.0], (len(X), 1)), np.array([0.0, 0, 1]))]
    rng = np.random.default_rng(1)
    u, v = rng.uniform(0, 1, (2, 90))
    face = np.repeat(np.arange(3), 30)
    P = np.zeros((90, 3))
    for f in range(3):
        axes = [a for a in range(3) if a != f]
        P[face == f, axes[0]], P[face == f, axes[1]] = u[face == f], v[face == f]
    cases.append((P[:64], np.eye(3)[face][:64], np.eye(3)[0]))
    a, y = np.radians(rng.uniform(-15, 15, 64)), rng.uniform(-0.5, 0.5, 64)
    arc = np.stack([np.sin(a), y, np.cos(a)], axis=1)
    cases.append((arc, arc * [1.0, 0.0, 1.0], np.array([0.0, 0.0, 1.0])))
    few = N.copy()
    few[np.flatnonzero(X[:, 0] <= 0)[2:]] = N[np.argmax(X[:, 0])]
    cases.append((X, few, few[0]))
    return [np.stack(c) for c in zip(*cases, strict=True)]


def _assert_same_models(a, b, x, tol):
    np.testing.assert_array_equal(a.rows, b.rows)
    for f in ("ca", "cb", "l0", "ua", "ub"):
        np.testing.assert_allclose(getattr(b, f), getattr(a, f), rtol=0, atol=tol)
    for f in ("na", "nb", "d"):  # a normal's sign is the eigensolver's: either will do
        dots = np.abs((getattr(a, f) * getattr(b, f)).sum(1))
        assert (1 - dots).max(initial=0.0) <= tol, f
    np.testing.assert_allclose(crease_project(x, b), crease_project(x, a), rtol=0, atol=tol)


def test_the_compiled_kernel_builds_the_numpy_models():
    """engine 'numba' runs the step's fits in a compiled kernel (9x faster on the
    neighbourhoods of a 20K-point noisy cube): the same rows accepted, the same planes,
    lines and projections, to rounding."""
    X, N, C = _hand_made_neighbourhoods()
    a, b = crease_models(X, N, C), crease_models(X, N, C, compiled=True)
    assert a.rows.tolist() == [0, 1, 5]  # the roofs; not a face, a corner or a bend
    _assert_same_models(a, b, X[a.rows, 5] + [0.0, 0.0, -0.03], 1e-12)
    N[0, 5] = np.nan  # a member whose normal is unknown: no candidate in either
    assert crease_models(X, N, C).rows.tolist() == [1, 5]
    assert crease_models(X, N, C, compiled=True).rows.tolist() == [1, 5]
    # the neighbourhoods of a noisy cube after two iterations, creases and corners
    from mrpca.core.knn import KnnIndex

    res = denoise(synthetic.cube(6000, noise=0.01, seed=2).points,
                  Params(k=20, iterations=2, crease_k=0, spread_iterations=0))
    idx = KnnIndex(res.positions).query(40).idx
    X, N = res.positions[idx], res.normals[idx]
    a, b = crease_models(X, N, res.normals), crease_models(X, N, res.normals, compiled=True)
    assert len(a.rows) > 100
    # a gate's threshold met to rounding could tip one row; none does on this cloud
    _assert_same_models(a, b, res.positions[a.rows], 1e-9)
