"""Speed of the core engine: seconds, peak memory, cost per neighbourhood-iteration.

Each case runs in a fresh process (so its peak RSS is its own) on a synthetic two-plane
cloud with noise 1% of d_bb, at the issue's settings K=30, r=5, t=50, tol=1e-6, for
the default algorithm at those settings (exact block updates, local-PCA start, local
lambda scale, best-fit normals) and for the faithful one (the paper's Algorithm 1 and
2 as written). "Unit" is the time of one scipy cKDTree build plus query(k=K) on the same
cloud, a machine-independent yardstick.

    python benchmarks/speed.py                 # N = 25K, 100K, 400K
    python benchmarks/speed.py --n 1000000     # one size (e.g. the 1 GB RSS check)
    python benchmarks/speed.py --engine numpy  # the batched-numpy path instead of numba

The first compile of the numba kernels is done (and cached) before timing.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

SETTINGS = dict(k=30, iterations=5, rpca_iters=50, tol=1e-6)


def _case(n: int, mode: str, engine: str) -> dict:
    import numpy as np
    from mrpca.core import Params, denoise, synthetic
    from scipy.spatial import cKDTree

    cloud = synthetic.two_planes(n, 150.0, noise=0.01, seed=1)
    make = Params.faithful if mode == "faithful" else Params
    params = make(**SETTINGS, engine=engine)
    denoise(cloud.points[:2000], params.replace(iterations=2))  # compile / load the cache
    t0 = time.perf_counter()
    cKDTree(cloud.points).query(cloud.points, k=params.k, workers=-1)
    unit = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = denoise(cloud.points, params)
    seconds = time.perf_counter() - t0
    nbh_iters = sum(s.rpca_iters_mean * n for s in res.stats)
    d = cloud.surface.distance(res.positions)
    return dict(n=n, mode=mode, engine=engine, seconds=seconds, unit=unit,
                ns_per_nbh_iter=seconds * 1e9 / nbh_iters,
                rpca_iters=[round(s.rpca_iters_mean, 1) for s in res.stats],
                rmse=float(np.sqrt(np.mean(d * d)) / cloud.d_bb))


def _run_child(n: int, mode: str, engine: str) -> dict:
    proc = subprocess.Popen([sys.executable, __file__, "--child", str(n), mode, engine],
                            stdout=subprocess.PIPE, text=True)
    out = proc.stdout.read()
    _, status, usage = os.wait4(proc.pid, 0)
    if status != 0:
        raise SystemExit(f"case n={n} {mode} failed (status {status})")
    row = json.loads(out)
    row["peak_rss_mb"] = usage.ru_maxrss / 1024.0  # Linux: kilobytes
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.speed",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, action="append",
                    help="cloud size (repeatable; default 25K, 100K, 400K)")
    ap.add_argument("--mode", choices=("default", "faithful"), action="append")
    ap.add_argument("--engine", choices=("numba", "numpy"), default="numba")
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        n, mode, engine = args.child
        print(json.dumps(_case(int(n), mode, engine)))
        return 0
    rows = [_run_child(n, mode, args.engine)
            for n in (args.n or [25_000, 100_000, 400_000])
            for mode in (args.mode or ["default", "faithful"])]
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(f"K={SETTINGS['k']} r={SETTINGS['iterations']} t={SETTINGS['rpca_iters']} "
          f"tol={SETTINGS['tol']:g}, engine {args.engine}, {os.cpu_count()} cores")
    print(f"{'N':>9} {'mode':>9} {'seconds':>8} {'x unit':>7} {'ns/nbh-it':>9} "
          f"{'RSS MB':>7} {'RMSE/d_bb':>9}  RPCA iterations per outer iteration")
    for r in rows:
        print(f"{r['n']:>9} {r['mode']:>9} {r['seconds']:>8.2f} {r['seconds'] / r['unit']:>7.1f}"
              f" {r['ns_per_nbh_iter']:>9.1f} {r['peak_rss_mb']:>7.0f} {r['rmse']:>9.2e}  "
              f"{r['rpca_iters']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
