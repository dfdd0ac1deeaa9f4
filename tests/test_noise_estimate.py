"""The noise estimate behind K='auto' holds for huge clouds and for sparse ones.

The estimate runs on one point in s (s = ``sample_stride(N)``), and its smallest scale
covers 16 x s points of the cloud: when s is so large that this patch sees the terrain's
relief, the relief is taken for noise and K is wildly too large (measured on this terrain
at 2e7 points with a 60K sample: sigma 1.8 instead of 0.05, K = 303 instead of 20).

On a sparse cloud with thin parts the neighbourhoods never look flat before they span the
parts, and K came out 128 where 20 is right (the PU-Net chair at 10K points): the
comparison with a flat noisy plane (``mrpca.core.noise.flat_profile``) caps it.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import REPO
from mrpca.core import CloudFrame, Params, denoise, metrics
from mrpca.core import noise as N
from mrpca.core.errors import InvalidInput
from mrpca.core.noise import auto_k, estimate_noise
from mrpca.core.sides import SIDE_GATE, auto_side_gate
from scipy.spatial import cKDTree

sys.path.insert(0, str(REPO))  # the benchmarks folder is not an installed package

from benchmarks import datasets as D  # noqa: E402
from benchmarks.scale import DENSITY, terrain  # noqa: E402


def _estimate(sigma: float = 3.0, **measured) -> N.NoiseEstimate:
    """A noise estimate with sigma / h = ``sigma`` and the given scales (auto_k's input)."""
    return N.NoiseEstimate(sigma=sigma, spacing=1.0, scale_k=16, sample=1000, stride=1,
                           **measured)


def _frame_sample(pts: np.ndarray) -> tuple[np.ndarray, N.Cells, np.ndarray]:
    """(local, cells, the rows of the noise sample) of a cloud, as CloudFrame.of picks
    them."""
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    local = pts - 0.5 * (lo + hi)
    hit, cells = N.cloud_sample(pts, local, lo, hi)
    return local, cells, hit


def test_the_sample_of_a_huge_cloud_measures_what_the_whole_cloud_would(monkeypatch):
    """Past MAX_SAMPLE points the sample is whole cells, about one in the stride: their
    neighbourhoods are the cloud's, so the estimate does not drift with the stride. (A
    sample of scattered points one in s drifted: on this terrain at stride 100 sigma
    0.057 against 0.044, at stride 1000, a 1e9-point cloud's, 2.5 and K 400 against 30.)
    Stride 40 here with MAX_SAMPLE at 100K, on 4e6 points."""
    monkeypatch.setattr(N, "MAX_SAMPLE", 100_000)
    n = 4_000_000
    side = (n / DENSITY) ** 0.5
    x, y, z, _ = terrain(n, side, np.random.default_rng(0))
    local, cells, hit = _frame_sample(np.column_stack([x, y, z]))
    est = estimate_noise(local[hit], n, cells=cells)
    assert est.stride == 40 and est.cell == cells.side and est.sample < 2 * N.MAX_SAMPLE
    # the cloud's own figures: a dense square of it (250K points, every one measured)
    square = local[(x < side / 4) & (y < side / 4)]
    monkeypatch.setattr(N, "MAX_SAMPLE", 1_000_000)
    dense = estimate_noise(square, len(square))
    assert est.sigma == pytest.approx(dense.sigma, rel=0.05)
    assert est.spacing == pytest.approx(dense.spacing, rel=0.05)
    # the centres' neighbourhoods are the cloud's: the same points; and the centres
    # cover the terrain's heights, roofs and ground (not only those far from a face)
    sample = local[hit]
    idx = N._centres(cKDTree(sample), sample, 513, cells)
    assert len(idx) >= 0.5 * N.MAX_CENTRES
    _, whole = cKDTree(local).query(sample[idx[::50, 0]], k=513)
    assert np.array_equal(sample[idx[::50]], local[whole])
    heights = sample[idx[:, 0], 2]
    assert heights.min() < local[:, 2].min() + 1.0 and heights.max() > local[:, 2].max() - 1.0


def test_a_flat_cloud_past_the_sample_size_lies_mid_cell(monkeypatch):
    """The cells are centred on the bounding box's centre: a plane (a cloud thinner than
    a cell) lies mid-cell, its noise slab not cut by a face. (With the box's centre on a
    face, no centre had its neighbourhood inside its cell, the estimate read the halves
    of slabs, and K came out 42 for the 90 of the whole cloud.)"""
    monkeypatch.setattr(N, "MAX_SAMPLE", 100_000)
    rng = np.random.default_rng(2)
    n, h, sigma = 1_000_000, 0.5, 0.2
    xy = rng.random((n, 2)) * h * n ** 0.5
    pts = np.column_stack([xy, rng.normal(0.0, sigma, n)])
    local, cells, hit = _frame_sample(pts)
    est = estimate_noise(local[hit], n, cells=cells)
    assert est.stride == 10 and est.cell > 0
    square = local[(xy < h * n ** 0.5 / 4).all(axis=1)]
    dense = estimate_noise(square, len(square))
    assert est.sigma == pytest.approx(dense.sigma, rel=0.05)
    assert auto_k(est, n) == pytest.approx(auto_k(dense, len(square)), rel=0.05)


def test_the_cells_of_a_volume_and_of_a_crowded_cell(monkeypatch):
    """A cloud that fills a volume: its density read as a surface's made a few huge cells
    (eight for a cube), and where none of them was picked the sample was empty (a
    traceback). The cells shrink until the box holds the cells its points need. A cell
    far denser than the rest (a terrestrial scan by its scanner) is split until none of
    its sub-cells is crowded: picked whole, it made the sample 7 times MAX_SAMPLE; left
    out, the estimate missed the cloud's densest part (a cell that no split uncrowds is
    left out). A sample too small to measure is refused."""
    monkeypatch.setattr(N, "MAX_SAMPLE", 200_000)
    rng = np.random.default_rng(4)
    for n in (600_000, 460_000):  # 460K: the sample was empty
        cube = rng.random((n, 3)) * 10.0
        local, cells, hit = _frame_sample(cube)
        boxes = np.prod(np.maximum(np.ptp(cube, axis=0) / cells.side, 1.0))
        assert cells.side < 10.0 / 2 and boxes >= n / (2 * N.PATCH_POINTS)
        assert 0.3 * N.MAX_SAMPLE < hit.sum() < 2 * N.MAX_SAMPLE, (n, hit.sum())
    assert CloudFrame.of(cube, Params()).noise.cell == cells.side  # no traceback
    # a plane with a third of its points in one spot of 20 x 20 (the plane is 400 x 400)
    n = 600_000
    plane = np.column_stack([rng.random((n, 2)) * 400.0, rng.normal(0.0, 0.05, n)])
    spot = n // 3
    plane[:spot, :2] = 10.0 + 20.0 * rng.random((spot, 2))
    local, cells, hit = _frame_sample(plane)
    assert len(cells.crowded) == 1
    _, sizes = np.unique(N._cells_of(local[hit], cells)[0], return_counts=True)
    assert sizes.max() <= 2 * N.CELL_CAP * N.PATCH_POINTS
    assert 0.5 * N.MAX_SAMPLE < hit.sum() < 2 * N.MAX_SAMPLE
    assert 0.1 < hit[:spot].mean() < 0.6  # about one in the stride (3), not all or none
    with pytest.raises(InvalidInput, match="too unevenly"):
        estimate_noise(local[hit][:300], n, cells=cells)
    # through the frame, the message names the parameters still to give
    with pytest.raises(InvalidInput, match="'auto': k, iterations, .*'faithful' preset"):
        CloudFrame.from_moments(n, plane.min(axis=0), plane.max(axis=0), np.zeros(3), 1.0,
                                Params(), sample=local[hit][:300], sample_cells=cells)
    # near-copies of one position (jittered by 1e-7: merged scans) crowd every sub-cell:
    # that cell is left out (its sub-cell made the sample 4.9 times MAX_SAMPLE)
    near = slice(spot, spot + 100_000)
    for x0 in range(35, 400, 45):
        plane[near] = [x0, x0, 0.0] + 1e-7 * rng.random((100_000, 3))
        local, cells, hit = _frame_sample(plane)
        whole = N.Cells(cells.side)  # the same cells, none split or left out
        if N.in_sample(local[near], 3, whole).all():
            break
    else:
        pytest.fail("no cluster in a cell the hash picks")
    assert sorted(level for _, level in cells.crowded)[0] == -1
    assert not hit[near].any() and hit.sum() < 2 * N.MAX_SAMPLE


@pytest.mark.parametrize("ratio", [0.3, 2.0])
def test_the_tabulated_flat_plane_is_what_the_simulation_gives(ratio):
    i = min(range(len(N._FLAT_RATIOS)), key=lambda j: abs(N._FLAT_RATIOS[j] - ratio))
    thickness, radius = N.flat_profile(N._FLAT_RATIOS[i], n=60_000, centres=3000, seed=7)
    np.testing.assert_allclose(thickness, N._FLAT_THICKNESS[i], rtol=0.04)
    np.testing.assert_allclose(radius, N._FLAT_RADIUS[i], rtol=0.03)


@pytest.mark.parametrize("ratio", [0.15, 0.6, 1.5, 4.0])
def test_a_flat_noisy_plane_gives_its_sigma_and_no_crossing(ratio):
    # a fresh plane (other seed, other size, spacing 0.01) read against the table
    rng = np.random.default_rng(3)
    n, h = 80_000, 0.01
    side = h * np.sqrt(n)
    pts = np.column_stack([rng.uniform(0, side, (n, 2)), rng.normal(0, ratio * h, n)])
    est = estimate_noise(pts - pts.mean(axis=0), n)
    assert est.model_sigma == pytest.approx(ratio * h, rel=0.08)
    assert est.model_spacing == pytest.approx(h, rel=0.05)
    assert est.crossing_k == 0


def _punet_chair(sigma: float):
    """The PU-Net protocol's chair at 10K points and isotropic noise of ``sigma`` (of the
    unit sphere's radius), its default denoising and the RMSE before and after."""
    if reason := D.mesh_available("punet_chair"):
        pytest.skip(reason)
    cloud = D.make_cloud(D.Case("punet_chair", n=10_000, noise_kind="isotropic",
                                sigma=sigma, protocol="punet"))
    res = denoise(cloud.points, Params())
    before = metrics.rmse(cloud.surface.distance(cloud.points))
    after = metrics.rmse(cloud.surface.distance(res.positions))
    return cloud, res, before, after


def test_a_sparse_cloud_with_thin_parts_gets_a_small_k_and_is_cleaned():
    # PU-Net protocol chair, 10K points, isotropic noise of 1% of the unit sphere's radius:
    # the old rule chose K = 128 and left the cloud worse than the input (RMSE 7.06 vs
    # 3.95 in 1e-3 d_bb); the flat-plane crossing (45) gives 20, the floor (2.90), and as
    # it asks for under half of it, K goes under the floor to 16 (2.63; Laplacian 2.72)
    cloud, res, before, after = _punet_chair(0.01)
    est = res.frame.noise
    assert est.model_sigma == pytest.approx(cloud.sigma, rel=0.5)
    assert 0 < est.crossing_k < 100
    assert res.params.k == N.THIN_K_MIN
    assert est.needle_k > 0 and res.params.iterations == N.THIN_ITERATIONS
    # thin parts: the two-sides test on (mrpca.core.sides)
    assert res.params.side_gate == SIDE_GATE > 0
    assert after < 0.7 * before, f"RMSE {after:.4g} vs input {before:.4g}"


def test_thin_parts_are_seen_as_needles_and_cap_k():
    # a noisy square plate: no neighbourhood is a needle at any scale, so no cap
    rng = np.random.default_rng(5)
    plate = np.column_stack([rng.uniform(0, 1, (20_000, 2)), rng.normal(0, 0.004, 20_000)])
    flat = estimate_noise(plate - plate.mean(axis=0), len(plate))
    assert flat.needle_k == 0 and not N.thin_parts(flat) and auto_side_gate(flat) == 0
    # the same plate on four legs (rods 0.02 across, 0.6 long, a fifth of the points):
    # past the legs' width their neighbourhoods are needles, and K stays below that scale
    t = rng.uniform(0, 0.6, 5_000)
    a = rng.uniform(0, 2 * np.pi, 5_000)
    legs = np.column_stack([0.01 * np.cos(a), 0.01 * np.sin(a), -t])
    legs[:, :2] += np.array([[0.1, 0.1], [0.9, 0.1], [0.1, 0.9], [0.9, 0.9]])[
        np.arange(5_000) % 4]
    chair = np.concatenate([plate[:16_000], legs + rng.normal(0, 0.004, legs.shape)])
    assert 16 < estimate_noise(chair - chair.mean(axis=0), len(chair)).needle_k < 512
    # (here the feature scale caps K first; on the PU-Net chair below the needles do)
    est = _estimate(needle_k=100)
    assert auto_k(est, 10_000) == round(N.NEEDLE_FRACTION * 100)
    # on a curved cloud a needle scale is thin parts (4 iterations, the two-sides test);
    # where the facet statistic widens K (flat faces) it is not
    curved = _estimate(needle_k=100, facet_density=1.5)
    assert N.thin_parts(curved) and auto_side_gate(curved) == SIDE_GATE
    faces = _estimate(needle_k=100, facet_density=10.0)
    assert N.facet_gain(10.0) > 1 and not N.thin_parts(faces) and auto_side_gate(faces) == 0
    # between the scales measured, the share is interpolated in log scale
    assert N._needle_scale([16, 32, 64], [0.0, 0.03, 0.07]) == pytest.approx(32 * 2 ** 0.5)
    assert N._needle_scale([16, 32, 64], [0.2, 0.01, 0.01]) == 0.0  # the smallest is noise
    # where the smallest scale passes too, the scale is the smallest, however they compare
    assert N._needle_scale([16, 32, 64], [0.06, 0.07, 0.07]) == 16.0
    assert N._needle_scale([16, 32, 64], [0.07, 0.06, 0.07]) == 16.0
    # elongated small neighbourhoods that turn into disks further out (a scan pattern:
    # plane.laz has 65% needles at 16 points, 6% at 32, 1% beyond) are not thin parts
    assert N._needle_scale([16, 32, 64, 128], [0.65, 0.06, 0.01, 0.01]) == 0.0


def test_a_sparse_cloud_whose_noise_is_as_wide_as_its_parts_is_cleaned():
    # PU-Net chair, 10K points, isotropic noise of 2% of the radius: the slats look like a
    # flat noisy plane at every scale measured, so neither the feature nor the flat-plane
    # cap acted and K was 70 (RMSE 6.41 vs input 7.45 in 1e-3 d_bb, PU-Net Chamfer worse
    # than the input's); the needle scale (51) caps it at 20: 3.98 (Laplacian's best: 3.79)
    _, res, before, after = _punet_chair(0.02)
    assert res.params.k <= 30
    assert after < 0.6 * before, f"RMSE {after:.4g} vs input {before:.4g}"


def test_k_goes_under_its_floor_only_where_the_flat_plane_crossing_comes_that_early():
    # a cap that asks for less than K_MIN gives K_MIN (the planes' estimates need the
    # points: the cube at 0.5% loses at K 16, RMSE 1.16 -> 1.34, fandisk at 18, 1.41 ->
    # 1.50) ...
    feature = _estimate(feature_k=16)
    assert auto_k(feature, 10_000) == N.K_MIN
    late = _estimate(crossing_k=60)
    assert auto_k(late, 10_000) == N.K_MIN  # the crossing cap asks for 12: still the floor
    # ... unless the cloud stops looking like a flat noisy plane within K_MIN / 2 / 0.2 = 50
    # points (the PU-Net chair and camel at 10K points and 1%: crossing 45): there the
    # floor itself straddles thin parts, and K goes down to the smallest scale measured
    early = _estimate(crossing_k=45)
    assert auto_k(early, 10_000) == N.THIN_K_MIN == N.SCALES[0]
    assert N.CROSSING_FRACTION * 45 <= N.K_MIN / 2 < N.CROSSING_FRACTION * 60


def test_the_feature_scale_is_read_between_the_scales_measured():
    # the spread of the thickness is measured at doubling scales; its minimum is placed by
    # the parabola through the three around it (in log scale), which for a parabola is exact
    for vertex in (-0.4, 0.0, 0.3):
        y = [(x - vertex) ** 2 + 1.0 for x in (-1.0, 0.0, 1.0)]
        assert N._vertex_offset(*y) == pytest.approx(vertex)
    assert N._vertex_offset(1.0, 1.0, 1.0) == 0.0  # flat: no refinement
    assert N._vertex_offset(float("inf"), 1.0, 2.0) == 0.0  # a scale of zero thickness
    est = _estimate(feature_k=200)
    assert auto_k(est, 10_000) == round(N.FEATURE_FRACTION * 200)


@pytest.mark.parametrize("shape, low, high", [
    ("two_planes", N.FACET_HIGH, None),   # two faces: all but the crease's normals agree
    ("cube", N.FACET_LOW, N.FACET_HIGH),  # six faces
    ("sphere", None, 1.5),                # no two normals alike: a uniform spread
])
def test_the_facet_statistic_tells_flat_faces_from_curved_surfaces(shape, low, high):
    from mrpca.core import synthetic
    pts = getattr(synthetic, shape)(20_000, noise=0.02, seed=5).points
    density = estimate_noise(pts - pts.mean(axis=0), len(pts)).facet_density
    assert low is None or density > low, f"{shape}: {density:.2f}"
    assert high is None or density < high, f"{shape}: {density:.2f}"


def test_flat_faces_get_wider_neighbourhoods_by_the_facet_gain():
    # K from the caps (here the feature cap, 150), then the gain: none on curved surfaces
    # (the sphere along the normals at 2% loses at 1.3x, RMSE 2.80 -> 2.96), up to 1.5x on
    # flat faces (planes150 1%: 0.69 -> 0.59), growing with log density between (the cube at
    # 0.5%, density 9.9: 1.16 -> 1.05 at 1.3x)
    def k(density, feature_k=200, sigma=3.0):
        return auto_k(_estimate(sigma, feature_k=feature_k, facet_density=density), 100_000)
    assert k(0.0) == k(1.0) == k(N.FACET_LOW) == 150
    assert k(np.sqrt(N.FACET_LOW * N.FACET_HIGH)) == round(150 * (1 + N.FACET_GAIN) / 2)
    assert k(N.FACET_HIGH) == k(1000.0) == round(150 * N.FACET_GAIN)
    assert k(N.FACET_HIGH, feature_k=16) == round(N.K_MIN * N.FACET_GAIN)  # on the floor
    assert k(N.FACET_HIGH, feature_k=0, sigma=4.0) == N.K_MAX  # noise law 325: capped
    gains = [N.facet_gain(d) for d in np.geomspace(1.0, 100.0, 30)]
    assert gains == sorted(gains)


def test_flat_faces_get_more_outer_iterations_and_curved_surfaces_keep_six():
    # flat faces and creases keep gaining from further iterations where curved surfaces
    # lose shape (cube 1% RMSE 1.78 -> 1.64 from 6 to 8, planes140 1% edge RMSE 1.39 ->
    # 1.17; the PU-Net camel at 2% 8.24 after three, 8.79 after six)
    from mrpca.core.mrpca import CloudFrame

    def est(density):
        return _estimate(facet_density=density)
    assert N.auto_iterations(est(1.2)) == N.auto_iterations(est(N.FACET_LOW)) == 6
    assert N.auto_iterations(est(1.01 * N.FACET_LOW)) == N.auto_iterations(est(80.0)) == 8
    # thin parts (a needle scale) on a curved cloud: 4, each further iteration pulling the
    # two sides of a slat together (the PU-Net chair 10K at 1%, PU-Net Chamfer over the
    # best filter 1.026 at six, 0.971 at four); flat faces keep their 8
    assert N.auto_iterations(_estimate(facet_density=1.2, needle_k=80)) == 4
    assert N.auto_iterations(_estimate(facet_density=80.0, needle_k=80)) == 8
    from mrpca.core import synthetic
    for cloud, want in ((synthetic.two_planes(20_000, noise=0.01, seed=2), 8),
                        (synthetic.sphere(20_000, noise=0.01, seed=2), 6)):
        frame = CloudFrame.of(cloud.points, Params())
        assert frame.resolve(Params()).iterations == want
        assert frame.resolve(Params(iterations=3)).iterations == 3  # explicit: kept


def test_the_facet_statistic_reads_nothing_into_tiny_or_degenerate_clouds():
    # with few centres one shared normal is already a "face", and a cluster or a line has
    # no plane: no statistic, so no gain and 6 iterations
    rng = np.random.default_rng(0)
    blob = rng.normal(size=(200, 3))
    line = np.column_stack([np.linspace(0, 1, 5000), np.zeros(5000), np.zeros(5000)])
    line += rng.normal(scale=1e-9, size=line.shape)
    clusters = np.repeat(rng.normal(size=(5, 3)), 1000, axis=0)
    clusters += rng.normal(scale=1e-12, size=clusters.shape)
    for pts in (blob, line, clusters):
        est = estimate_noise(pts - pts.mean(axis=0), len(pts))
        assert est.facet_density < N.FACET_LOW, est
        assert N.auto_iterations(est) == N.ITERATIONS


@pytest.mark.parametrize("copies", [2, 3])
def test_a_cloud_of_every_point_stored_several_times_is_denoised_as_once(copies):
    # merged scans and photogrammetry exports repeat points exactly (of the shared LAS
    # files, lion_takanawa.copc.laz holds 1.24 points per position, plane.laz 1.54):
    # read from the duplicates the spacing is about zero and the noise half, and K came
    # out 16 instead of 118 at 2 copies of 4000 points, the output almost as noisy as the
    # input (here 2000 points: K 84, 168 and 252)
    from mrpca.core import synthetic

    c = synthetic.two_planes(2000, angle=150, noise=0.01, seed=0)
    once = denoise(c.points)
    many = denoise(np.repeat(c.points, copies, axis=0))
    assert many.frame.noise.copies == copies
    assert many.frame.noise.sigma == once.frame.noise.sigma
    assert many.frame.noise.spacing == once.frame.noise.spacing
    assert many.params.k == copies * once.params.k
    rmse = [metrics.rmse(c.surface.distance(r.positions)) for r in (once, many)]
    assert rmse[1] < 1.05 * rmse[0], rmse


@pytest.fixture
def small_sample(monkeypatch):
    """MAX_SAMPLE at 100K, so that clouds of a tenth the size take the path of clouds
    over 1M points (a sample of about one point in the stride)."""
    monkeypatch.setattr(N, "MAX_SAMPLE", 100_000)
    return N.MAX_SAMPLE


def test_a_cloud_over_the_sample_size_stored_twice_still_counts_its_copies(small_sample):
    """Past MAX_SAMPLE points the estimate reads a subsample. One of every s-th id held
    both copies of a point only where both ids were multiples of s: a cloud of every point
    twice, each copy beside the other, read as having no duplicates, and K was the cloud
    once's where it needs about twice that (at 1M points: K 400, the K_MAX clip, instead
    of 736); the sample now holds a position with all its copies. (K 296 here against the
    cloud once's 147; 240 while the sample was scattered positions, half as dense, that
    read the cloud's scales a little differently.)"""
    from mrpca.core import CloudFrame, synthetic

    c = synthetic.two_planes(small_sample // 2 + 10_000, 150.0, noise=0.003, seed=0).points
    once = CloudFrame.of(c, Params())
    many = CloudFrame.of(np.repeat(c, 2, axis=0), Params())
    assert many.noise.stride == 2 and many.noise.copies == 2
    assert many.k >= 1.5 * once.k, (many.k, once.k)

def test_the_sample_is_about_one_point_in_the_stride_and_picks_positions():
    rng = np.random.default_rng(0)
    local = rng.normal(size=(200_000, 3))
    for stride in (1, 3, 20):
        share = N.in_sample(local, stride).mean()
        assert share == pytest.approx(1 / stride, rel=0.05)
    # a chunk picks what the whole picks; -0.0 is 0.0
    whole = N.in_sample(local, 7)
    assert np.array_equal(np.concatenate([N.in_sample(local[:1234], 7),
                                          N.in_sample(local[1234:], 7)]), whole)
    zeros = np.zeros((64, 3))
    zeros[::2] = -0.0
    assert len(set(N.in_sample(zeros, 2))) == 1
    # whole cells: about one in the stride, each in the sample whole or not at all
    cells = N.Cells(side=0.05)
    hit = N.in_sample(local, 7, cells)
    assert hit.mean() == pytest.approx(1 / 7, rel=0.1)
    index = np.floor(local / cells.side + 0.5).astype(np.int64)
    _, first, inverse = np.unique(index, axis=0, return_index=True, return_inverse=True)
    assert np.array_equal(hit, hit[first][inverse.reshape(-1)])


@pytest.mark.parametrize("picked", [True, False])
def test_one_position_stored_very_often_is_one_position_in_the_sample_or_not(small_sample,
                                                                             picked):
    """A scanner's missing returns stored at one place: all its copies are in the sample
    or none is (in_sample). Read from the point count, or from the sample's share of
    copies, either way would swing the spacing (0.76 of the cloud's here where the sample
    misses the position, at 1M points); the sample is whole cells of the cloud, whose
    spacing is the cloud's whatever one position repeats (0.995 of it here, whether the
    position is in the sample or not)."""
    from mrpca.core import CloudFrame, synthetic

    c = synthetic.two_planes(small_sample * 6 // 10, 150.0, noise=0.003, seed=1).points
    local = c - 0.5 * (c.min(axis=0) + c.max(axis=0))
    n = len(c) + len(c) * 3 // 4
    # the cloud's cells: its distinct positions', c's
    rows = N.in_sample(c, N.cell_every(n))  # the copies add no position
    hit = N.in_sample(local, 2, N.patch_cells(local[rows], N.cell_every(n),
                                              c.min(axis=0), c.max(axis=0)))
    heavy = c[np.flatnonzero(hit == picked)[0]]
    cloud = np.vstack([c, np.repeat(heavy[None], n - len(c), axis=0)])
    assert N.sample_stride(len(cloud)) == 2
    once = CloudFrame.of(c, Params()).noise
    many = CloudFrame.of(cloud, Params()).noise
    assert many.copies == 1.0 and many.cell > 0 and many.sample < len(c)
    assert many.spacing == pytest.approx(once.spacing, rel=0.05)
