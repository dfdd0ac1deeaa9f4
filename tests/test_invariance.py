"""The default algorithm commutes with rigid motions; the paper's faithful one does not."""

from __future__ import annotations

from functools import cache

import numpy as np
from mrpca.core import Params, denoise, synthetic
from reference_mrpca import bbox_diagonal, sign_free_gap
from scipy.spatial.transform import Rotation

ROTATION = Rotation.random(random_state=7).as_matrix()
SHIFT = np.array([1e6, -2e6, 5e5])  # LAS-like offsets
# Positions must follow the motion to 1e-8 d_bb. Unit normals get a looser bound: at 2e6
# the moved input itself is rounded by ~1e-10 (1e-9 of a neighbourhood's radius), and a
# neighbourhood whose columns are mostly thresholded as outliers fits its plane to few
# points, which amplifies that rounding (measured: median 3e-10, worst 2e-7).
NORMAL_TOL = 1e-6


@cache
def _cloud() -> np.ndarray:
    pts = synthetic.two_planes(3000, 150.0, noise=0.01, outliers=0.02, seed=3).points
    pts.setflags(write=False)
    return pts


def _moved_result_gap(params: Params, rotation: np.ndarray = ROTATION) -> tuple[float, float]:
    """Run on the cloud and on its rotated and shifted copy; return the largest deviation
    of the second result from the moved first one (positions / d_bb, normals up to sign)."""
    pts = _cloud()
    here = denoise(pts, params)
    moved = denoise(pts @ rotation.T + SHIFT, params)
    pos = np.abs(moved.positions - (here.positions @ rotation.T + SHIFT)).max()
    return pos / bbox_diagonal(pts), sign_free_gap(moved.normals, here.normals @ rotation.T)


def test_default_result_moves_with_a_rotated_and_translated_cloud():
    # every step but the crease step, whose per-point decisions can tip on the moved
    # cloud's rounding (below)
    pos, nrm = _moved_result_gap(Params(k=20, iterations=3, crease_k=0))
    assert pos <= 1e-8
    assert nrm <= NORMAL_TOL


def test_the_crease_step_tips_on_rounding_for_few_points_by_little():
    """The crease step decides per point (a candidate, a gate, a member's face): on the
    moved cloud's 1e-10 rounding such a decision can tip. Measured on this roof: none of
    the 3000 points at K 20 (crease_k 40) nor at the automatic K 78; 10 at K 20, by up
    to 0.26 sigma, while a face the alternating fits left with one or two members took a
    normal made of rounding (it now keeps its plane). The bounds leave room for a tie."""
    pts = _cloud()
    params = Params(k=20, iterations=3)
    here = denoise(pts, params)
    moved = denoise(pts @ ROTATION.T + SHIFT, params)
    assert here.params.crease_k > 0
    gap = np.linalg.norm(moved.positions - (here.positions @ ROTATION.T + SHIFT), axis=1)
    gap /= bbox_diagonal(pts)
    assert (gap > 1e-8).mean() <= 0.001, (gap > 1e-8).sum()
    assert gap.max() <= 0.005


def test_faithful_mode_is_not_rotation_invariant():
    """Documents the paper's departure: U starts at [e1, e2] and lambda uses the
    axis-aligned box, so turning the cloud changes the result (not just rounding)."""
    pos, nrm = _moved_result_gap(Params.faithful(k=20, iterations=3))
    assert pos > 1e-3
    assert nrm > 1e-2


def test_faithful_mode_is_translation_invariant():
    pos, nrm = _moved_result_gap(Params.faithful(k=20, iterations=3), rotation=np.eye(3))
    assert pos <= 1e-8
    assert nrm <= NORMAL_TOL
