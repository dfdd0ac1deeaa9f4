"""Each departure from the paper, measured: a ladder of settings from the faithful
algorithm to the default, one change at a time, on the headline cases.

    python benchmarks/ablation.py            # planes 150 deg at 1% and 2%, fandisk at 1%
    python benchmarks/ablation.py --quick    # planes 150 deg at 1% only

Prints RMSE and edge RMSE to the true surface (1e-3 x d_bb), mean RPCA iterations and
seconds per case and step, plus the rotation test: the same cloud turned by a random
rotation, result turned back, max deviation from the unrotated result.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params, denoise, synthetic  # noqa: E402

from benchmarks import datasets as D  # noqa: E402

#: (label, parameters): each step changes one thing from the step before
LADDER = [
    ("faithful (the paper as written)", Params.faithful()),
    ("+ local-PCA start, exact blocks", Params.faithful(init="pca", solver="exact")),
    ("+ lambda0 d/sqrt(N), d rotation-free", Params.faithful(init="pca", solver="exact",
                                                            scale="rms")),
    ("+ K=100, sigma_theta=30, r=10 (tuned)", Params.faithful(
        init="pca", solver="exact", scale="rms", k=100, sigma_theta=30, iterations=10)),
    ("+ lambda in local noise units (1.5)", Params.faithful(
        init="pca", solver="exact", scale="local", lambda0=1.5, k=100, sigma_theta=30,
        iterations=10)),
    ("+ best-fit normals, sigma_theta=15, r=6", Params.faithful(
        init="pca", solver="exact", scale="local", lambda0=1.5, k=100, sigma_theta=15,
        iterations=6, normal_source="best")),
    ("+ K from noise and features", Params(solver="exact")),
    ("default (+ irls solver)", Params()),
]

CASES = [D.Case("planes150", sigma=0.01), D.Case("planes150", sigma=0.02),
         D.Case("fandisk", sigma=0.01)]


def _random_rotation(seed: int) -> np.ndarray:
    q, r = np.linalg.qr(np.random.default_rng(seed).standard_normal((3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def run_case(case: D.Case, rotate: bool) -> list[tuple]:
    cloud = D.make_cloud(case)
    d_bb = cloud.d_bb
    edge = synthetic.crease_distance(cloud.clean, cloud.creases) < 2 * cloud.sigma

    def rmse(p, m=slice(None)):
        d = cloud.surface.distance(p[m])
        return float(np.sqrt(np.mean(d * d)) / d_bb * 1e3)

    rows = [("input", rmse(cloud.points), rmse(cloud.points, edge), 0.0, 0.0, None, None)]
    R = _random_rotation(7)
    for label, params in LADDER:
        t0 = time.perf_counter()
        res = denoise(cloud.points, params)
        sec = time.perf_counter() - t0
        iters = float(np.mean([s.rpca_iters_mean for s in res.stats]))
        dev = None
        if rotate:
            turned = denoise(cloud.points @ R.T + 1e6, params)
            back = (turned.positions - 1e6) @ R
            dev = float(np.abs(back - res.positions).max() / d_bb)
        rows.append((label, rmse(res.positions), rmse(res.positions, edge), iters, sec,
                     res.params.k, dev))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ablation",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="planes 150 deg at 1%% only")
    ap.add_argument("--no-rotation", action="store_true", help="skip the rotation test")
    args = ap.parse_args(argv)
    for case in CASES[:1] if args.quick else CASES:
        print(f"\n{case.label} ({case.n} points)")
        print(f"  {'step':<42} {'RMSE':>6} {'edge':>6} {'K':>4} {'RPCA it':>7} "
              f"{'s':>6} {'rotation dev':>12}")
        for label, r, e, it, sec, k, dev in run_case(case, not args.no_rotation):
            dv = "" if dev is None else f"{dev:.1e}"
            print(f"  {label:<42} {r:>6.2f} {e:>6.2f} {k or '':>4} {it:>7.1f} {sec:>6.1f} "
                  f"{dv:>12}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
