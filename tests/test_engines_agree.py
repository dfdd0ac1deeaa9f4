"""The compiled (numba) and batched-numpy RPCA engines give the same denoised cloud."""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.core.rpca import solve_neighbourhoods
from reference_mrpca import bbox_diagonal, sign_free_gap
from scipy.spatial import cKDTree

SOLVER_INITS = [("irls", "pca"), ("exact", "pca"), ("exact", "canonical"), ("procrustes", "pca"),
                ("procrustes", "canonical")]


@cache
def _mixed_cloud() -> np.ndarray:
    """~3,000 points: a noisy roof with gross outliers, 150 exact duplicate pairs, and a
    noise-free plane x = 1.5 (seen from the canonical start U = [e1, e2] the first
    Procrustes step is rank-deficient: S has a zero row). The plane is the last 1,200."""
    rng = np.random.default_rng(11)
    roof = synthetic.two_planes(1500, 150.0, noise=0.01, outliers=0.02, seed=5).points
    pairs = roof[rng.choice(len(roof), 150, replace=False)]
    flat = np.column_stack([np.full(1200, 1.5), rng.random(1200), rng.random(1200) - 0.5])
    pts = np.vstack([roof[rng.permutation(len(roof))], pairs, flat])
    pts.setflags(write=False)
    return pts


@cache
def _duplicate_cluster_cloud() -> np.ndarray:
    """A thin noisy slab with one location repeated 40 times (more duplicates than K),
    as repeated returns in a LAS file produce."""
    rng = np.random.default_rng(0)
    slab = rng.random((500, 3)) * (1.0, 1.0, 0.01)
    pts = np.vstack([slab, np.repeat(slab[:1], 40, axis=0)])
    pts.setflags(write=False)
    return pts


def _both_engines(points: np.ndarray, **params):
    return [denoise(points, Params(engine=e, **params)) for e in ("numpy", "numba")]


@pytest.mark.parametrize(("solver", "init"), SOLVER_INITS)
def test_numba_and_numpy_engines_agree(solver, init):
    pts = _mixed_cloud()
    # Two outer iterations: the second uses the eq. (2) weights. Later iterations are not
    # compared here: the duplicate pairs sit at exact kNN ties, and the engines' different
    # (equally correct) rounding can resolve a near-tie differently from iteration 3 on.
    # The project's later steps are off, each for what its decisions do with the engines'
    # 1e-10 from those ties: the open-boundary step (a centroid offset, a column on the
    # plane or not) and the curvature correction (a column flagged as an outlier or not
    # changes a K = 20 quadric) turn it into moves of a few 1e-3 on two or three points,
    # the fit tolerance into 1e-8, the crease step (a member assigned to one face or the
    # other) likewise. test_default_steps_agree below and test_boundary.py compare the
    # engines with them on; the field-by-field test at the end compares the fit the
    # fit-ratio weights are made from.
    a, b = _both_engines(pts, k=20, iterations=2, solver=solver, init=init, scale="bbox",
                         boundary_blur=0, fit_ratio=0, curvature_sigma=0, crease_k=0)
    assert np.abs(a.positions - b.positions).max() <= 1e-9 * bbox_diagonal(pts)
    # irls weighs columns by lambda/|d|: on one duplicate pair's best-fit neighbourhood this
    # amplifies the engines' different rounding to 7e-9 in the normal (positions: 2e-15)
    assert sign_free_gap(a.normals, b.normals) <= (1e-8 if solver == "irls" else 1e-9)
    np.testing.assert_array_equal(a.outlier_score, b.outlier_score)
    # the noise-free plane is found exactly, whatever the start
    for res in (a, b):
        assert np.abs(res.positions[-1200:, 0] - 1.5).max() <= 1e-12
        assert np.abs(np.abs(res.normals[-1200:, 0]) - 1.0).max() <= 1e-12


