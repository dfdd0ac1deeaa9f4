"""Bad input to the worker gives one clear error (an MRPCAError naming what is wrong)
before any work, never a traceback from deep inside a task or a half-written output."""

from __future__ import annotations

import re
import time

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import Params, synthetic
from mrpca.core.errors import CorruptInput, InvalidInput, InvalidParameters, MRPCAError
from mrpca.core.mrpca import min_points
from mrpca.worker import ClusterUnavailable, check_input, denoise_file, denoise_tiled

PARAMS = Params(k=10, iterations=1)


@pytest.mark.parametrize("options, message", [
    (dict(tile_points=0), "tile_points must be an integer >= 1, got 0"),
    (dict(split="4d"), "split must be one of auto, 2d, 3d, got '4d'"),
    (dict(halo=-1.0), "halo must be a finite number > 0"),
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


def test_unreachable_scheduler_is_reported_with_its_address(monkeypatch):
    monkeypatch.setenv("MRPCA_CONNECT_TIMEOUT", "1.5")  # the default waits 10 s
    pts = synthetic.cube(2_000, seed=0).points
    t0 = time.monotonic()
    with pytest.raises(ClusterUnavailable, match="tcp://127.0.0.1:9"):
        denoise_tiled(pts, PARAMS, scheduler="tcp://127.0.0.1:9", tile_points=500)
    assert time.monotonic() - t0 < 8, "MRPCA_CONNECT_TIMEOUT was not honoured"


@pytest.mark.parametrize("value", ["soon", "0", "-3", "nan"])
def test_a_bad_connect_timeout_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("MRPCA_CONNECT_TIMEOUT", value)
    pts = synthetic.cube(2_000, seed=0).points
    with pytest.raises(InvalidParameters, match=rf"^MRPCA_CONNECT_TIMEOUT must be a "
                                                rf"positive number of seconds, got '{value}'$"):
        denoise_tiled(pts, PARAMS, scheduler="tcp://127.0.0.1:9", tile_points=500)


def test_check_input_summarises_a_file_without_denoising(tmp_path):
    pts = synthetic.cube(3_000, seed=2).points
    src = tmp_path / "cube.xyz"
    np.savetxt(src, pts)
    got = check_input(src, PARAMS)
    assert (got.count, got.format, got.scanned) == (3_000, "xyz", True)
    np.testing.assert_array_equal(got.bounds.lo_array, pts.min(axis=0))
    np.testing.assert_array_equal(got.bounds.hi_array, pts.max(axis=0))
    header = check_input(src, PARAMS, scan=False)
    assert (header.count, header.scanned, header.bounds) == (3_000, False, None)
    assert list(tmp_path.iterdir()) == [src], "check_input wrote files"


def test_check_input_counts_non_finite_points_over_the_whole_file(tmp_path):
    pts = synthetic.cube(3_000, seed=2).points
    pts[[7, 2_500], [0, 2]] = [np.nan, np.inf]
    src = tmp_path / "bad.xyz"
    np.savetxt(src, pts)
    with pytest.raises(InvalidInput, match=r"^bad.xyz: 2 point\(s\) have NaN or infinite "
                                           r"coordinates \(first at index 7\)$"):
        check_input(src)
    assert check_input(src, scan=False).count == 3_000  # the header alone reads no point


@pytest.mark.parametrize("k, n, message", [
    (10, 9, "the cloud has 9 point(s); K=10 needs at least 10"),
    ("auto", 3, "the cloud has 3 point(s); K=auto needs at least 4"),
])
def test_check_input_refuses_too_few_points_for_k(tmp_path, k, n, message):
    params = Params(k=k, iterations=1)
    assert min_points(params) == int(message.rsplit(" ", 1)[1])
    src = tmp_path / "few.xyz"
    np.savetxt(src, synthetic.cube(n, seed=0).points)
    with pytest.raises(InvalidInput, match=f"^few.xyz: {re.escape(message)}$"):
        check_input(src, params)
    assert check_input(src).count == n  # without parameters no count is too small


def test_check_input_names_a_file_it_cannot_read(tmp_path):
    with pytest.raises(MRPCAError, match="nowhere.laz"):
        check_input(tmp_path / "nowhere.laz")
    data = shared_file("las/simple.laz").read_bytes()
    cut = tmp_path / "cut.laz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptInput, match="cut.laz.*truncated"):
        check_input(cut)
