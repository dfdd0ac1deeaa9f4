"""The curvature-bias correction (``curvature_sigma``, docs/algorithm.md step 11): kNN balls
around noisy points on a curved surface hold more points from its concave side, which
shrinks MRPCA's output by sigma^2 x H; the last iteration takes it back."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from mrpca.core import CloudFrame, MRPCAWarning, Params, denoise, synthetic
from mrpca.core.curvature import WAVINESS, curvature_shift, curvature_vectors, mean_curvature
from mrpca.core.synthetic import crease_distance


def _cap(shape: str, n: int = 400, radius: float = 2.0, size: float = 0.3, seed: int = 0):
    """A neighbourhood on a sphere or cylinder of ``radius`` (or a plane), centre first,
    with the surface's outward normal at the centre, +z."""
    rng = np.random.default_rng(seed)
    uv = rng.uniform(-size, size, (n, 2))
    uv[0] = 0.0
    if shape == "sphere":
        z = np.sqrt(radius ** 2 - (uv ** 2).sum(1)) - radius
    elif shape == "cylinder":
        z = np.sqrt(radius ** 2 - uv[:, 0] ** 2) - radius
    else:
        z = np.zeros(n)
    return np.column_stack([uv, z])


@pytest.mark.parametrize("shape, expect", [("sphere", -0.5), ("cylinder", -0.25),
                                           ("plane", 0.0)])
def test_mean_curvature_of_exact_patches(shape, expect):
    Y = _cap(shape)[None]
    use = np.ones(Y.shape[:2], bool)
    up, down = np.array([[0.0, 0.0, 1.0]]), np.array([[0.0, 0.0, -1.0]])
    assert mean_curvature(Y, up, use)[0] == pytest.approx(expect, abs=0.01)
    # the sign follows the normal, so H n does not depend on the normal's orientation
    np.testing.assert_allclose(curvature_vectors(Y, up, use), curvature_vectors(Y, down, use),
                               atol=1e-12)


def test_outlier_columns_are_left_out_and_degenerate_fits_give_nan():
    Y = _cap("sphere")[None].copy()
    use = np.ones(Y.shape[:2], bool)
    Y[0, 5] += (0.0, 0.0, 3.0)                     # a gross outlier
    up = np.array([[0.0, 0.0, 1.0]])
    assert abs(mean_curvature(Y, up, use)[0] + 0.5) > 0.05
    use[0, 5] = False                              # flagged: not fitted
    assert mean_curvature(Y, up, use)[0] == pytest.approx(-0.5, abs=0.01)
    needle = np.zeros((1, 30, 3))
    needle[0, :, 0] = np.linspace(0, 1, 30)        # a line has no quadric
    assert np.isnan(mean_curvature(needle, up, np.ones((1, 30), bool))[0])
    assert np.isnan(mean_curvature(Y[:, :5], up, use[:, :5])[0])  # fewer than 6 columns


def test_compiled_kernel_agrees_with_numpy():
    pytest.importorskip("numba")
    from mrpca.core.accumulate import Accumulator

    rng = np.random.default_rng(1)
    caps = [_cap(s, n=60, seed=i) for i, s in enumerate(["sphere", "cylinder", "plane"] * 20)]
    Y = np.stack(caps) + 0.003 * rng.normal(size=(60, 60, 3))
    R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    Y = Y @ R.T                                    # tilted: all three axes in play
    normal = np.tile(R[:, 2], (60, 1))
    use = rng.random((60, 60)) > 0.1
    use[:, 0] = True
    Y[7] = 0.0                                     # a cluster: no plane, nan in both
    a = curvature_vectors(Y, normal, use)
    b = curvature_vectors(Y, normal, use, compiled=True)
    assert np.isnan(a[7]).all() and np.isnan(b[7]).all()
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    idx = rng.integers(0, 100, size=(60, 60))
    sums = []
    for engine in ("numpy", "numba"):
        acc = Accumulator(100, best=False, engine=engine)
        acc.add_curvature(idx, a)
        sums.append((acc.curv_sum, acc.curv_n))
    np.testing.assert_array_equal(sums[0][0], sums[1][0])   # the same order: the same bits
    np.testing.assert_array_equal(sums[0][1], sums[1][1])


def test_the_shift_is_soft_thresholded_by_the_waviness():
    sigma = 0.1
    h0 = WAVINESS / sigma
    hn = np.array([[0.0, 0.0, 0.5 * h0], [0.0, 0.0, 3.0 * h0], [0.0, 0.0, -3.0 * h0]])
    got = curvature_shift(hn * 4, np.full(3, 4.0), sigma)   # sums of four equal vectors
    np.testing.assert_allclose(got[0], 0.0)
    np.testing.assert_allclose(got[1], (0.0, 0.0, -sigma ** 2 * 2.0 * h0))
    np.testing.assert_allclose(got[2], -got[1])
    np.testing.assert_allclose(curvature_shift(np.zeros((1, 3)), np.zeros(1), sigma), 0.0)