def test_noise_free_flat_faces_are_judged_alike_by_both_engines():
    """Found by review: on an exact lattice the planes' relative thickness is rounding
    (1e-16), which the engines round differently (best fits 6.5x apart), and the best
    fit, the normals' swaps and the fit tolerance compared it: 7 points of two lattices
    at 150 degrees took normals up to 30 degrees apart and positions drifted 2.6e-6
    apart by iteration 8. Thickness is floored (rpca._FIT_FLOOR), so such fits tie and
    their ids decide: the best fits agree bit for bit, and what is left is a crease point
    whose own neighbourhood is symmetric across the crease (its plane has two equal
    eigenvalues, which each engine resolves its own way)."""
    from mrpca.core.mrpca import CloudFrame, iterate

    g = np.arange(40) * 0.01
    X, Y = (a.ravel() for a in np.meshgrid(g, g))
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    pts = np.unique(np.vstack([np.c_[X, Y, 0 * X], np.c_[X, -Y * c, Y * s]]), axis=0)
    frame = CloudFrame.of(pts, Params())
    local = pts - np.asarray(frame.origin)
    a, b = (iterate(local, local, None, frame.lam, frame.resolve(Params(engine=e)),
                    iteration=1) for e in ("numpy", "numba"))
    np.testing.assert_array_equal(a.best_fit, b.best_fit)
    off = np.abs(np.abs((a.normals * b.normals).sum(1)) - 1)
    assert off.max() <= 1e-12, off.max()
    assert np.abs(a.positions - b.positions).max() <= 1e-15


@pytest.mark.parametrize("shape", ["cube", "sphere", "roof with outliers"])
def test_default_steps_agree(shape):
    """Every step of the default (K from the noise, the fit tolerance, the open-boundary
    step, six or eight iterations), and the curvature correction (boundary_blur=0), on clouds
    without exact ties: the engines' rounding stays rounding (1.6e-15 of d_bb measured)."""
    pts = {"cube": lambda: synthetic.cube(3000, noise=0.01, seed=2),
           "sphere": lambda: synthetic.sphere(3000, noise=0.01, seed=2),
           "roof with outliers": lambda: synthetic.two_planes(2000, 150.0, noise=0.01,
                                                              outliers=0.02, seed=5),
           }[shape]().points
    d = bbox_diagonal(pts)
    for extra in ({}, {"boundary_blur": 0}):   # the default; range noise (curvature on)
        a, b = _both_engines(pts, crease_k=0, **extra)
        assert a.params.fit_ratio > 0
        assert (a.params.curvature_sigma > 0) == bool(extra)
        assert np.abs(a.positions - b.positions).max() <= 1e-12 * d
    # The crease step decides per point (a candidate, a gate passed, a member on one face
    # or the other): the engines' rounding can tip a decision that sits on its threshold,
    # which would move that point by a fraction of the noise (measured: none of the
    # cube's 3000 points; 10, by up to 0.22 sigma, while a face the fits left with one or
    # two members took a normal made of rounding); every other point agrees as above.
    a, b = _both_engines(pts)
    gap = np.linalg.norm(a.positions - b.positions, axis=1)
    assert (gap > 1e-12 * d).mean() <= 0.001, (gap > 1e-12 * d).sum()
    assert gap.max() <= 0.005 * d


