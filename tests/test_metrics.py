"""The Chamfer distance and its two halves, as the benchmarks report them.

benchmarks/iterations.py splits the Chamfer distance into "to-surf" (how far the output
points are from the surface) and "cover" (how far the surface is from the output): the
notes explain the rows where mrpca is behind on Chamfer by the second, so the split must
say which of the two grew.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import synthetic
from mrpca.core.metrics import chamfer, chamfer_halves
from scipy.spatial.distance import cdist


def _grid(n: int) -> np.ndarray:
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    return np.column_stack([u.ravel(), v.ravel(), np.zeros(n * n)])


def test_the_halves_sum_to_the_chamfer_distance_and_tell_gaps_from_offsets():
    ref = _grid(101)                       # the true surface, sampled every 0.01
    rng = np.random.default_rng(0)
    pts = ref[rng.choice(len(ref), 4000, replace=False)]
    lifted = pts + [0.0, 0.0, 0.02]        # all points 0.02 off the surface
    half = pts[pts[:, 0] < 0.5]            # on the surface, half of it left without points
    to_surf, cover = chamfer_halves(lifted, ref)
    assert to_surf == pytest.approx(0.02, abs=1e-12)
    assert cover == pytest.approx(0.02, rel=0.25)   # + the gaps between the 4000 points
    # against distances computed the long way, every pair
    pair = cdist(lifted[:400], ref)
    small = chamfer(lifted[:400], ref)
    assert small == pytest.approx(pair.min(1).mean() + pair.min(0).mean(), rel=1e-12)
    to_surf, cover = chamfer_halves(half, ref)
    assert to_surf == 0.0
    assert cover > 0.1                     # the empty half is up to 0.5 from a point


def test_evaluate_measures_a_clean_sample_of_the_mesh_against_another_sample():
    # synthetic.from_mesh and evaluate's reference both drew seed 0: the same points, and
    # a clean cloud's Chamfer read 0 where an independent exact sample reads about 0.055
    from mrpca.core import synthetic
    from mrpca.core.io.mesh import read_truth
    from mrpca.core.metrics import TriangleSurface, evaluate

    surface = TriangleSurface(*read_truth(shared_file("meshes/fandisk.obj")))
    for seed in (0, 1, 7):
        clean = synthetic.from_mesh(surface, 20000, seed=seed).clean
        rep = evaluate(clean, surface.vertices, surface)
        assert rep.rmse < 1e-9
        assert rep.chamfer > 0.02, (seed, rep.chamfer)


@pytest.mark.parametrize("kw, match", [
    (dict(n=0), "n must be an integer >= 1"),
    (dict(n=100, noise=-0.01), "noise must be a finite number >= 0"),
    (dict(n=100, outliers=2.0), "outliers must be a fraction of n from 0 to 1"),
    (dict(n=100, noise_kind="gaussian"), "noise_kind must be 'normal' or 'isotropic'"),
])
def test_the_generators_refuse_arguments_outside_their_range(kw, match):
    # found by a user test: a negative noise ran (sigma < 0), n=0 was a numpy error
    from mrpca.core.errors import InvalidParameters

    for make in (synthetic.two_planes, synthetic.sphere, synthetic.cube):
        with pytest.raises(InvalidParameters, match=match):
            make(**kw)
    assert len(synthetic.two_planes(1000, outliers=0.1).points) == 1100  # n + the outliers
