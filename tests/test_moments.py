"""Exact whole-cloud sums: the frame of a cloud streamed in chunks (a file cut into tiles)
is the frame of the same cloud in memory, bit for bit, so the two runs' lambda (and
their results) agree for ``scale='rms'`` too."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mrpca.core import CloudFrame, Params
from mrpca.core.io import read_cloud
from mrpca.core.moments import CloudMoments, ExactSum
from mrpca.worker.ingest import ingest_file
from mrpca.worker.storage import RunDir


def _awkward_values(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = rng.standard_normal(50_001) * 10.0 ** rng.integers(-40, 40, 50_001)
    v[::11] = 0.0
    v[3], v[4], v[5] = 5e-324, -2.5e-320, 1e300  # subnormals and a huge one
    return v


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_sum_is_the_correctly_rounded_sum_whatever_the_split(seed):
    v = _awkward_values(seed)
    want = math.fsum(v)  # correctly rounded
    whole = ExactSum().add(v).value()
    pieces = ExactSum()
    for start in range(0, len(v), 777):
        pieces.add(v[start:start + 777])
    backwards = ExactSum()
    for start in range(len(v), 0, -4096):
        backwards.add(v[max(0, start - 4096):start])
    assert whole == pieces.value() == backwards.value() == want


def test_exact_sum_refuses_non_finite_values():
    with pytest.raises(ValueError, match="finite"):
        ExactSum().add([1.0, np.nan])


def test_cloud_moments_do_not_depend_on_the_chunks():
    rng = np.random.default_rng(3)
    xyz = rng.standard_normal((20_000, 3)) * [3e5, 2e5, 10.0]  # UTM-like spread
    whole = CloudMoments().add(xyz)
    parts = CloudMoments()
    for start in range(0, len(xyz), 999):
        parts.add(xyz[start:start + 999])
    assert np.array_equal(whole.sum_, parts.sum_) and whole.sumsq == parts.sumsq
    # the plain float sum of the chunks does differ here: what made the frames differ
    naive = sum(xyz[s:s + 999].sum(axis=0) for s in range(0, len(xyz), 999))
    assert not np.array_equal(naive, xyz.sum(axis=0))


def _write_ply(path, pts):
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(pts)}\nproperty double x\nproperty double y\n"
            "property double z\nend_header\n").encode()
    path.write_bytes(head + np.ascontiguousarray(pts, "<f8").tobytes())


@pytest.mark.parametrize("tile_points", [700, 3_000, 50_000])
def test_streamed_frame_equals_the_in_memory_one(tmp_path, tile_points):
    rng = np.random.default_rng(4)
    pts = rng.random((12_000, 3)) * [5e3, 3e3, 40.0] + [5.4e5, 4.2e6, 120.0]
    src = tmp_path / "cloud.ply"
    _write_ply(src, pts)
    params = Params.paper()  # scale='rms': lambda from the RMS radius
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    ing = ingest_file(run, src, params, tile_points, "auto")
    mem = CloudFrame.of(read_cloud(src).points, params)
    assert ing.frame.rms_radius == mem.rms_radius
    assert ing.frame.lam == mem.lam
    assert ing.frame == mem


def test_streamed_frame_over_the_sample_size_equals_the_in_memory_one(tmp_path, monkeypatch):
    """Past MAX_SAMPLE points the noise estimate reads a subsample, picked chunk by chunk
    as the streamed file goes by (whole cells, their side read in the first pass), and
    kept as distinct positions with their counts (one position repeated throughout, as a
    scanner's missing returns, takes one row): the same estimate as from the cloud in
    memory. (MAX_SAMPLE at 100K: the path of clouds
    over 1M points, on a tenth the size.)"""
    from mrpca.core import noise

    monkeypatch.setattr(noise, "MAX_SAMPLE", 100_000)
    monkeypatch.setattr(noise, "CELL_SAMPLE", 7_000)  # cells read off one position in 15
    rng = np.random.default_rng(5)
    n = noise.MAX_SAMPLE + 5_000
    pts = np.c_[rng.random((n, 2)) * 1e3, rng.normal(0.0, 0.5, n)] + [5.4e5, 4.2e6, 120.0]
    pts[::7] = pts[3]  # the cloud's copies of one position, in every chunk
    pts[1::50] = pts[1]  # and of another
    src = tmp_path / "cloud.ply"
    _write_ply(src, pts)
    params = Params()  # k='auto': the frame holds the noise estimate
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    ing = ingest_file(run, src, params, 19_999, "auto")  # chunks of 19,999
    mem = CloudFrame.of(read_cloud(src).points, params)
    assert mem.noise.stride == 2 and mem.noise.cell > 0  # whole cells
    assert ing.frame == mem
