"""Scale benchmark: the tiled worker on synthetic aerial LAZ files, end to end.

Run from the repository root::

    python -m benchmarks.scale                       # the 2e7-point file (hours on 2 cores)
    python -m benchmarks.scale --n 1e6 --n 4e6       # what fits in a few minutes
    python -m benchmarks.scale --n 1e6 --iterations 2 --workers 1 --workers 2
    python -m benchmarks.scale --n 5e3 --workers 2 --tile-points 5000 --tile-points 30
    python -m benchmarks.scale --noise-sample --n 2e7 --n 1e8 --n 1e9 --n 1e10   # seconds

For each size N it writes a synthetic aerial LAZ (rolling terrain with flat-roofed
blocks: sharp edges, 4 points per square unit, noise 5 cm), then denoises it with
:func:`mrpca.worker.denoise_file` on a fresh embedded cluster of each worker count,
and prints one row per run:

* points/second end to end (two streaming passes in, every stage, the merge out) and
  the speed-up over one worker (target: >= 1.8x with 2 workers);
* halo overhead: halo points / owned points, averaged over the stages (target <= 15% at
  the default tile size of 1e6 points);
* peak resident memory of every process, driver and workers, from ``/proc`` (target:
  each < 2 GB for 2e7 points);
* microseconds per point, which stays flat when time is linear in N;
* busy: the stage tasks' own time over (workers x the stages' wall time), how well the
  graph keeps every worker fed (the speed-up also needs the cores to be free).

The machine's other load counts: quote the medians of several runs.
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mrpca.core import Params
from mrpca.worker import DEFAULT_TILE_POINTS, denoise_file, local_client

DENSITY = 4.0        # points per square unit
NOISE = 0.05         # standard deviation of z, units
WRITE_CHUNK = 1_000_000


def terrain(m: int, side: float, rng: np.random.Generator, x0: float = 0.0,
            y0: float = 0.0, side_y: float | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, z, roof) of ``m`` points of the synthetic terrain, uniform over the
    rectangle of ``side`` by ``side_y`` (default ``side``) units from (x0, y0) (DENSITY
    points per square unit where m = DENSITY x its area)."""
    x = x0 + rng.random(m) * side
    y = y0 + rng.random(m) * (side if side_y is None else side_y)
    z = 3 * np.sin(x / 37) * np.cos(y / 53)
    roof = (np.mod(x, 60) < 25) & (np.mod(y, 60) < 25)
    return x, y, z + 8.0 * roof + NOISE * rng.standard_normal(m), roof


def synthetic_aerial(path: Path, n: int, seed: int = 0) -> None:
    """Write an aerial-like LAZ of ``n`` points, streamed in chunks (bounded memory)."""
    import laspy

    side = math.sqrt(n / DENSITY)
    header = laspy.LasHeader(point_format=3, version="1.2")
    header.scales = [0.001] * 3
    header.offsets = [500_000.0, 4_000_000.0, 0.0]  # LAS-like offsets: the frame must cope
    with laspy.open(path, mode="w", header=header) as w:
        for i, start in enumerate(range(0, n, WRITE_CHUNK)):
            m = min(WRITE_CHUNK, n - start)
            rng = np.random.default_rng([seed, i])
            x, y, z, roof = terrain(m, side, rng)
            rec = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            rec.x, rec.y, rec.z = x + 500_000.0, y + 4_000_000.0, z
            rec.intensity = rng.integers(0, 4096, m).astype(np.uint16)
            rec.classification = np.where(roof, 6, 2).astype(np.uint8)
            w.write_points(rec)


