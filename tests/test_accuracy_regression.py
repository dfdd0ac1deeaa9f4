"""Accuracy regression: the headline figure of the accuracy benchmark, pinned loosely.

Two planes at 150 deg, 20K points, Gaussian noise along the normals with sigma = 1% of
d_bb (the paper's Figure 1 protocol): the default MRPCA must leave an RMSE to the true
surface of at most 1.0e-3 * d_bb and at most 0.9 x the best iterated PCA projection of the
sweep below (computed here, not copied from a table), so that no later change can quietly
give the accuracy back. ``python -m benchmarks.accuracy --quick`` prints the full table.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import REPO, default_run
from mrpca.core import Params, denoise, metrics

sys.path.insert(0, str(REPO))  # the benchmarks folder is not an installed package

from benchmarks.baselines import pca_projection_steps  # noqa: E402
from benchmarks.datasets import Case, make_cloud  # noqa: E402

#: the iterated-PCA-projection sweep the default has to beat (k x iterations)
PCA_K = (40, 80, 160)
PCA_ITERATIONS = 3


def _rmse_dbb(cloud, points: np.ndarray) -> float:
    return metrics.rmse(cloud.surface.distance(points)) / cloud.d_bb


def _best_pca_projection(cloud) -> tuple[float, dict]:
    best = (np.inf, {})
    for k in PCA_K:
        for it, out in enumerate(pca_projection_steps(cloud.points, k), 1):
            best = min(best, (_rmse_dbb(cloud, out.points), dict(k=k, iterations=it)),
                       key=lambda b: b[0])
            if it == PCA_ITERATIONS:
                break
    return best


def _default_planes150(cloud):
    """The default's run on the benchmark's planes150 row at 1%, shared with other tests
    (conftest.default_run builds the same cloud)."""
    shared, result = default_run("planes150")
    np.testing.assert_array_equal(shared.points, cloud.points)
    return result


@pytest.mark.slow
def test_default_beats_iterated_pca_projection_on_planes_150_at_1_percent():
    cloud = make_cloud(Case("planes150", n=20_000, noise_kind="normal", sigma=0.01))
    assert _rmse_dbb(cloud, cloud.points) == pytest.approx(0.01, rel=0.05)  # the noise asked

    mrpca = _rmse_dbb(cloud, _default_planes150(cloud).positions)
    pca, setting = _best_pca_projection(cloud)

    assert pca < 0.0015, f"the PCA projection sweep itself regressed: {pca:.2e} at {setting}"
    # the facet gain (wider K, 8 iterations on flat faces) took it 0.69 -> 0.57
    assert mrpca <= 0.65e-3, f"default MRPCA RMSE {mrpca * 1e3:.2f}e-3 d_bb > 0.65e-3 d_bb"
    assert mrpca <= 0.9 * pca, (
        f"default MRPCA RMSE {mrpca * 1e3:.2f}e-3 d_bb is not <= 0.9 x the best iterated "
        f"PCA projection {pca * 1e3:.2f}e-3 d_bb ({setting})")


def _edge_rmse_dbb(cloud, points: np.ndarray) -> float:
    from mrpca.core.synthetic import crease_distance

    near = crease_distance(cloud.clean, cloud.creases) < 2 * cloud.sigma
    return metrics.rmse(cloud.surface.distance(points[near])) / cloud.d_bb


@pytest.mark.slow
def test_default_keeps_the_crease_and_wins_at_2_percent_noise():
    """The two rows where a faithful MRPCA lost (DESIGN): the crease at 1% (CGAL bilateral's
    edge RMSE was 2.09e-3 d_bb in the issue, 1.39e-3 in our sweep) and 2% noise (WLOP
    1.72e-3); the default measured 1.28e-3 and 1.42e-3, 1.12e-3 and 1.04e-3 with the facet
    gain (docs/algorithm.md step 7), and 0.72e-3 and 0.97e-3 in today's table
    (docs/benchmarks/accuracy.json). The pins sit below the best classical filter's
    figure (CGAL bilateral's edge RMSE 1.39e-3, Taubin's RMSE at 2% 1.41e-3), so that a
    change which loses the lead fails."""
    one = make_cloud(Case("planes150", n=20_000, noise_kind="normal", sigma=0.01))
    edge = _edge_rmse_dbb(one, _default_planes150(one).positions)
    assert edge <= 1.3e-3, f"edge RMSE at 1% noise {edge * 1e3:.2f}e-3 d_bb > 1.3e-3"
    two = make_cloud(Case("planes150", n=20_000, noise_kind="normal", sigma=0.02))
    rmse = _rmse_dbb(two, denoise(two.points, Params()).positions)
    assert rmse <= 1.25e-3, f"RMSE at 2% noise {rmse * 1e3:.2f}e-3 d_bb > 1.25e-3 (Taubin: 1.41)"


@pytest.mark.slow
def test_default_on_fandisk_beats_the_best_classical_filter():
    """fandisk (a CAD part with creases and curved blends), 20K points, 1% noise along the
    normals: the best baseline of the sweep (Open3D Taubin) leaves 3.15e-3 d_bb; the default
    measured 2.85e-3, and 2.44e-3 in today's table (2.53e-3 before the bilateral pass)."""
    from benchmarks.datasets import DataUnavailable  # noqa: E402

    try:
        cloud = make_cloud(Case("fandisk", n=20_000, noise_kind="normal", sigma=0.01))
    except DataUnavailable as exc:
        pytest.skip(f"mesh data not available: {exc}")
    rmse = _rmse_dbb(cloud, denoise(cloud.points, Params()).positions)
    assert rmse <= 3.1e-3, f"fandisk RMSE {rmse * 1e3:.2f}e-3 d_bb > 3.1e-3 (Taubin: 3.15)"


@pytest.mark.slow
def test_default_on_a_smooth_organic_mesh_at_2_percent_beats_the_best_classical_filter():
    """The Stanford bunny, 20K points, 2% noise along the normals: the best baseline of the
    sweep (CGAL bilateral) leaves 7.76e-3 d_bb. With K at the feature scale itself (256)
    the default left 8.77e-3: the bunny's ears and face, not noise, thicken neighbourhoods
    that wide. K at most 0.75 of it (docs/algorithm.md, step 7) measured 7.25e-3, and
    today's table 7.11e-3 (7.21e-3 before the bilateral pass)."""
    from benchmarks.datasets import DataUnavailable  # noqa: E402

    try:
        cloud = make_cloud(Case("stanford-bunny", n=20_000, noise_kind="normal", sigma=0.02))
    except DataUnavailable as exc:
        pytest.skip(f"mesh data not available: {exc}")
    res = denoise(cloud.points, Params())
    assert res.params.k < 0.8 * res.frame.noise.feature_k  # below the feature scale
    rmse = _rmse_dbb(cloud, res.positions)
    assert rmse <= 7.6e-3, f"bunny 2% RMSE {rmse * 1e3:.2f}e-3 d_bb > 7.6e-3 (bilateral: 7.76)"
