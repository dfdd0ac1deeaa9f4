"""A study, not the default: re-centre the output surface in the input's noise band.

    python -m benchmarks.recentre                         # every curved row of the table
    python -m benchmarks.recentre --cases "sphere nrm 2.0%,punet_camel nrm 2.0%"
    python -m benchmarks.recentre --mrpca-params '{"boundary_blur": 0}'

On curved surfaces the default's output sits inside the true surface where the noise is
along the normals (docs/algorithm.md, step 11). The input, though, is centred on the
surface there, so the bias can be read off the data: each output point's residual
r = (x - p) . n (input minus output along the output normal), its vector r n averaged
over the point's ``K2`` nearest output points whose normals lie within 20 degrees of its
own (unoriented), that average taken ``PASSES`` times (a wider, smoother kernel than one
pass over more points), and the point moved by its normal part. Points the run flags as
outliers (score over 0.5), and residuals over 3 measured sigmas, give nothing.

Printed per row of the accuracy table: each figure over the best baseline's (< 1 ahead),
the default's and the re-centred output's (``--scales``: fractions of the move), and at
the end the rows behind on some figure and the geometric means. The default's figures
are recomputed here and agree with the table's. docs/benchmarks/README.md quotes this
study (the item "re-centring the output").
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params, denoise  # noqa: E402

from benchmarks.accuracy import SCORED, case_from  # noqa: E402
from benchmarks.scoring import prepare  # noqa: E402
from benchmarks.table import check_labels, fmt, output_margins, table_cases  # noqa: E402

#: output neighbours averaged, and how many times
K2, PASSES = 200, 6
#: neighbours whose normal is further than this from the point's give nothing
GATE_DEG = 20.0
#: a residual over this many measured sigmas is an outlier's (gross outliers the run's
#: score leaves unflagged: 721 of the 1000 of the sphere's row at 5%)
CLIP = 3.0


def recentre(noisy: np.ndarray, out: np.ndarray, normals: np.ndarray,
             outlier: np.ndarray, sigma: float, k2: int = K2,
             passes: int = PASSES) -> np.ndarray:
    """The output ``out`` (N, 3) moved along ``normals`` by its smoothed residual;
    residuals over ``CLIP`` x ``sigma`` count as outliers' too."""
    _, idx = cKDTree(out).query(out, min(k2, len(out)), workers=-1)
    res = ((noisy - out) * normals).sum(1)
    outlier = outlier | ~(np.abs(res) <= CLIP * sigma)
    res = np.where(outlier, 0.0, res)
    gate = np.abs(np.einsum("nj,nkj->nk", normals, normals[idx]))
    w = (gate >= math.cos(math.radians(GATE_DEG))) & ~outlier[idx]
    wsum = np.maximum(w.sum(1), 1)[:, None]
    vec = res[:, None] * normals
    for _ in range(passes):
        vec = np.einsum("nk,nkj->nj", w.astype(float), vec[idx]) / wsum
    return out + (vec * normals).sum(1)[:, None] * normals


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.recentre",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated labels (default: every "
                    "row the default reads as curved)")
    ap.add_argument("--mrpca-params", default="{}", help="JSON of Params for the run")
    ap.add_argument("--scales", default="1", help="comma-separated fractions of the move "
                    "to score (1: the whole residual taken out)")
    args = ap.parse_args(argv)
    want = [c.strip() for c in args.cases.split(",") if c.strip()]
    check_labels(ap, want)
    params = Params.from_dict(json.loads(args.mrpca_params))
    scales = [float(x) for x in args.scales.split(",")]
    names = ["default", *(f"x{a:g}" for a in scales)]
    tally = {n: {"behind": 0, "log": dict.fromkeys(SCORED, 0.0),
                 "n": dict.fromkeys(SCORED, 0)} for n in names}
    for key, label, base in table_cases(want):
        truth = prepare(case_from(key))
        res = denoise(truth.cloud.points, params)
        moved = recentre(truth.cloud.points, res.positions, res.normals,
                         res.outlier_score > 0.5, res.frame.noise.measured_sigma)
        line = f"{label:34s}"
        outputs = [res.positions, *(res.positions + a * (moved - res.positions)
                                    for a in scales)]
        for name, pos in zip(names, outputs, strict=True):
            mg = output_margins(truth, pos, base, res.normals)
            t = tally[name]
            t["behind"] += any(v > 1 for v in mg.values())
            for f, v in mg.items():
                t["log"][f] += math.log(v)
                t["n"][f] += 1
            line += f" | {name}: {fmt(mg)}"
        print(line, flush=True)
    for name, t in tally.items():
        geo = {f: round(math.exp(t["log"][f] / t["n"][f]), 3) for f in SCORED if t["n"][f]}
        print(f"{name}: rows behind on some figure {t['behind']}; geometric means over the "
              f"best baseline {geo}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
