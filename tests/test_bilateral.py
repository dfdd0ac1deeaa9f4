"""The final bilateral pass (mrpca.core.bilateral): it smooths along a surface, keeps a
crease, moves nothing it has no plane for, is made where 'auto' says, and a point's move
depends only on the ball it reports (what a tile's halo must hold)."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.core.bilateral import BILATERAL_K, auto_bilateral_passes, bilateral, bilateral_once


def _radial(points: np.ndarray, radius: float) -> np.ndarray:
    return np.linalg.norm(points, axis=1) - radius


def test_a_pass_smooths_a_noisy_sphere_and_keeps_its_size():
    cloud = synthetic.sphere(8000, noise=0.003, seed=2)
    rho = float(np.linalg.norm(cloud.clean, axis=1).mean())
    moved, normals, _ = bilateral_once(cloud.points)
    before, after = _radial(cloud.points, rho), _radial(moved, rho)
    assert np.sqrt(np.mean(after ** 2)) < 0.6 * np.sqrt(np.mean(before ** 2))
    # the neighbours' tangent planes lie outside a convex surface: a small outward bias,
    # well inside the noise
    assert 0 < after.mean() < 0.3 * before.std()
    # the normals are unit, and radial
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-12)
    radial = moved / np.linalg.norm(moved, axis=1, keepdims=True)
    assert np.median(np.abs((normals * radial).sum(axis=1))) > 0.999


def test_the_normal_kernel_keeps_a_crease_sharper(monkeypatch):
    """Two noise-free planes at 120 deg: next to the crease a point is projected mostly
    onto its own face's planes (the other face's normals turn 60 deg away); without the
    normal kernel the planes of both faces pull it off its face. The normals at the
    crease itself are its blend (their 33 nearest straddle it), so no point stays
    exactly on its face, but none moves off it by more than half a spacing."""
    from mrpca.core import bilateral as B
    from mrpca.core.synthetic import crease_distance

    cloud = synthetic.two_planes(6000, angle=120.0, noise=0.0, seed=0)
    spacing = 0.0088                        # the median nearest-neighbour distance
    band = (crease_distance(cloud.clean, cloud.creases) > spacing) & \
        (crease_distance(cloud.clean, cloud.creases) < 4 * spacing)
    off = {}
    for name, angle in (("kernel", B.SHARPNESS), ("none", 89.0)):
        monkeypatch.setattr(B, "SHARPNESS", angle)
        off[name] = cloud.surface.distance(bilateral_once(cloud.points)[0])
    rms = {name: np.sqrt(np.mean(d[band] ** 2)) for name, d in off.items()}
    assert rms["kernel"] < 0.8 * rms["none"]
    assert off["kernel"].max() < 0.75 * spacing


def test_copies_and_tiny_clouds_stay_where_they_are():
    pts = np.repeat(np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), 40, axis=0)
    moved, normals, _ = bilateral_once(pts)            # piles: no radius, no plane
    np.testing.assert_array_equal(moved, pts)
    few = np.random.default_rng(0).random((BILATERAL_K, 3))   # fewer than K + 1 points
    moved, normals, radius = bilateral_once(few)
    np.testing.assert_array_equal(moved, few)
    assert np.isinf(radius).all() and np.isnan(normals).all()


def test_a_pile_of_copies_keeps_the_normal_it_came_with():
    """A point whose 33 nearest are copies of it has no plane: its PCA axis is whatever
    the eigensolver returns for a zero matrix ((1, 0, 0) before this was caught, found by
    a review), so the pass keeps the normal it was given, and the copies stay."""
    pile = np.repeat(np.array([[0.0, 0.0, 1.0]]), 40, axis=0)
    up = np.tile([0.0, 0.0, 1.0], (40, 1))
    moved, normals, _ = bilateral_once(pile, up)
    np.testing.assert_array_equal(moved, pile)
    np.testing.assert_array_equal(normals, up)


def test_auto_leaves_a_cloud_that_repeats_its_points_without_a_pass():
    """Every position of a sphere repeated 34 times: the iterations string each
    position's copies out along its normal, the 33 nearest of a copy are that string,
    and a pass would give them normals in the surface (found by a review: the median
    angle to the true normal 72 deg); 'auto' makes no pass there."""
    cloud = synthetic.sphere(1500, noise=0.005, seed=6)
    pts = np.repeat(cloud.points, 34, axis=0)
    res = denoise(pts, Params(iterations=1))
    assert res.frame.noise.copies > 1 and res.params.bilateral_passes == 0
    radial = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    assert np.median(np.abs((res.normals * radial).sum(axis=1))) > 0.99
    assert auto_bilateral_passes(curved=True, thin_parts=False, copies=34.0) == 0


def test_a_point_s_move_depends_only_on_the_ball_it_reports():
    """The contract a tiled run relies on (docs/worker.md): the points within the
    reported radius of a target, and their ids, give the target's move bit for bit."""
    cloud = synthetic.sphere(6000, noise=0.01, seed=4)
    pts = cloud.points
    ids = np.arange(len(pts))
    whole, whole_n, radius = bilateral_once(pts, ids=ids)
    for t in (0, 17, 4242):
        near = np.flatnonzero(np.linalg.norm(pts - pts[t], axis=1) <= radius[t] * (1 + 1e-9))
        local = int(np.flatnonzero(near == t)[0])
        part, part_n, _ = bilateral_once(pts[near], ids=ids[near], targets=np.array([local]))
        np.testing.assert_array_equal(part[local], whole[t])
        np.testing.assert_array_equal(part_n[0], whole_n[t])


def test_auto_passes_once_on_curved_surfaces_without_thin_parts():
    assert auto_bilateral_passes(curved=True, thin_parts=False) == 1
    assert auto_bilateral_passes(curved=False, thin_parts=False) == 0
    assert auto_bilateral_passes(curved=True, thin_parts=True) == 0
    assert Params.faithful().bilateral_passes == 0 and Params().bilateral_passes == "auto"
    with pytest.raises(ValueError, match="bilateral_passes"):
        Params(bilateral_passes=6)
    sphere = synthetic.sphere(4000, noise=0.01, seed=1).points
    planes = synthetic.two_planes(4000, angle=150.0, noise=0.01, seed=1).points
    assert denoise(sphere, Params(iterations=1)).params.bilateral_passes == 1
    assert denoise(planes, Params(iterations=1)).params.bilateral_passes == 0


def test_the_pass_is_the_last_step_of_a_run_and_its_normals_are_the_output_s():
    cloud = synthetic.sphere(4000, noise=0.01, seed=3)
    off = denoise(cloud.points, Params(k=30, iterations=2, bilateral_passes=0))
    on = denoise(cloud.points, Params(k=30, iterations=2, bilateral_passes=1))
    again, normals = bilateral(off.positions, 1)
    np.testing.assert_allclose(on.positions, again, rtol=0, atol=1e-12)
    dots = np.abs((on.normals * normals).sum(axis=1))
    assert dots.min() > 1 - 1e-9
