"""The curved similarity (``similarity='curved'``) and the weights' own normals
(``normal_source='own'``): what they keep, what they still cut, where 'auto' uses them,
and that the two engines compute the same weights (docs/algorithm.md, step 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import default_run
from mrpca.core import Params, denoise, metrics, synthetic
from mrpca.core.knn import KnnIndex
from mrpca.core.rpca import solve_neighbourhoods
from mrpca.core.weights import curved_weights, normal_weights


def _columns(points: np.ndarray, normals: np.ndarray, centre: int, k: int):
    """One neighbourhood's columns from its centre, the centre's normal, the columns'
    normals and their indices."""
    idx = KnnIndex(points).query(k, np.array([centre])).idx
    Y = points[idx] - points[centre]
    return Y, normals[[centre]], normals[idx], idx[0]


def test_a_sphere_keeps_its_far_columns():
    """Exact normals of the unit sphere, K = 300 of 20K points (a disk 14 deg wide): eq.
    (2) weighs the rim down for the curvature alone, the curved similarity does not."""
    x = synthetic.sphere(20_000, noise=0.0, seed=1).clean
    Y, ni, nl, _ = _columns(x, x, 0, 300)
    angle = normal_weights(ni, nl, 15.0)
    curved = curved_weights(Y, ni, nl, 15.0)
    assert angle.min() < 0.75                 # the rim: 14 deg, exp(-(14/15)^2) = 0.42
    assert curved.min() > 0.999
    assert curved[0, 0] == 1.0 and angle[0, 0] == 1.0


@pytest.mark.parametrize(("dihedral", "gain", "cap", "own"),
                         [(150.0, 0.02, 0.05, 0.005), (160.0, 0.15, 0.3, 0.06)])
def test_a_crease_still_cuts_the_other_face(dihedral, gain, cap, own):
    """Exact normals of two planes; a centre on one face, 0.05 from the crease, K = 400
    of 20K (reaching 0.08 over it). The linear normal field is fitted with eq. (2)'s
    weights, so the other face bends it little: its columns get at most ``gain`` more
    weight than eq. (2) gives them and the centre's own face stays within ``own`` of 1
    (measured: 150 deg, 0.018 -> at most 0.021, own face 0.998; 160 deg, a 20 deg turn
    that eq. (2) itself weighs 0.17, up to 0.28, own face 0.956). That residue at
    shallow creases is why clouds of flat faces keep eq. (2) as written
    (``similarity='auto'``)."""
    cloud = synthetic.two_planes(20_000, dihedral, noise=0.0, seed=2)
    x = cloud.clean
    beta = math.radians((180.0 - dihedral) / 2.0)
    face = np.where(x[:, 0] < 0, 0, 1)
    normals = np.where(face[:, None] == 0, [math.sin(beta), 0.0, -math.cos(beta)],
                       [-math.sin(beta), 0.0, -math.cos(beta)])
    centre = int(np.argmin(np.abs(x[:, 0] + 0.05 * math.cos(beta)) + np.abs(x[:, 1] - 0.5)))
    assert face[centre] == 0
    Y, ni, nl, idx = _columns(x, normals, centre, 400)
    other = face[idx] == 1
    assert other.sum() > 20
    angle = normal_weights(ni, nl, 15.0)[0]
    curved = curved_weights(Y, ni, nl, 15.0)[0]
    assert np.abs(curved[other] - angle[other]).max() < gain
    assert curved[other].max() < cap
    np.testing.assert_allclose(curved[~other], 1.0, atol=own)


def test_engines_compute_the_same_curved_weights():
    cloud = synthetic.sphere(3000, noise=0.01, seed=4)
    pts = cloud.points
    rng = np.random.default_rng(0)
    normals = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    normals += 0.05 * rng.standard_normal(normals.shape)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    normals[::7] *= -1                          # unoriented: signs must not matter
    c = np.arange(0, 3000, 3)
    idx = KnnIndex(pts).query(60, c).idx
    w = [solve_neighbourhoods(pts, c, idx, normals, 1.5, similarity="curved", solver="irls",
                              local_scale=True, engine=e).w for e in ("numpy", "numba")]
    np.testing.assert_allclose(w[0], w[1], rtol=0, atol=1e-12)
    assert not np.allclose(w[0], solve_neighbourhoods(
        pts, c, idx, normals, 1.5, similarity="angle", solver="irls", local_scale=True,
        engine="numpy").w)


def test_auto_picks_by_the_facet_statistic():
    """Flat faces keep eq. (2) as written, the paper's sigma_theta and the best-fit normals
    (they sharpen the creases there); a curved surface gets the curved similarity, its own
    normals and sigma_theta 20.
    An explicit choice is kept; the faithful preset is the paper's."""
    def chosen(res):
        return res.params.similarity, res.params.normal_source, res.params.sigma_theta

    planes = denoise(synthetic.two_planes(6000, noise=0.01, seed=1).points, Params(k=60,
                                                                                iterations=1))
    assert chosen(planes) == ("angle", "best", 15.0)
    sphere = denoise(synthetic.sphere(6000, noise=0.01, seed=1).points, Params(k=60,
                                                                            iterations=1))
    assert chosen(sphere) == ("curved", "own", 20.0)
    kept = denoise(synthetic.sphere(3000, noise=0.01, seed=1).points,
                   Params(k=30, iterations=1, sigma_theta=15, similarity="angle",
                          normal_source="best"))
    assert chosen(kept) == ("angle", "best", 15.0)
    faithful = Params.faithful()
    assert (faithful.similarity, faithful.normal_source, faithful.sigma_theta) == (
        "angle", "centre", 15.0)


@pytest.mark.slow
def test_the_sphere_comes_out_rounder():
    """20K points on the unit sphere, noise 1% of d_bb along the normals, the default
    otherwise (K 110, 6 iterations): RMSE to the sphere 1.28e-3 d_bb with eq. (2) as
    written, sigma_theta 15 and best-fit normals, 0.89e-3 now (0.91 with sigma_theta 15;
    Taubin, the best classical filter of the benchmark: 0.91). Measured, not run here, at
    sigma_theta 15: the curved similarity alone gives 1.15; the
    own normals alone 1.35, worse: smooth normals let eq. (2)'s inward pull act
    undisturbed (the best-fit normals' facets break it up), so they come only with the
    curved similarity."""
    cloud, result = default_run("sphere")

    def rmse(out):
        return metrics.rmse(cloud.surface.distance(out)) / cloud.d_bb

    default = rmse(result.positions)
    paper = rmse(denoise(cloud.points, Params(sigma_theta=15, similarity="angle",
                                              normal_source="best")).positions)
    assert default <= 1.0e-3, f"sphere 1% RMSE {default * 1e3:.3f}e-3 d_bb > 1.0e-3"
    assert default <= 0.8 * paper, (default, paper)
