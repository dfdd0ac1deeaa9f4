"""Shared fixtures: the ../shared/data folder beside the checkout, skipped when absent."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("MRPCA_SHARED_DATA", REPO.parent / "shared" / "data"))


def shared_file(rel: str) -> Path:
    """Path of a file in ../shared/data, or skip the test saying what is missing."""
    p = SHARED_DATA / rel
    if not p.exists():
        pytest.skip(f"shared test data not found: {p} (set MRPCA_SHARED_DATA or place "
                    f"../shared/data beside the checkout)")
    return p


@pytest.fixture
def shared():
    return shared_file


@functools.cache
def default_run(name: str):
    """``(cloud, denoise(cloud.points, Params()))`` for a 20K-point cloud that several
    tests score (each asks a different question of the same run, which takes 3-8 s):
    ``"planes150"``, two planes at 150 deg, and ``"sphere"``, the unit sphere, both with
    noise along the normals of 1% of d_bb, seed 0 (the benchmark's planes150 and sphere
    rows at 1%). Callers must not modify what they get."""
    from mrpca.core import Params, denoise, synthetic

    clouds = {"planes150": lambda: synthetic.two_planes(20_000, 150.0, noise=0.01, seed=0),
              "sphere": lambda: synthetic.sphere(20_000, noise=0.01, seed=0)}
    cloud = clouds[name]()
    result = denoise(cloud.points, Params())
    for array in (cloud.points, cloud.clean, cloud.normals, result.positions, result.normals,
                  result.outlier_score):
        array.setflags(write=False)  # a test that writes to them fails, not its neighbours
    return cloud, result
