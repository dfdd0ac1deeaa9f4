"""The fit tolerance of the weights (``fit_ratio``): planes that fit far worse than a
point's best stop outvoting the planes of a crease's two sides (docs/algorithm.md, step 10).
"""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.core.synthetic import crease_distance
from mrpca.core.weights import CENTRE_FLOOR, fit_weights

INF = np.inf


def test_weights_keep_planes_within_the_tolerance_and_scale_the_rest_by_variance():
    fit = np.array([1.0, 5.0, 10.0])
    ref = np.full((3, 4), 2.0)                    # every column's best fit was 2
    g = fit_weights(fit, ref, 2.5)                # tolerance: 5
    assert (g[0] == 1.0).all()                    # 1 <= 5
    assert (g[1] == 1.0).all()                    # 5 <= 5: still within
    np.testing.assert_allclose(g[2, 1:], (5.0 / 10.0) ** 2)   # twice too thick: a quarter
    assert g[2, 0] == pytest.approx(0.25)         # the centre too (above the floor)


def test_plane_less_neighbourhoods_and_points_without_a_reference():
    fit = np.array([INF, INF, 0.0, 3.0])
    ref = np.array([[1.0, 1.0, INF],              # a point with a reference: no vote
                    [INF, INF, INF],              # nobody had a plane: nothing to compare
                    [0.0, 0.0, 0.0],              # an exact plane against exact planes
                    [0.0, 1.0, INF]])             # an exact plane was best: 3 is too thick
    g = fit_weights(fit, ref, 2.0)
    assert np.isfinite(g).all()
    assert g[0, 1] == 0.0 and g[0, 2] == 1.0
    assert g[0, 0] == CENTRE_FLOOR                # every point keeps an estimate
    assert (g[1] == 1.0).all()
    assert (g[2] == 1.0).all()
    assert g[3, 1] == pytest.approx((2.0 / 3.0) ** 2) and g[3, 2] == 1.0
    assert g[3, 0] == CENTRE_FLOOR


def _edge_and_faces(cloud, x):
    d = cloud.surface.distance(x) / (1e-3 * cloud.d_bb)
    t = crease_distance(cloud.clean, cloud.creases) / (0.01 * cloud.d_bb)
    rms = lambda m: float(np.sqrt((d[m] ** 2).mean()))  # noqa: E731
    return rms(t < 2), rms(t > 6)


@pytest.mark.parametrize("shape, k, gain", [("cube", 32, 0.88), ("octahedron", 58, 0.93)])
def test_creases_come_out_sharper_and_the_faces_no_worse(shape, k, gain):
    """Measured at 10K points, 1% noise (in 1e-3 d_bb), the rest of the defaults but the
    crease step (crease_k=0: the test is of the fit tolerance alone; K is fixed at what
    the automatic rule chose when it was first measured): edge RMSE cube 4.53 -> 3.29,
    octahedron 3.10 -> 2.63; faces more than 6 sigma from a crease 1.50 -> 1.48, 1.20 ->
    1.16. With the crease step of docs/algorithm.md step 13 the two overlap at the
    creases: 3.54 -> 2.86 and 2.55 -> 2.42."""
    cloud = getattr(synthetic, shape)(10000, noise=0.01, seed=3)
    off = _edge_and_faces(cloud, denoise(cloud.points, Params(k=k, fit_ratio=0, crease_k=0))
                          .positions)
    on = _edge_and_faces(cloud, denoise(cloud.points, Params(k=k, crease_k=0)).positions)
    assert on[0] <= gain * off[0], (on, off)
    assert on[1] <= 1.02 * off[1], (on, off)


def test_presets():
    assert Params().fit_ratio == 2.5
    assert Params.paper().fit_ratio == 2.5
    assert Params.faithful().fit_ratio == 0.0
    assert Params.table1("fandisk").fit_ratio == 0.0
    assert Params.faithful().is_faithful
