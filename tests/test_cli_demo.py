"""`mrpca demo`, the README's first command: a generated cloud through the tiled Dask path
on an embedded local cluster (real worker processes), with a before/after accuracy line
against the true surface."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest


def _demo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mrpca.service.cli", "demo", *args],
                          capture_output=True, text=True, timeout=600)


@pytest.mark.slow
def test_the_demo_denoises_through_tiles_and_reports_what_it_chose():
    run = _demo("--points", "8000", "--tiles", "2", "--workers", "2", "--json")
    assert run.returncode == 0, run.stderr
    fig = json.loads(run.stdout)
    assert fig["points"] == 8000 and fig["tiles"] >= 2, fig
    # two planes are flat faces: the facet gain's K and iteration count (docs/algorithm.md)
    assert isinstance(fig["k"], int) and fig["iterations"] == 8, fig
    assert fig["rmse_after"] < fig["rmse_before"] / 4, fig
    # the line a person reads, on another shape (small: only its words are checked)
    line = _demo("--points", "2000", "--tiles", "2", "--workers", "2", "--shape", "cube")
    assert line.returncode == 0, line.stderr
    assert "tiles, K=" in line.stdout and "x lower" in line.stdout, line.stdout


def test_the_demo_refuses_bad_options_with_a_message():
    run = _demo("--points", "10")
    assert run.returncode != 0 and "--points must be at least 1000" in run.stderr
    assert "Traceback" not in run.stderr
