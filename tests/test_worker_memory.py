"""Memory follows the tile, not the cloud: a file of 20 tiles is denoised with every
process (the driver and both workers) growing by at most 4 KB per tile point plus 40 MB
over its idle size. The in-memory core needs about 0.7 KB per *cloud* point (14 KB per
tile point at 20 tiles), so holding the cloud anywhere would break the bound."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.core import Params
from mrpca.worker import denoise_file, local_client

TILE = 25_000
PER_TILE_POINT = 4_000   # bytes
FIXED = 40_000_000       # bytes


def synthetic_laz(path, n: int, seed: int) -> None:
    """A rolling terrain of n points, about 4 per square unit, with an intensity."""
    laspy = pytest.importorskip("laspy")
    rng = np.random.default_rng(seed)
    side = np.sqrt(n / 4.0)
    x, y = rng.random(n) * side, rng.random(n) * side
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales, header.offsets = [0.001] * 3, [0.0] * 3
    las = laspy.LasData(header)
    las.x, las.y = x, y
    las.z = 3 * np.sin(x / 17) * np.cos(y / 23) + 0.05 * rng.standard_normal(n)
    las.intensity = rng.integers(0, 1000, n).astype(np.uint16)
    las.write(path)


def _status(field: str) -> int:
    with open("/proc/self/status") as f:
        line = next(ln for ln in f if ln.startswith(field + ":"))
    return int(line.split()[1]) * 1024


def resident() -> int:
    return _status("VmRSS")


def peak() -> int:
    return _status("VmHWM")


def reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # VmHWM := VmRSS


def test_peak_memory_of_every_process_follows_the_tile_not_the_cloud(tmp_path):
    src, warm = tmp_path / "cloud.laz", tmp_path / "warm.laz"
    synthetic_laz(src, 20 * TILE, seed=0)
    synthetic_laz(warm, 12_000, seed=1)
    # every automatic choice given (K, the two noise figures, the weights' similarity and
    # normals, the crease step, the two-sides test, the spreading moves and the bilateral
    # pass, one given so that its stage is measured too): the driver's noise estimate (a
    # fixed cost of its capped subsample, whatever the cloud's size) is not what this
    # test measures
    params = Params(k=10, iterations=1, boundary_blur=0.005, curvature_sigma=0.005,
                    sigma_theta=15, similarity="angle", normal_source="best", crease_k=0,
                    side_gate=0, spread_iterations=0, bilateral_passes=1)
    with local_client(2) as client:
        # imports and compiled kernels are part of the idle size, not of the run
        denoise_file(warm, tmp_path / "w.laz", params, client=client, tile_points=3_000)
        client.run(reset_peak)
        reset_peak()
        idle = {"driver": resident(), **client.run(resident)}
        got = denoise_file(src, tmp_path / "out.laz", params, client=client,
                           tile_points=TILE)
        peaks = {"driver": peak(), **client.run(peak)}
    assert got.tiles == 20 and len(peaks) == 3
    bound = PER_TILE_POINT * TILE + FIXED
    grown = {who: peaks[who] - idle[who] for who in peaks}
    assert max(grown.values()) <= bound, f"peak growth (bytes) {grown} above {bound}"