def noise_sample(n: int, seed: int = 0) -> dict:
    """The noise estimate of the synthetic terrain of ``n`` points, made from the sample
    the default takes of it (whole cells, about one in ``sample_stride(n)``), with the
    terrain generated only in those cells: any n fits in memory, the cells hold what the
    whole cloud's would (the terrain is uniform at DENSITY per square unit). Beside it the
    estimate of scattered points, one in the stride (the sample before whole cells: a
    uniform terrain at DENSITY / stride, at most MAX_SAMPLE points)."""
    from mrpca.core import noise as N

    side = math.sqrt(n / DENSITY)
    rng = np.random.default_rng(seed)
    zc = 4.0  # the box's centre in z: the terrain spans about -3 to 11
    half = np.array([side / 2, side / 2, 7.2])
    # the positions the cells are read off (one in cell_every(n) by a hash): uniform too
    x, y, z, _ = terrain(n // N.cell_every(n), side, rng)
    grid = N.patch_cells(np.column_stack([x, y, z]) - [side / 2, side / 2, zc],
                         N.cell_every(n), -half, half)
    cell, stride = grid.side, N.sample_stride(n)
    assert not grid.crowded  # the terrain is even: no cell is split
    lo, count = math.floor(-side / 2 / cell + 0.5), math.ceil(side / cell) + 2
    i, j = np.meshgrid(np.arange(lo, lo + count), np.arange(lo, lo + count), indexing="ij")
    parts = []
    for k in range(math.floor((-3.5 - zc) / cell + 0.5), math.floor((11.5 - zc) / cell + 0.5) + 1):
        index = np.column_stack([i.ravel(), j.ravel(), np.full(i.size, k)])
        # the cells in_sample picks: those its hash picks for their centres
        for a, b, _ in index[N.in_sample(index * cell, stride, grid)]:
            xa = max((a - 0.5) * cell + side / 2, 0.0)
            xb = min((a + 0.5) * cell + side / 2, side)
            ya = max((b - 0.5) * cell + side / 2, 0.0)
            yb = min((b + 0.5) * cell + side / 2, side)
            if xa < xb and ya < yb:
                m = int(rng.poisson(DENSITY * (xb - xa) * (yb - ya)))
                x, y, z, _ = terrain(m, xb - xa, rng, xa, ya, yb - ya)
                p = np.column_stack([x - side / 2, y - side / 2, z - zc])
                parts.append(p[N._cell_index(p, cell)[:, 2] == k])
    sample = np.concatenate(parts)
    cells = N.estimate_noise(sample, n, cells=grid)
    m = min(n // stride, N.MAX_SAMPLE)
    x, y, z, _ = terrain(m, math.sqrt(m * stride / DENSITY), rng)
    scattered = N.estimate_noise(np.column_stack([x, y, z]) - [x.mean(), y.mean(), zc], n)
    return {"n": n, "stride": stride, "cell": cell, "cells": len(parts),
            "sample": len(sample), "sigma": cells.sigma, "spacing": cells.spacing,
            "k": N.auto_k(cells, n), "scattered_sigma": scattered.sigma,
            "scattered_k": N.auto_k(scattered, n)}


def _field(name: str) -> int:
    with open("/proc/self/status") as f:
        line = next(ln for ln in f if ln.startswith(name + ":"))
    return int(line.split()[1]) * 1024


def _peak() -> int:
    return _field("VmHWM")


def _reset_peak() -> None:
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")


def run_once(src: Path, dst: Path, params: Params, workers: int, tile_points: int,
             work_dir: Path) -> dict:
    """Denoise ``src`` on a fresh cluster of ``workers`` processes; time and memory."""
    with local_client(workers) as client:
        client.run(_reset_peak)
        _reset_peak()
        t0 = time.perf_counter()
        res = denoise_file(src, dst, params, client=client, tile_points=tile_points,
                           work_dir=work_dir)
        seconds = time.perf_counter() - t0
        worker_peaks = sorted(client.run(_peak).values())
    return {"n": res.count, "workers": workers, "tiles": res.tiles, "seconds": seconds,
            "k": res.params.k, "iterations": res.params.iterations,
            # the outer iterations' halos (a spreading move's, 10-NN balls, are narrower)
            "halo": statistics.fmean(res.halo_overhead[:res.params.iterations]),
            "reruns": res.reruns,
            "phases": res.phases,
            "driver_peak": _peak(), "worker_peaks": worker_peaks}


def print_table(rows: list[dict]) -> None:
    one = {r["n"]: r["seconds"] for r in rows if r["workers"] == 1}
    print("| N | workers | tiles | K | r | seconds | in / stages / out s | busy | points/s | "
          "speed-up | us/point | halo overhead | reruns | driver peak | worker peaks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        speed = f"{one[r['n']] / r['seconds']:.2f}x" if r["n"] in one else "-"
        peaks = ", ".join(f"{p / 1e9:.2f}" for p in r["worker_peaks"])
        ph = " / ".join(f"{r['phases'][k]:.0f}" for k in ("ingest", "stages", "merge"))
        busy = r["phases"]["tasks"] / (r["workers"] * r["phases"]["stages"])
        print(f"| {r['n']:.3g} | {r['workers']} | {r['tiles']} | {r['k']} | "
              f"{r['iterations']} | {r['seconds']:.1f} | {ph} | {100 * busy:.0f}% | "
              f"{r['n'] / r['seconds']:,.0f} | "
              f"{speed} | {1e6 * r['seconds'] / r['n']:.1f} | {100 * r['halo']:.1f}% | "
              f"{r['reruns']} | {r['driver_peak'] / 1e9:.2f} GB | {peaks} GB |")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scale",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, action="append",
                    help="points in the synthetic file (repeatable; default 2e7)")
    ap.add_argument("--workers", type=int, action="append",
                    help="worker counts to time (repeatable; default 1 and 2)")
    ap.add_argument("--tile-points", type=int, action="append",
                    help=f"target points per tile (repeatable; default {DEFAULT_TILE_POINTS:,})")
    ap.add_argument("--iterations", type=int, default=None,
                    help="outer iterations (default: the default parameters')")
    ap.add_argument("--k", type=int, default=None, help="neighbourhood size (default auto)")
    ap.add_argument("--work-dir", type=Path, default=None,
                    help="where the input, the output and the tile shards go")
    ap.add_argument("--noise-sample", action="store_true",
                    help="only the noise estimate's sample of each size, any size, in "
                    "seconds (the terrain made only where it is sampled): its sigma, "
                    "spacing and automatic K")
    args = ap.parse_args(argv)
    sizes = [int(n) for n in (args.n or [2e7])]
    if args.noise_sample:
        print(f"| N | stride | cell | cells | sample | sigma (true {NOISE}) | spacing | K "
              "| scattered one in the stride: sigma | K |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for n in sizes:
            r = noise_sample(n)
            print(f"| {n:.0e} | {r['stride']} | {r['cell']:.1f} | {r['cells']} | "
                  f"{r['sample']:,} | {r['sigma']:.4f} | {r['spacing']:.3f} | {r['k']} | "
                  f"{r['scattered_sigma']:.4f} | {r['scattered_k']} |", flush=True)
        return 0
    counts = args.workers or [1, 2]
    overrides = {k: v for k, v in (("iterations", args.iterations), ("k", args.k))
                 if v is not None}
    params = Params(**overrides)
    print(f"# scale benchmark: {platform.node()}, {os.cpu_count()} cores, python "
          f"{platform.python_version()}, params {params}", flush=True)
    rows = []
    with tempfile.TemporaryDirectory(prefix="mrpca-scale-", dir=args.work_dir) as tmp:
        tmp = Path(tmp)
        for n in sizes:
            src = tmp / f"aerial_{n}.laz"
            t0 = time.perf_counter()
            synthetic_aerial(src, n)
            print(f"# wrote {n:,} points in {time.perf_counter() - t0:.1f} s", flush=True)
            for tiles in args.tile_points or [DEFAULT_TILE_POINTS]:
                for w in counts:
                    rows.append(run_once(src, tmp / "out.laz", params, w, tiles,
                                         tmp / "work"))
                    print(f"# {rows[-1]}", flush=True)
            src.unlink()
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
