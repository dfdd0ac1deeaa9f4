"""The accuracy table's rows read back, for the studies that compare with them.

``docs/benchmarks/accuracy.json`` holds every method's row of every case; the studies
(benchmarks/recentre.py, oracles.py, seeds.py) score their own outputs against the best
baselines' rows there, with the same comparison as the reports' scorecard.

Run as a module, it prints the rows where the default is behind, with what the ground
truth says of each case: the share of its surface on thin parts (within
``scoring.THIN_SIGMAS`` sigma of a part facing the other way), over the whole cloud and
over the edge band that edge RMSE scores, and whether one baseline run of the cache
(the whole sweep on a sweep case, the transferred setting elsewhere) is ahead of the
default on every figure at once::

    python -m benchmarks.table          # the rows behind on some figure
    python -m benchmarks.table --all    # every row, and behind / rows by thin share
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.accuracy import (  # noqa: E402
    OUT_DIR,
    SCORED,
    BaselineCache,
    ahead_on_every_figure,
    behind,
    case_from,
    compare,
)
from benchmarks.baselines import BASELINES  # noqa: E402
from benchmarks.datasets import DataUnavailable  # noqa: E402
from benchmarks.scoring import Output, Truth, prepare, score  # noqa: E402

#: width of the row label column (the longest: 'punet_icosahedron nrm 1.0% +5% outl.')
LABEL = 37

TABLE = OUT_DIR / "accuracy.json"


def table_rows() -> dict[str, dict[str, dict]]:
    """Every row of the full table: {case key: {method: row}}, in the table's order."""
    by: dict[str, dict] = {}
    for r in json.loads(TABLE.read_text())["rows"]:
        by.setdefault(r["case"], {})[r["method"]] = r
    return by


def baseline_rows(methods: dict[str, dict]) -> list[dict]:
    """The baselines' rows of one case (``table_rows()[key]``), failed runs left out."""
    return [r for name, r in methods.items() if name in BASELINES and "error" not in r]


def margins(row: dict, base: Sequence[dict]) -> dict:
    """Each scored figure of ``row`` over the best of the ``base`` rows' (< 1: ahead)."""
    return compare(row, base, SCORED)[1]


def output_margins(truth: Truth, positions: np.ndarray, base: Sequence[dict],
                   normals: np.ndarray | None = None) -> dict:
    """:func:`margins` of an output that keeps the input's rows in order, scored on
    ``truth`` like a table row."""
    return margins(score(truth, Output(positions, normals, np.arange(len(positions))), 0.0),
                   base)


def check_labels(ap: argparse.ArgumentParser, labels: Sequence[str],
                 table: dict[str, dict[str, dict]] | None = None) -> None:
    """A study's ``--cases``: a usage error (exit 2) naming each label that no row of
    the table has, rather than a study of nothing that exits 0."""
    known = {m["mrpca"]["label"] for m in (table or table_rows()).values()}
    if unknown := [c for c in labels if c not in known]:
        ap.error(f"--cases: no row of the table is labelled {', '.join(map(repr, unknown))} "
                 "(the labels are those of docs/benchmarks/accuracy.md, e.g. 'cube nrm 1.0%')")


def table_cases(labels: Sequence[str]) -> Iterator[tuple[str, str, list[dict]]]:
    """(case key, label, the best baselines' rows) of the table's rows named by
    ``labels``, or of every row the default reads as curved where there are none."""
    for key, m in table_rows().items():
        label = m["mrpca"]["label"]
        if labels and label not in labels:
            continue
        if not labels and m["mrpca"]["resolved"].get("surface") != "curved":
            continue
        yield key, label, baseline_rows(m)


def fmt(mg: dict) -> str:
    """Margins as the studies print them, a star where behind."""
    return " ".join(f"{f} {v:.3f}{'*' if v > 1 else ''}" for f, v in mg.items())


def _setting(setting: dict) -> str:
    return ",".join(f"{k}={v}" for k, v in setting.items())


#: the bands of thin share that ``--all`` counts the rows behind in
THIN_BANDS = (0.0, 0.01, 0.1, 0.3, 0.6, 1.0)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m benchmarks.table",
        description="The rows of docs/benchmarks/accuracy.json where the default is behind, "
        "each with the share of its surface on thin parts (whole cloud, edge band).")
    ap.add_argument("--all", action="store_true", help="every row, not only those behind")
    args = ap.parse_args(argv)
    bands = [[0, 0] for _ in THIN_BANDS[1:]]         # per band: rows, rows behind
    cache = BaselineCache()
    for key, m in table_rows().items():
        mine, base = m.get("mrpca"), baseline_rows(m)
        if mine is None or "error" in mine or not base:   # as the report's verdict skips
            continue
        lost = behind(mine, base)
        if not (lost or args.all):
            continue
        try:
            truth = prepare(case_from(key))
        except DataUnavailable as exc:  # a mesh of ../shared/data missing: said, not a crash
            print(f"{mine['label']:{LABEL}s} skipped: {exc}", flush=True)
            continue
        thin = float(truth.thin.mean())
        edge = ("-" if truth.edge is None else f"{truth.thin[truth.edge].mean():.3f}")
        band = bands[min(int(np.searchsorted(THIN_BANDS, thin, "right")) - 1,
                         len(bands) - 1)]
        band[0] += 1
        band[1] += bool(lost)
        what = ", ".join(f"{f} {r:.2f}x {who}" for f, (r, who) in lost.items())
        if lost:
            runs = cache.rows_of(truth)
            over = ahead_on_every_figure(mine, runs)
            what += ("; ahead on every figure at once: " + ", ".join(
                f"{r['method']} {_setting(r['setting'])}" for r in over) if over else
                f"; none of the {len(runs)} cached baseline runs is ahead on every figure")
        print(f"{mine['label']:{LABEL}s} thin {thin:.3f}  edge band {edge:>5s}  "
              f"{what or 'ahead'}", flush=True)
    if args.all:
        print("\nthin share    rows behind")
        for lo, hi, (n, late) in zip(THIN_BANDS[:-1], THIN_BANDS[1:], bands, strict=True):
            print(f"{lo:.2f}-{hi:.2f}    {late:2d} of {n:2d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
