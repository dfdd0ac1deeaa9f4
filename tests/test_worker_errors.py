"""Bad input to the worker gives one clear error (an MRPCAError naming what is wrong)
before any work, never a traceback from deep inside a task or a half-written output."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import Params, synthetic
from mrpca.core.errors import CorruptInput, InvalidInput, InvalidParameters
from mrpca.worker import ClusterUnavailable, denoise_file, denoise_tiled

PARAMS = Params(k=10, iterations=1)


@pytest.mark.parametrize("options, message", [
    (dict(tile_points=0), "tile_points must be an integer >= 1, got 0"),
    (dict(split="4d"), "split must be one of auto, 2d, 3d, got '4d'"),
    (dict(halo=-1.0), "halo must be a number > 0"),
    (dict(workers=0, tile_points=500), "workers must be an integer >= 1, got 0"),
])
def test_bad_tiling_options_are_rejected_with_reason(options, message):
    pts = synthetic.cube(2_000, seed=0).points
    with pytest.raises(InvalidParameters, match=message.replace("(", r"\(")):
        denoise_tiled(pts, PARAMS, **options)


def test_non_finite_points_are_rejected_with_their_index():
    pts = synthetic.cube(2_000, seed=0).points
    pts[5, 1] = np.nan
    with pytest.raises(InvalidInput, match="first at index 5"):
        denoise_tiled(pts, PARAMS, tile_points=500)


def test_truncated_laz_is_rejected_with_reason_and_no_output(tmp_path):
    data = shared_file("las/simple.laz").read_bytes()
    src = tmp_path / "cut.laz"
    src.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptInput, match="truncated"):
        denoise_file(src, tmp_path / "out.laz", PARAMS, tile_points=300)
    assert not (tmp_path / "out.laz").exists()


def test_unreachable_scheduler_is_reported_with_its_address():
    pts = synthetic.cube(2_000, seed=0).points
    with pytest.raises(ClusterUnavailable, match="tcp://127.0.0.1:9"):
        denoise_tiled(pts, PARAMS, scheduler="tcp://127.0.0.1:9", tile_points=500)
