"""The faithful engine reproduces the paper's Algorithms 1 and 2 as the independent,
one-neighbourhood-at-a-time reference (tests/reference_mrpca.py) computes them."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from mrpca.core import CloudFrame, Params, denoise, iterate, synthetic
from reference_mrpca import bbox_diagonal, sign_free_gap
from reference_mrpca import mrpca as reference

ENGINES = ("numpy", "numba")

#: parameter sets: r >= 3 so that the normal weights of eq. (2) act; tau tiny and large
PARAM_SETS = {
    "paper-like": dict(k=20, iterations=3, rpca_iters=50, tol=1e-6, lambda0=1.0,
                       sigma_theta=15.0, tau=1e-6),
    "large-tau": dict(k=12, iterations=4, rpca_iters=100, tol=1e-12, lambda0=0.5,
                      sigma_theta=30.0, tau=100.0),
    "sharp-weights": dict(k=30, iterations=3, rpca_iters=20, tol=1e-6, lambda0=2.0,
                          sigma_theta=8.0, tau=0.1),
}

CLOUDS = {
    "planes": lambda: synthetic.two_planes(300, 150.0, noise=0.01, seed=1).points,
    "planes+outliers": lambda: synthetic.two_planes(300, 140.0, noise=0.01, outliers=0.05,
                                                    seed=2).points,
    "sphere": lambda: synthetic.sphere(300, noise=0.01, seed=3).points,
}


@cache
def _cloud(name: str) -> np.ndarray:
    pts = CLOUDS[name]()
    pts.setflags(write=False)
    return pts


@cache
def _reference(cloud: str, pset: str):
    return reference(_cloud(cloud), **PARAM_SETS[pset])


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("pset", PARAM_SETS)
@pytest.mark.parametrize("cloud", CLOUDS)
def test_faithful_engine_equals_the_reference(cloud, pset, engine):
    pts = _cloud(cloud)
    ref = _reference(cloud, pset)
    res = denoise(pts, Params.faithful(engine=engine, **PARAM_SETS[pset]))

    assert res.lam == pytest.approx(ref.lam, rel=1e-14)
    assert np.abs(res.positions - ref.positions).max() <= 1e-10 * bbox_diagonal(pts)
    assert sign_free_gap(res.normals, ref.normals) <= 1e-9
    np.testing.assert_array_equal(res.outlier_score, ref.outlier_score)
    n = len(pts)
    assert [round(s.rpca_iters_mean * n) for s in res.stats] == \
        [int(it.sum()) for it in ref.rpca_iters]
    assert [s.rpca_iters_max for s in res.stats] == [int(it.max()) for it in ref.rpca_iters]


@pytest.mark.parametrize("engine", ENGINES)
def test_rpca_iteration_counts_equal_the_reference_point_by_point(engine):
    """The same solves, not just the same totals: one outer iteration at a time."""
    pts = _cloud("planes+outliers")
    ref = _reference("planes+outliers", "paper-like")
    params = Params.faithful(engine=engine, **PARAM_SETS["paper-like"])
    frame = CloudFrame.of(pts, params)
    original = pts - np.asarray(frame.origin)
    current, normals = original, None
    for ref_iters in ref.rpca_iters:
        res = iterate(current, original, normals, frame.lam, params)
        np.testing.assert_array_equal(res.rpca_iters, ref_iters)
        current, normals = res.positions, res.normals
    assert len({int(i) for i in np.concatenate(ref.rpca_iters)}) > 5  # counts do vary


def test_the_comparison_exercises_outliers_and_normal_weights():
    """Guard for the test above: its clouds must flag outliers, and eq. (2) must matter."""
    ref = _reference("planes+outliers", "paper-like")
    assert (ref.outlier_score > 0).sum() >= 10
    flat = reference(_cloud("planes+outliers"), **{**PARAM_SETS["paper-like"],
                                                   "sigma_theta": 1e6})
    assert np.abs(flat.positions - ref.positions).max() > 1e-3 * bbox_diagonal(_cloud("planes"))


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("solver", ["procrustes", "exact"])
def test_rpca_iterates_until_the_tolerance_is_met(solver, engine):
    """A stop test against f_prev = inf would end every solve after one iteration."""
    pts = _cloud("planes+outliers")
    common = dict(k=20, iterations=1, rpca_iters=200, lambda0=0.3, engine=engine,
                  solver=solver)
    loose = denoise(pts, Params.faithful(tol=1e-2, **common)).stats[0]
    tight = denoise(pts, Params.faithful(tol=1e-6, **common)).stats[0]
    assert loose.rpca_iters_mean >= 2.0
    assert tight.rpca_iters_mean > 2.0
    assert tight.rpca_iters_mean > loose.rpca_iters_mean
    assert tight.rpca_iters_max > loose.rpca_iters_max
