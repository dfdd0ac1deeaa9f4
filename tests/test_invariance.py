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
    pos, nrm = _moved_result_gap(Params(k=20, iterations=3))
    assert pos <= 1e-8
    assert nrm <= NORMAL_TOL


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
