"""The accuracy table's rows read back, for the studies that compare with them.

``docs/benchmarks/accuracy.json`` holds every method's row of every case; the studies
(benchmarks/recentre.py, oracles.py, seeds.py) score their own outputs against the best
baselines' rows there, with the same comparison as the reports' scorecard.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence

import numpy as np

from benchmarks.accuracy import OUT_DIR, SCORED, compare
from benchmarks.baselines import BASELINES
from benchmarks.scoring import Output, Truth, score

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
