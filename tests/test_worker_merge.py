"""The merge puts the owned points of every tile's last stage back in the input's order,
one id range at a time, whatever the tiles' ids look like."""

from __future__ import annotations

import numpy as np
import pytest
from mrpca.worker.merge import iter_merged, merge_arrays
from mrpca.worker.storage import OUT_DTYPE, RunDir, save_array


@pytest.mark.parametrize("layout", ["coherent", "scan-order", "with-empty-tiles"])
def test_every_range_gathers_each_point_once_from_the_tiles_that_hold_it(tmp_path, layout):
    """Tiles whose ids are one run each (a spatially sorted input), or spread over the
    whole cloud (an input in scan order), or tiles that own nothing: the ranges come
    out in id order with every point's own figures (found by review: the cuts of
    every tile for every range were kept, and read, whether the tile had points there
    or not)."""
    n, tiles, chunk = 5_000, 40, 170
    rng = np.random.default_rng(7)
    owner = {"coherent": np.arange(n) * tiles // n,
             "scan-order": rng.integers(0, tiles, n),
             "with-empty-tiles": rng.integers(0, tiles // 2, n) * 2}[layout]
    xyz = rng.random((n, 3))
    finals = {}
    for t in range(tiles):
        ids = np.flatnonzero(owner == t)
        rec = np.zeros(len(ids), OUT_DTYPE)
        rec["id"], rec["xyz"], rec["score"] = ids, xyz[ids], ids * 0.5
        rec["normal"] = np.c_[ids, -ids, ids * 2]
        save_array(tmp_path / f"t{t}.npy", rec)
        finals[t] = {"out": f"t{t}.npy"}
    run, origin = RunDir(tmp_path), np.array([10.0, -5.0, 2.0])
    parts = list(iter_merged(run, finals, n, origin, chunk))
    assert [p[0] for p in parts] == list(range(0, n, chunk))
    pos = np.concatenate([p[1] for p in parts])
    np.testing.assert_array_equal(pos, xyz + origin)
    np.testing.assert_array_equal(np.concatenate([p[3] for p in parts]), np.arange(n) * 0.5)
    whole = merge_arrays(run, finals, n, origin)
    np.testing.assert_array_equal(whole[0], pos)
    np.testing.assert_array_equal(whole[1][:, 1], -np.arange(n))