def test_the_sphere_shrinks_less_by_the_predicted_amount():
    """The correction moves the sphere out by sigma^2 / rho less the waviness threshold
    (10K points, 1% noise: mean radial error -0.84e-3 -> -0.60e-3 of d_bb, predicted
    shift 0.246e-3; RMSE 1.80e-3 -> 1.73e-3; the rest of the shrinkage is eq. (2)'s)."""
    cloud = synthetic.sphere(10000, noise=0.01, seed=4)          # noise along the normals
    rho = np.linalg.norm(cloud.clean, axis=1).mean()
    # MRPCA's own output: the final bilateral pass, which moves a sphere out too, left out
    off = denoise(cloud.points, Params(boundary_blur=0, curvature_sigma=0,
                                       bilateral_passes=0)).positions
    res = denoise(cloud.points, Params(boundary_blur=0, bilateral_passes=0))
    sigma = res.params.curvature_sigma
    assert sigma == pytest.approx(0.01 * cloud.d_bb, rel=0.2)      # the measured noise
    shift = (np.linalg.norm(res.positions, axis=1) - np.linalg.norm(off, axis=1)).mean()
    predicted = sigma * sigma / rho - WAVINESS * sigma
    assert shift == pytest.approx(predicted, rel=0.25)
    rmse = lambda x: np.sqrt((cloud.surface.distance(x) ** 2).mean())  # noqa: E731
    assert rmse(res.positions) <= 0.98 * rmse(off)


def test_flat_faces_are_left_alone():
    """Away from the crease the planes' residual waviness is below the threshold."""
    cloud = synthetic.two_planes(10000, 150.0, noise=0.01, seed=4)
    off = denoise(cloud.points, Params(boundary_blur=0, curvature_sigma=0)).positions
    on = denoise(cloud.points, Params(boundary_blur=0)).positions
    far = crease_distance(cloud.clean, cloud.creases) > 0.1 * cloud.d_bb
    moved = np.linalg.norm(on - off, axis=1)[far]
    assert np.median(moved) == 0.0
    assert moved.max() <= 0.05 * 0.01 * cloud.d_bb


def test_auto_is_the_normal_part_of_the_noise_beyond_the_in_plane_part():
    """Isotropic noise moves points on a curved surface out (a tangential step t leaves
    the surface by t^2 / 2 rho) by as much as the kNN balls move the planes in: the
    correction is for the normal noise in excess of boundary_blur."""
    cloud = synthetic.sphere(3000, noise=0.01, seed=1)
    sigma = denoise(cloud.points, Params(iterations=1)).frame.noise
    measured = sigma.model_sigma or sigma.sigma
    resolve = lambda **kw: denoise(  # noqa: E731
        cloud.points, Params(iterations=1, **kw)).params.curvature_sigma
    assert resolve() == 0.0                                        # isotropic assumed
    assert resolve(boundary_blur=0) == pytest.approx(measured)     # range noise
    b = 0.6 * measured
    assert resolve(boundary_blur=b) == pytest.approx(np.sqrt(measured ** 2 - b * b))
    # given: as given, with a word where it is far above the measured noise (found by a
    # user test: 0.5 on this sphere of radius 1 was taken without one, and wrecks it)
    with pytest.warns(MRPCAWarning, match=r"^curvature_sigma 0.5 is [0-9.]+ times the noise "
                                          r"this cloud measures \([0-9.]+\): the curvature "
                                          r"correction moves points"):
        assert resolve(boundary_blur=0, curvature_sigma=0.5) == 0.5
    with warnings.catch_warnings():
        warnings.simplefilter("error", MRPCAWarning)               # at the noise: no word
        assert resolve(boundary_blur=0, curvature_sigma=measured) == measured
    with pytest.warns(MRPCAWarning, match=r"^boundary_blur 0.3 is .* the open-boundary step"):
        resolve(boundary_blur=0.3)
    # a frame built for other parameters resolves it from the parameters it is used with
    frame = CloudFrame.of(cloud.points, Params())
    assert frame.resolve(Params(boundary_blur=0)).curvature_sigma == pytest.approx(measured)
    assert frame.resolve(Params()).curvature_sigma == 0.0


def test_isotropic_noise_needs_no_correction():
    """Uniform weights (sigma_theta 1000) isolate the kNN-ball bias: on a sphere with
    noise along the normals the output shrinks by about sigma^2 / rho (-0.32e-3 d_bb at 1%,
    20K points; sigma^2 / rho = 0.35e-3), with isotropic noise it does not (-0.04e-3)."""
    u = lambda c: 1e-3 * c.d_bb  # noqa: E731
    shrink = {}
    for kind in ("normal", "isotropic"):
        c = synthetic.sphere(20000, noise=0.01, noise_kind=kind, seed=4)
        x = denoise(c.points, Params(sigma_theta=1000, fit_ratio=0, curvature_sigma=0,
                                     boundary_blur=0, bilateral_passes=0)).positions
        rho = np.linalg.norm(c.clean, axis=1).mean()
        shrink[kind] = (np.linalg.norm(x, axis=1) - rho).mean() / u(c)
    assert -0.5 < shrink["normal"] < -0.2
    assert abs(shrink["isotropic"]) < 0.12


def test_presets():
    assert Params().curvature_sigma == "auto"
    assert Params.paper().curvature_sigma == "auto"
    assert Params.faithful().curvature_sigma == 0.0
    assert Params.table1("octahedron").curvature_sigma == 0.0
