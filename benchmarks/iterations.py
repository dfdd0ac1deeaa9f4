"""The figures after every outer iteration: how many iterations each kind of surface wants.

    python -m benchmarks.iterations                       # the cases below, 8 iterations
    python -m benchmarks.iterations --cases "cube nrm 1.0%,stanford-bunny nrm 2.0%"
    python -m benchmarks.iterations --iterations 10 --mrpca-params '{"sigma_theta": 20}'

Cases are named by their label in the accuracy reports (``docs/benchmarks/accuracy.md``).
Each case runs once, through :func:`mrpca.core.denoise_steps`, and the cloud after each
iteration is scored like a report row (RMSE, Chamfer, edge RMSE in 1e-3 x d_bb; Chamfer
split into its halves: "to-surf", the mean distance from an output point to the nearest
reference sample of the true surface, and "cover", from a reference sample to the nearest
output point, which grows where parts of the surface are left without points); "move" is
the RMS distance the iteration moved the points, over the measured noise sigma. The
figures after an iteration k before the last are not those of a run with
``iterations=k``: a run's last iteration also makes the steps that only the last makes
(the crease step, the curvature correction; and the spreading moves after it), so the
last row is the run's result and the rows before it the clouds it passed through.
docs/benchmarks/README.md quotes this table (with an earlier default): smooth organic
shapes are best after 2-3 iterations, flat faces and creases keep gaining to 8.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params, denoise_steps  # noqa: E402
from mrpca.core.metrics import chamfer_halves  # noqa: E402

from benchmarks.accuracy import full_cases, punet_cases  # noqa: E402
from benchmarks.scoring import UNIT, Output, prepare, score  # noqa: E402

CASES = ("punet_camel nrm 2.0%", "stanford-bunny nrm 2.0%", "sphere nrm 1.0%",
         "armadillo nrm 1.0%", "spot nrm 1.0%", "cube nrm 1.0%", "octahedron nrm 0.5%",
         "planes150 nrm 1.0%", "fandisk nrm 1.0%")


def _cases() -> dict:
    return {c.label: c for c in full_cases() + punet_cases()}


def per_iteration(case, params: Params) -> list[dict]:
    """One row per outer iteration of a run with ``params`` on ``case`` (a Case)."""
    truth = prepare(case)
    label = case.label
    rows, before = [], truth.cloud.points
    unit = UNIT * truth.d_bb
    for res in denoise_steps(truth.cloud.points, params):
        s = score(truth, Output(res.positions, res.normals, np.arange(len(res.positions))),
                  res.stats[-1].seconds)
        move = np.sqrt(np.mean(np.sum((res.positions - before) ** 2, axis=1)))
        to_surf, cover = chamfer_halves(res.positions[truth.inliers], truth.reference)
        before = res.positions
        sigma = res.frame.noise.measured_sigma if res.frame.noise else 0.0
        rows.append(dict(case=label, iteration=len(res.stats), k=res.params.k,
                         rmse=s["rmse"], chamfer=s["chamfer"], to_surface=to_surf / unit,
                         cover=cover / unit, edge_rmse=s["edge_rmse"],
                         move=float(move / sigma) if sigma > 0 else None))
    return rows


def _fmt(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.iterations",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=",".join(CASES),
                    help="comma-separated case labels [default: nine of the table]")
    ap.add_argument("--iterations", type=int, default=8,
                    help="outer iterations to run, each scored [default: 8]")
    ap.add_argument("--mrpca-params", default="{}", help="JSON of Params fields")
    ap.add_argument("--json", type=Path, help="also write the rows here")
    args = ap.parse_args(argv)
    extra = json.loads(args.mrpca_params)
    if "iterations" in extra:
        ap.error("give the iteration count with --iterations, not in --mrpca-params")
    params = Params(**extra, iterations=args.iterations)
    labels = [c.strip() for c in args.cases.split(",") if c.strip()]
    known = _cases()
    if unknown := [c for c in labels if c not in known]:
        ap.error(f"unknown case(s) {', '.join(map(repr, unknown))}: the labels are those "
                 "of docs/benchmarks/accuracy.md, e.g. 'cube nrm 1.0%'")
    out = []
    print(f"{'case':26s} {'K':>4s} {'it':>3s} {'RMSE':>7s} {'Chamfer':>8s} {'to-surf':>8s}"
          f" {'cover':>7s} {'edge':>7s} {'move/sigma':>10s}")
    for label in labels:
        rows = per_iteration(known[label], params)
        best = min(rows, key=lambda r: r["rmse"])["iteration"]
        for r in rows:
            mark = "  <- best RMSE" if r["iteration"] == best else ""
            print(f"{label:26s} {r['k']:4d} {r['iteration']:3d} {_fmt(r['rmse']):>7s} "
                  f"{_fmt(r['chamfer']):>8s} {_fmt(r['to_surface']):>8s} "
                  f"{_fmt(r['cover']):>7s} {_fmt(r['edge_rmse']):>7s} "
                  f"{_fmt(r['move']):>10s}{mark}", flush=True)
        out += rows
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