@pytest.mark.parametrize("engine", ["numpy", "numba"])
@pytest.mark.parametrize(("solver", "init"), SOLVER_INITS)
def test_duplicate_cluster_larger_than_k_is_denoised_to_finite_values(solver, init, engine):
    pts = _duplicate_cluster_cloud()
    res = denoise(pts, Params(k=20, iterations=2, solver=solver, init=init, engine=engine))
    assert np.isfinite(res.positions).all()
    assert np.isfinite(res.normals).all()
    np.testing.assert_allclose(np.linalg.norm(res.normals, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize(("solver", "init"), [("exact", "pca"), ("procrustes", "canonical")])
def test_engines_agree_on_a_duplicate_cluster_larger_than_k(solver, init):
    """A neighbourhood of K identical points has no plane; whatever normal it gets feeds
    eq. (2) in the next iteration, so both engines must give it the same one."""
    pts = _duplicate_cluster_cloud()
    # the project's later steps off: on this slab's open edges the boundary step's grid
    # search turns the engines' 1e-9 (below) into 3e-6 where two grid positions are within
    # rounding of each other; with the fit tolerance and the curvature correction as well,
    # the copies' needles (no plane: fit inf, no quadric) take it to 1e-4 (procrustes)
    a, b = _both_engines(pts, k=20, iterations=3, solver=solver, init=init, boundary_blur=0,
                         fit_ratio=0, curvature_sigma=0)
    # The copies' neighbourhoods are needles whose Procrustes iterations never meet the
    # tolerance (t = 50 every time) and amplify rounding: 3e-9 of d_bb measured.
    assert np.abs(a.positions - b.positions).max() <= 1e-8 * bbox_diagonal(pts)
    # After one iteration the copies have drifted apart by ~1e-4 along a line and ~1e-6
    # across it: the normal of such a needle is ill-conditioned and the two engines'
    # rounding moves it by up to ~6e-6 (measured), harmlessly for the positions. The
    # slab's other points (1..499; point 0 is the one copied) agree far better, though one
    # whose own neighbourhood holds 19 of the 20 points in the cluster (point 51: its output
    # normal is that near-needle's) inherits some of it (5e-7 measured).
    assert sign_free_gap(a.normals[1:500], b.normals[1:500]) <= 1e-6
    assert sign_free_gap(a.normals, b.normals) <= 1e-4


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize(("solver", "init"), SOLVER_INITS)
def test_engines_return_the_same_solution_field_by_field(solver, init, weighted):
    """Every field of one batch's solution, not only the positions it leads to: the fit
    steers the best-fit normals and the fit_ratio weights of the next iteration, the
    scale the 'mad' outlier rule (the compiled Procrustes path once measured its fit about
    a centre its estimate was not built with: 1e-2 relative off numpy's)."""
    pts = synthetic.two_planes(1500, 150.0, noise=0.01, outliers=0.02, seed=5).points
    _, idx = cKDTree(pts).query(pts, 20)
    c = idx[:, 0]
    prev = None
    if weighted:  # the weights of a second iteration, from the first's normals
        prev = solve_neighbourhoods(pts, c, idx, None, 0.05, engine="numpy").normal[
            np.argsort(c)]
    kw = dict(solver=solver, init=init, similarity="curved" if weighted else "angle",
              mad_cutoff=3.0 if weighted else None)
    a, b = (solve_neighbourhoods(pts, c, idx, prev, 0.05, engine=e, **kw)
            for e in ("numpy", "numba"))
    d = bbox_diagonal(pts)
    assert np.abs(a.L - b.L).max() <= 1e-10 * d
    assert sign_free_gap(a.normal, b.normal) <= 1e-9
    finite = np.isfinite(a.fit)
    np.testing.assert_array_equal(finite, np.isfinite(b.fit))
    np.testing.assert_allclose(b.fit[finite], a.fit[finite], rtol=1e-9, atol=0)
    np.testing.assert_allclose(b.scale, a.scale, rtol=1e-12, atol=1e-15 * d)
    np.testing.assert_allclose(b.w, a.w, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.iters, b.iters)
    np.testing.assert_array_equal(a.outlier, b.outlier)
    np.testing.assert_array_equal(a.flagged, b.flagged)


def test_without_numba_auto_runs_numpy_and_numba_is_refused_clearly():
    """Where numba is not installed (a platform without its wheels) 'auto' runs the numpy
    engine to the same points, and asking for 'numba' is an InvalidParameters that says
    what is missing, not an ImportError from inside the run. A fresh interpreter: this
    one has numba loaded already."""
    import subprocess
    import sys

    code = """
import sys
sys.modules["numba"] = None  # import numba raises ImportError, as where it is absent
import numpy as np
from mrpca.core import InvalidParameters, Params, denoise, synthetic
pts = synthetic.two_planes(800, 150.0, noise=0.01, seed=3).points
a = denoise(pts, Params(k=15, iterations=2)).positions
b = denoise(pts, Params(k=15, iterations=2, engine="numpy")).positions
assert np.array_equal(a, b)
try:
    denoise(pts, Params(k=15, iterations=2, engine="numba"))
except InvalidParameters as exc:
    print("refused:", exc)
assert "numba" not in sys.modules or sys.modules["numba"] is None
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert "refused: engine='numba' needs the numba package" in run.stdout
