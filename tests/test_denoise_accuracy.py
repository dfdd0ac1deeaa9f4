"""Default settings denoise the paper's Figure 1 clouds: two planes at shallow angles."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import default_run
from mrpca.core import InvalidInput, Params, denoise, metrics, synthetic


@pytest.mark.parametrize("angle", [140.0, 150.0, 160.0])
def test_default_denoising_cuts_the_error_of_two_planes_fivefold(angle):
    """Noise along the normals with sigma = 1% of d_bb (Figure 1): 20K points at 150 deg
    (the cloud other tests share), 10K at 140 and 160 deg (half the time; measured
    fivefold and more at either size)."""
    if angle == 150.0:
        cloud, result = default_run("planes150")
    else:
        cloud = synthetic.two_planes(10000, angle, noise=0.01, seed=0)
        result = denoise(cloud.points, Params())
    before = metrics.rmse(cloud.surface.distance(cloud.points))
    after = metrics.rmse(cloud.surface.distance(result.positions))
    assert after <= before / 5, f"RMSE {before:.3g} -> {after:.3g} ({before / after:.2f}x)"
    # denoising must not buy its RMSE by collapsing or tearing the sampling
    sample, _ = cloud.surface.sample(len(cloud.points), np.random.default_rng(1))
    assert metrics.chamfer(result.positions, sample) <= metrics.chamfer(cloud.points, sample)


def _normal_error_deg(normals: np.ndarray, truth: np.ndarray) -> float:
    cos = np.abs((normals * truth).sum(1)) / np.linalg.norm(normals, axis=1)
    return float(np.degrees(np.arccos(np.minimum(cos, 1.0))).mean())


def test_output_normals_follow_a_curved_surface():
    """The output normal is the point's own plane's, not the best-fitting neighbourhood's
    (which can be centred K points away: 6.7 deg mean error on this sphere)."""
    cloud, result = default_run("sphere")
    err = _normal_error_deg(result.normals, cloud.normals)
    assert err <= 3.0, f"mean normal error {err:.2f} deg"


def test_output_normals_stay_sharp_at_a_crease():
    """Within 0.02 of the crease the faces' normals are 30 deg apart, so a blend of both is
    15 deg off. Measured: 8.5 deg with the output rule, 11.0 with the best-fitting
    neighbourhood's normal everywhere, 12.4 with the paper's (the centre's). At the K
    (262) and the 8 iterations the facet gain gives these planes: 8.8 deg, 12.1 where the
    better-fitting neighbourhood may hold the point anywhere, not only in its nearest half
    (its rim reaches over the crease and gives the far face's normal)."""
    cloud, result = default_run("planes150")
    near = synthetic.crease_distance(cloud.clean, cloud.creases) <= 0.02
    err = _normal_error_deg(result.normals[near], cloud.normals[near])
    assert err <= 10.0, f"mean normal error next to the crease {err:.2f} deg"


def test_the_iterations_one_at_a_time_are_the_run_itself():
    # denoise_steps yields the cloud after each outer iteration (to watch a long run, or
    # to score each iteration: benchmarks/iterations.py); its last is denoise's result,
    # and with the last iteration's own steps off (the curvature correction, off by
    # default, the crease step and the spreading moves after it) its k-th is a
    # k-iteration run's
    from mrpca.core import denoise_steps

    cloud = synthetic.two_planes(3000, 150.0, noise=0.01, seed=2)
    steps = list(denoise_steps(cloud.points, Params(iterations=4)))
    assert [len(s.stats) for s in steps] == [1, 2, 3, 4]
    whole = denoise(cloud.points, Params(iterations=4))
    np.testing.assert_array_equal(steps[-1].positions, whole.positions)
    np.testing.assert_array_equal(steps[-1].normals, whole.normals)
    assert steps[-1].params == whole.params
    assert whole.params.crease_k > 0
    plain = list(denoise_steps(cloud.points, Params(iterations=4, crease_k=0,
                                                    spread_iterations=0)))
    two = denoise(cloud.points, Params(iterations=2, crease_k=0, spread_iterations=0))
    np.testing.assert_array_equal(plain[1].positions, two.positions)
    # the crease step (and the spreading) move the last iteration's points only
    np.testing.assert_array_equal(plain[2].positions, steps[2].positions)
    assert not np.array_equal(plain[3].positions, steps[3].positions)
    # each step is the cloud of its own iteration, not a view of one that moves on
    assert not np.shares_memory(steps[0].positions, steps[-1].positions)
    assert not np.shares_memory(steps[0].outlier_score, steps[-1].outlier_score)
    assert not np.array_equal(steps[0].positions, steps[-1].positions)
    # the progress callback sees every iteration's figures, in order
    seen = []
    denoise(cloud.points, Params(iterations=4), progress=lambda *a: seen.append(a))
    assert [(it, total) for it, total, _ in seen] == [(1, 4), (2, 4), (3, 4), (4, 4)]
    assert [st.mean_displacement for _, _, st in seen] == \
        [st.mean_displacement for st in whole.stats]
    # bad input is refused when the steps are asked for, not at the first iteration
    with pytest.raises(InvalidInput):
        denoise_steps(np.zeros((2, 3)))
