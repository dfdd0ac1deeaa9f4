"""A study with an oracle: would a smaller K where the surface bends sharply help?

    python -m benchmarks.oracle_k                  # the organic rows behind on edge RMSE
    python -m benchmarks.oracle_k --cases "spot nrm 1.0%,stanford-bunny nrm 1.0%"

The notes (docs/benchmarks/README.md) had named a per-point K, chosen from the local
curvature against the noise, as the lead for the organic meshes' rows. This bounds what
such a choice could give, with the true curvature: the default is run once with its K
and once with K / 2, and each point takes the second run's position where |H| r_K (the
mean curvature of the noise-free surface at its clean position, from a quadric fitted to
its 30 nearest clean points, times the distance to its K-th nearest) is above a
percentile of the cloud's. Printed: each figure over the best baseline (< 1 ahead) for
K, K / 2, and the mixture at the 50th, 70th, 85th and 95th percentiles.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params, denoise  # noqa: E402
from mrpca.core.curvature import mean_curvature  # noqa: E402

from benchmarks.accuracy import case_from  # noqa: E402
from benchmarks.recentre import fmt, margins, table_cases  # noqa: E402
from benchmarks.scoring import Output, prepare, score  # noqa: E402

CASES = ("punet_camel iso 1.0%", "spot nrm 1.0%", "punet_camel nrm 1.0%",
         "punet_camel 10K iso 2.0%r", "stanford-bunny nrm 1.0%", "fandisk nrm 1.0%")
PERCENTILES = (50, 70, 85, 95)


def bend(clean: np.ndarray, normals: np.ndarray, k: int) -> np.ndarray:
    """|H| x r_K at each clean point: how far its K-ball bends off a plane, in units of
    its own radius."""
    tree = cKDTree(clean)
    _, idx = tree.query(clean, 30, workers=-1)
    n = np.nan_to_num(normals)
    H = np.abs(np.nan_to_num(mean_curvature(clean[idx], n, np.ones(idx.shape, bool))))
    return H * tree.query(clean, [k], workers=-1)[0][:, 0]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default=",".join(CASES), help="comma-separated labels")
    args = ap.parse_args(argv)
    for key, label, base in table_cases([c.strip() for c in args.cases.split(",")]):
        truth = prepare(case_from(key))
        pts = truth.cloud.points
        full = denoise(pts, Params())
        k = full.params.k
        half = denoise(pts, Params(k=max(8, k // 2)))
        q = bend(truth.cloud.clean, truth.cloud.normals, k)

        def ev(pos, full=full, truth=truth, base=base):
            row = score(truth, Output(pos, full.normals, np.arange(len(pos))), 0.0)
            return fmt(margins(row, base))

        print(f"{label} K {k} | K: {ev(full.positions)} | K/2: {ev(half.positions)}")
        for p in PERCENTILES:
            sel = q > np.percentile(q, p)
            mix = np.where(sel[:, None], half.positions, full.positions)
            print(f"    K/2 on the {100 - p}% that bend most: {ev(mix)}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
