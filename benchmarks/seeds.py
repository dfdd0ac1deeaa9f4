"""A study of the draw: the table's close rows re-run on other seeds.

    python -m benchmarks.seeds                            # the close rows, seeds 2-5
    python -m benchmarks.seeds --seeds 2,3 --cases "sphere nrm 2.0%,spot nrm 1.0%"

Every row of the accuracy table is one draw (seed 0) of a case's sampling, noise and
outliers, and some of its verdicts are a percent or two either way. This study re-runs
the close rows (by default those where the default is behind the best baseline on some
scored figure, or within ``NEAR`` of it) on other seeds' clouds of the same case: the
default, and each baseline at the setting the table chose for it on that row (tuned on
seed 0, or transferred), scored like the table. To save time a row's rivals run first,
the baselines within ``RIVAL`` of the best on some scored figure of seed 0; where the
default is ahead of all of them on every figure, the others run too, so that a draw's
verdict (behind on some figure, or ahead on all) is against all seven. Baseline rows are
cached in ``.work/seeds_cache.json``.

Seed 1 is not a draw: it is the seed of the Chamfer's reference sample
(:attr:`benchmarks.scoring.Truth.reference`), so a mesh case's clean sample at seed 1 is
that reference itself and every Chamfer there reads low (rocker-arm 1%: CGAL bilateral
9.88 at seed 0, 7.20 at seed 1; the default 8.75 and 7.56).

Printed per row: each seed's figures over the best of the baselines run (< 1 ahead, a star
where behind; where a draw is behind, its figures' ratios, and so the counts below, may be
over the rivals alone); then, per figure, the ratio's geometric mean and range over the
draws (seed 0 the table's) and on how many the default is behind. At the end: the rows
behind on some figure in all of the draws, in some, in none. docs/benchmarks/README.md
quotes it (the item "One draw per row").
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import Params  # noqa: E402

from benchmarks.accuracy import REPO, BaselineCache, _baseline_rows, case_from, run_mrpca  # noqa: E402
from benchmarks.baselines import BASELINES  # noqa: E402
from benchmarks.scoring import REFERENCE_SEED, prepare  # noqa: E402
from benchmarks.table import baseline_rows, check_labels, fmt, margins, table_rows  # noqa: E402

#: rows within this of behind on some figure (max margin above 1 - NEAR) are re-run
NEAR = 0.05
#: a row's rivals: the baselines within this of the best baseline on some figure of seed 0,
#: run first on every draw (the others only where the default is ahead of all of them)
RIVAL = 1.25
SEEDS = (2, 3, 4, 5)
CACHE = REPO / ".work" / "seeds_cache.json"


def close_rows(labels: list[str] | None = None, near: float = NEAR,
               table: dict[str, dict[str, dict]] | None = None):
    """(key, label, the default's seed-0 row, the baselines' seed-0 rows) of the rows named
    by ``labels``, or of those whose largest margin is above ``1 - near``; ``table``:
    :func:`benchmarks.table.table_rows` if already read."""
    for key, m in (table or table_rows()).items():
        base = baseline_rows(m)
        mg = margins(m["mrpca"], base)
        label = m["mrpca"]["label"]
        if labels:
            if label in labels:
                yield key, label, m["mrpca"], base
        elif mg and max(mg.values()) > 1.0 - near:
            yield key, label, m["mrpca"], base


def rivals(base: list[dict], rival: float = RIVAL) -> list[dict]:
    """The baselines of a row within ``rival`` of the best baseline on some figure."""
    keep = []
    for r in base:
        mg = margins(r, [o for o in base if o is not r] or [r])
        if any(v <= rival for v in mg.values()):
            keep.append(r)
    return keep


def rerun(key: str, seed: int, base: list[dict], params: Params,
          cache: BaselineCache, near: list[dict] | None = None) -> tuple[dict, list[dict]]:
    """The default's row and the baselines' rows (at their seed-0 settings) on ``seed``'s
    cloud of the case ``key``: the rivals of ``base`` (``near``, default :func:`rivals`)
    first, and the others too where the default is ahead of every rival on every figure."""
    truth = prepare(dataclasses.replace(case_from(key), seed=seed))
    mine = run_mrpca(truth, params)
    near = rivals(base) if near is None else near

    def run(rows: list[dict]) -> list[dict]:
        got = [_baseline_rows(truth, BASELINES[b["method"]], [b["setting"]], cache)[0]
               for b in rows]
        for g in got:
            if "error" in g:
                print(f"  seed {seed}: {g['method']} failed, left out: {g['error']}",
                      flush=True)
        return [g for g in got if "error" not in g]

    rows = run(near)
    if all(v < 1 for v in margins(mine, rows).values()):
        rows += run([b for b in base if b not in near])
    return mine, rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.seeds",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", default="", help="comma-separated labels (default: the rows "
                    f"behind on some figure or within {NEAR:g} of it)")
    ap.add_argument("--seeds", default=",".join(map(str, SEEDS)),
                    help="comma-separated seeds besides the table's 0")
    ap.add_argument("--mrpca-params", default="{}", help="JSON of Params for the default")
    args = ap.parse_args(argv)
    want = [c.strip() for c in args.cases.split(",") if c.strip()]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    if REFERENCE_SEED in seeds or 0 in seeds:
        ap.error(f"--seeds: 0 is the table's own draw and {REFERENCE_SEED} the Chamfer "
                 "reference's seed (its clean sample is the reference); pick others")
    params = Params.from_dict(json.loads(args.mrpca_params))
    table = table_rows()
    check_labels(ap, want, table)
    cache = BaselineCache(CACHE)
    tally = {"all": [], "some": [], "none": []}
    for key, label, m0, base0 in close_rows(want, table=table):
        near = rivals(base0)
        by_seed = {0: margins(m0, base0)}
        print(f"{label}: seed 0 (table) {fmt(by_seed[0])}", flush=True)
        for seed in seeds:
            m, rows = rerun(key, seed, base0, params, cache, near)
            by_seed[seed] = margins(m, rows)
            print(f"  seed {seed}: {fmt(by_seed[seed])}", flush=True)
        summary = []
        behind_any = []
        for f in by_seed[0]:
            vals = [mg[f] for mg in by_seed.values() if f in mg]
            geo = math.exp(sum(map(math.log, vals)) / len(vals))
            n_behind = sum(v > 1 for v in vals)
            summary.append(f"{f} {geo:.3f} [{min(vals):.3f}-{max(vals):.3f}] "
                           f"behind {n_behind}/{len(vals)}")
        for mg in by_seed.values():
            behind_any.append(any(v > 1 for v in mg.values()))
        kind = "all" if all(behind_any) else "some" if any(behind_any) else "none"
        tally[kind].append(label)
        print(f"  over {len(by_seed)} draws: " + "; ".join(summary) +
              f" | behind on some figure in {sum(behind_any)}/{len(behind_any)}", flush=True)
    cache.save()
    for kind, labels in tally.items():
        print(f"behind on some figure in {kind} of the draws: {len(labels)}"
              + (f": {', '.join(labels)}" if labels else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
