"""Scale benchmark: the tiled worker on synthetic aerial LAZ files, end to end.

Run from the repository root::

    python -m benchmarks.scale                       # the 2e7-point file (hours on 2 cores)
    python -m benchmarks.scale --n 1e6 --n 4e6       # what fits in a few minutes
    python -m benchmarks.scale --n 1e6 --iterations 2 --workers 1 --workers 2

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
            x, y = rng.random(m) * side, rng.random(m) * side
            z = 3 * np.sin(x / 37) * np.cos(y / 53)
            roof = (np.mod(x, 60) < 25) & (np.mod(y, 60) < 25)
            z = z + 8.0 * roof + NOISE * rng.standard_normal(m)
            rec = laspy.ScaleAwarePointRecord.zeros(m, header=header)
            rec.x, rec.y, rec.z = x + 500_000.0, y + 4_000_000.0, z
            rec.intensity = rng.integers(0, 4096, m).astype(np.uint16)
            rec.classification = np.where(roof, 6, 2).astype(np.uint8)
            w.write_points(rec)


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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, action="append",
                    help="points in the synthetic file (repeatable; default 2e7)")
    ap.add_argument("--workers", type=int, action="append",
                    help="worker counts to time (repeatable; default 1 and 2)")
    ap.add_argument("--tile-points", type=int, default=DEFAULT_TILE_POINTS)
    ap.add_argument("--iterations", type=int, default=None,
                    help="outer iterations (default: the default parameters')")
    ap.add_argument("--k", type=int, default=None, help="neighbourhood size (default auto)")
    ap.add_argument("--work-dir", type=Path, default=None,
                    help="where the input, the output and the tile shards go")
    args = ap.parse_args(argv)
    sizes = [int(n) for n in (args.n or [2e7])]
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
            for w in counts:
                rows.append(run_once(src, tmp / "out.laz", params, w, args.tile_points,
                                     tmp / "work"))
                print(f"# {rows[-1]}", flush=True)
            src.unlink()
    print_table(rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
