"""Normal orientation: 'up', 'viewpoint' and Hoppe's MST propagation give every normal a
consistent sign (outward on a sphere, upward on a roof), without a loop over points."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.core.errors import InvalidInput, InvalidParameters
from mrpca.core.orient import orient_normals


def _scrambled(normals: np.ndarray, seed: int = 0) -> np.ndarray:
    signs = np.random.default_rng(seed).choice([-1.0, 1.0], size=len(normals))
    return normals * signs[:, None]


def test_mst_orients_a_sphere_outward():
    s = synthetic.sphere(5000, noise=0.0, seed=1)
    out = orient_normals(s.points, _scrambled(s.normals), "mst")
    assert (np.einsum("ij,ij->i", out, s.points) > 0).all()
    np.testing.assert_array_equal(np.abs(out), np.abs(s.normals))


def test_mst_orients_both_roof_planes_upward():
    roof = synthetic.two_planes(6000, angle=150, noise=0.0, seed=2)
    out = orient_normals(roof.points, _scrambled(roof.normals, 3), "mst")
    assert (out[:, 2] > 0).all()


def test_mst_orients_estimated_normals_of_a_noisy_sphere():
    s = synthetic.sphere(4000, noise=0.005, seed=4)
    res = denoise(s.points, Params(k=20, iterations=1))
    out = orient_normals(res.positions, _scrambled(res.normals, 5), "mst")
    assert (np.einsum("ij,ij->i", out, res.positions) > 0).mean() == 1.0


def test_mst_seeds_every_component_at_its_top_facing_up():
    # two far-apart spheres: two components of the kNN graph, each oriented on its own
    a, b = synthetic.sphere(1500, noise=0.0, seed=6), synthetic.sphere(1500, noise=0.0, seed=7)
    pts = np.vstack([a.points, b.points + [10.0, 0, 0]])
    nrm = _scrambled(np.vstack([a.normals, b.normals]), 8)
    out = orient_normals(pts, nrm, "mst", k=8)
    centre = np.repeat([[0.0, 0, 0], [10.0, 0, 0]], 1500, axis=0)
    assert (np.einsum("ij,ij->i", out, pts - centre) > 0).all()


def test_up_makes_every_nz_non_negative():
    n = _scrambled(synthetic.sphere(500, noise=0.0).normals)
    out = orient_normals(np.zeros_like(n), n, "up")
    assert (out[:, 2] >= 0).all() and np.array_equal(np.abs(out), np.abs(n))


def test_viewpoint_points_normals_at_the_scanner():
    s = synthetic.sphere(800, noise=0.0, seed=9)
    inside = orient_normals(s.points, _scrambled(s.normals), "viewpoint", viewpoint=(0, 0, 0))
    assert (np.einsum("ij,ij->i", inside, s.points) < 0).all()


def test_none_returns_the_normals_unchanged():
    n = _scrambled(synthetic.sphere(100, noise=0.0).normals)
    np.testing.assert_array_equal(orient_normals(np.zeros_like(n), n, "none"), n)


def test_input_keeps_the_sides_of_the_given_normals():
    s = synthetic.sphere(600, noise=0.0, seed=4)
    ref = -s.normals  # inward: a side no geometric rule would pick
    ref[:5] = 0.0     # a point without a normal of its own keeps its sign
    ref[5:10] = np.nan
    n = _scrambled(s.normals, 2)
    out = orient_normals(s.points, n, "input", reference=ref)
    assert np.array_equal(np.abs(out), np.abs(n))
    assert (np.einsum("ij,ij->i", out[10:], s.points[10:]) < 0).all()
    np.testing.assert_array_equal(out[:10], n[:10])


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(method="sideways"), InvalidParameters, "one of none, up, viewpoint, mst, input"),
    (dict(method="input"), InvalidParameters, "needs the input's own normals"),
    (dict(method="input", reference=np.zeros((3, 3))), InvalidInput, "must be"),
    (dict(method="viewpoint"), InvalidParameters, "needs a viewpoint"),
    (dict(method="viewpoint", viewpoint=(0, np.nan, 0)), InvalidParameters, "finite"),
    (dict(method="mst", k=0), InvalidParameters, "k must be"),
])
def test_bad_orientation_arguments_are_rejected(kwargs, error, match):
    n = synthetic.sphere(50, noise=0.0).normals
    with pytest.raises(error, match=match):
        orient_normals(n, n, **kwargs)


def test_mismatched_shapes_are_invalid_input():
    with pytest.raises(InvalidInput, match="both be"):
        orient_normals(np.zeros((5, 3)), np.zeros((4, 3)), "up")


def test_the_method_is_a_word_in_any_case_as_everywhere_else():
    # found by a user test: Params and the CLI took 'UP', orient_normals refused it
    rng = np.random.default_rng(0)
    n = rng.normal(size=(50, 3))
    np.testing.assert_array_equal(orient_normals(np.zeros((50, 3)), n, "UP"),
                                  orient_normals(np.zeros((50, 3)), n, "up"))
