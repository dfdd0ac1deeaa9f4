"""Accuracy benchmark: MRPCA against classical denoisers, on clouds with exact ground truth.

Run from the repository root::

    python -m benchmarks.accuracy --quick            # headline subset, a few minutes
    python -m benchmarks.accuracy --full             # every case (cold cache: ~1 hour)
    python -m benchmarks.accuracy --only planes150,fandisk --methods mrpca,pca_projection
    python -m benchmarks.accuracy --quick --mrpca-params '{"k": 100, "sigma_theta": 30}'

Methods: ``input`` (the noisy cloud itself), ``mrpca`` (``Params()``), ``mrpca_paper``
(``Params.paper()``), ``mrpca_faithful`` (``Params.faithful()``), ``mrpca_candidate`` (the
``--mrpca-params`` JSON, when given), and the baselines of :mod:`benchmarks.baselines`.
MRPCA runs at its single setting; every baseline at its best setting by RMSE:

* on the **sweep cases** (the synthetic shapes and fandisk, 20K points, noise along the
  normals, every sigma) each baseline runs its whole grid and the row shows the best;
* on every other case each baseline runs the **transferred setting**: the grid setting
  with the lowest median of RMSE / (that baseline's best RMSE on the case) over the sweep
  cases at the same sigma (PU-Net cases: the sigma level nearest to theirs in units of
  d_bb, with neighbour counts ``k`` scaled by n / 20K so that neighbourhoods cover the same
  area).

Baseline results are cached in ``docs/benchmarks/baseline_cache.json``, keyed by case,
the case's fingerprint (its input and its ground truth, :attr:`scoring.Truth.fingerprint`),
scoring code version, method, setting and the method's code/library version, so a re-run
with a new MRPCA setting costs only the MRPCA runs. For the tuning loop,
:func:`evaluate_candidate` compares one MRPCA setting with the cached best baselines.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shlex
import sys
import time
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):  # run as a script: make `benchmarks` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mrpca.core import DenoiseResult, Params, denoise
from mrpca.core.mrpca import AUTOMATIC, automatic
from mrpca.core.noise import curved_surface

from benchmarks import datasets as D
from benchmarks.baselines import BASELINES, Baseline, Output
from benchmarks.scoring import SCORING_VERSION, Truth, prepare, score

__all__ = [
    "MRPCA_PRESETS",
    "BaselineCache",
    "quick_cases",
    "sweep_cases",
    "full_cases",
    "punet_cases",
    "case_from",
    "run_mrpca",
    "best_baselines",
    "evaluate_candidate",
    "run",
    "main",
]

REPO = Path(__file__).resolve().parents[1]
OUT_DIR = REPO / "docs" / "benchmarks"
CACHE_PATH = OUT_DIR / "baseline_cache.json"

#: MRPCA rows: method name -> the Params it runs (built when called: defaults may change)
MRPCA_PRESETS = {
    "mrpca": Params,
    "mrpca_paper": Params.paper,
    "mrpca_faithful": Params.faithful,
}
FIGURES = ("rmse", "chamfer", "edge_rmse", "normal_deg", "seconds")
#: the figures mrpca is held against the baselines on (the scorecard's rows and the
#: verdict's); the first three are evaluate_candidate's ``beats``
SCORED = ("rmse", "chamfer", "edge_rmse", "punet_cd", "punet_p2m")
SWEEP_DATASETS = (*D.SYNTHETIC, "fandisk")


# -- cases --------------------------------------------------------------------------------
def quick_cases() -> list[D.Case]:
    """The headline subset: two planes at 150 deg at 1% and 2%, fandisk at 1% (normals)."""
    return [D.Case("planes150", sigma=0.01), D.Case("planes150", sigma=0.02),
            D.Case("fandisk", sigma=0.01)]


def sweep_cases() -> list[D.Case]:
    """Cases where every baseline runs its whole grid (the transfer rule learns here)."""
    return [D.Case(d, sigma=s) for d in SWEEP_DATASETS for s in D.SIGMAS]


def punet_cases() -> list[D.Case]:
    """The PU-Net protocol: 4 meshes, 10K and 50K points, isotropic 1/2/3% of the radius."""
    return [D.Case(m, n=n, noise_kind="isotropic", sigma=s, protocol="punet")
            for m in D.PUNET_MESHES for n in D.PUNET_SIZES for s in D.PUNET_SIGMAS]


def full_cases() -> list[D.Case]:
    """Every case of the full table: the sweep cases, isotropic noise, the other meshes,
    5% gross outliers and the PU-Net protocol (docs/benchmarks/README.md gives the list)."""
    others = [m for m in D.MESHES if m not in SWEEP_DATASETS]
    cases = sweep_cases()
    cases += [D.Case(d, noise_kind="isotropic", sigma=0.01) for d in SWEEP_DATASETS]
    cases += [D.Case(d, noise_kind="isotropic", sigma=s) for d in ("planes150", "fandisk")
              for s in (0.005, 0.02)]
    # the rest of the grid (both kinds at every sigma), added after the rows above
    cases += [D.Case(d, noise_kind="isotropic", sigma=0.02) for d in SWEEP_DATASETS
              if d not in ("planes150", "fandisk")]
    cases += [D.Case(d, noise_kind="isotropic", sigma=0.005) for d in SWEEP_DATASETS
              if d not in ("planes150", "fandisk")]
    cases += [D.Case(m, sigma=s) for m in others for s in D.SIGMAS]
    cases += [D.Case(m, noise_kind="isotropic", sigma=s) for m in others for s in D.SIGMAS]
    cases += [D.Case(d, sigma=s, outliers=D.OUTLIER_FRACTION)
              for d in (*SWEEP_DATASETS, *others) for s in (0.01, 0.02)]
    cases += [D.Case(d, noise_kind="isotropic", sigma=0.01, outliers=D.OUTLIER_FRACTION)
              for d in ("planes150", "fandisk")]
    return cases + punet_cases()


def case_from(spec: D.Case | dict | str) -> D.Case:
    """A Case from a Case, a dict of its fields, or a key string (``Case.key``)."""
    if isinstance(spec, D.Case):
        return spec
    if isinstance(spec, dict):
        return D.Case.from_dict(spec)
    protocol, dataset, n, kind, s, o, seed = spec.split("/")
    return D.Case(dataset, int(n[1:]), kind, float(s[1:]), float(o[1:]), int(seed[4:]),
                  protocol)


def _is_sweep_case(case: D.Case) -> bool:
    return (case.protocol == "dbb" and case.dataset in SWEEP_DATASETS and case.n == 20_000
            and case.noise_kind == "normal" and case.outliers == 0 and case.seed == 0
            and case.sigma in D.SIGMAS)


# -- the baseline cache -------------------------------------------------------------------
class BaselineCache:
    """Baseline rows on disk, keyed by everything that could change a figure."""

    def __init__(self, path: Path = CACHE_PATH):
        self.path = path
        self.entries: dict[str, dict] = {}
        self._mtime = 0.0
        self._reload()
        self.dirty = False

    def _reload(self) -> None:
        """Merge in what is on disk (another run may be filling the same cache)."""
        if self.path.exists():
            self._mtime = self.path.stat().st_mtime
            on_disk = json.loads(self.path.read_text()).get("entries", {})
            self.entries = {**on_disk, **self.entries}

    @staticmethod
    def key(truth: Truth, baseline: Baseline, setting: dict) -> str:
        return "|".join([truth.case.key, truth.fingerprint, SCORING_VERSION, baseline.name,
                         json.dumps(setting, sort_keys=True), baseline.version])

    def get(self, truth: Truth, baseline: Baseline, setting: dict) -> dict | None:
        key = self.key(truth, baseline, setting)
        if key not in self.entries and self.path.exists() and \
                self.path.stat().st_mtime != self._mtime:
            self._reload()
        return self.entries.get(key)

    def rows_of(self, truth: Truth) -> list[dict]:
        """Every cached baseline row of the case (on a sweep case, the whole grid of each
        baseline that ran it; elsewhere the transferred settings), whatever the
        baseline's library version."""
        head = "|".join([truth.case.key, truth.fingerprint, SCORING_VERSION]) + "|"
        return [r for k, r in self.entries.items() if k.startswith(head) and "error" not in r]

    def put(self, truth: Truth, baseline: Baseline, setting: dict, row: dict) -> None:
        self.entries[self.key(truth, baseline, setting)] = row
        self.dirty = True

    def save(self) -> None:
        if not self.dirty:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._reload()  # another run may have added entries meanwhile: keep them
        tmp = self.path.with_suffix(f".tmp{os.getpid()}")
        tmp.write_text(json.dumps({"format": 1, "entries": self.entries}, indent=0,
                                  sort_keys=True))
        os.replace(tmp, self.path)
        self._mtime = self.path.stat().st_mtime
        self.dirty = False


# -- running methods ----------------------------------------------------------------------
def _row(truth: Truth, method: str, setting: dict, out: Output | None, seconds: float,
         error: str | None = None) -> dict:
    row = dict(case=truth.case.key, label=truth.case.label, method=method, setting=setting)
    if error is not None:
        return {**row, "error": error}
    return {**row, **score(truth, out, seconds)}


def run_input(truth: Truth) -> dict:
    """The noisy cloud itself, scored like any output."""
    pts = truth.cloud.points
    return _row(truth, "input", {}, Output(pts, None, np.arange(len(pts))), 0.0)


_WARM = False


def run_mrpca(truth: Truth, params: Params, method: str = "mrpca") -> dict:
    """One MRPCA run on the case (never cached: it is what is being tuned)."""
    global _WARM
    if not _WARM:  # compile the kernels outside the timed run
        from mrpca.core import synthetic
        denoise(synthetic.two_planes(500, noise=0.01).points, Params(k=10, iterations=1))
        _WARM = True
    t0 = time.perf_counter()
    res = denoise(truth.cloud.points, params)
    dt = time.perf_counter() - t0
    out = Output(res.positions, res.normals, np.arange(len(res.positions)))
    row = _row(truth, method, params.to_dict(), out, dt)
    return {**row, "resolved": resolved_choices(params, res, truth)}


def resolved_choices(params: Params, result: DenoiseResult, truth: Truth) -> dict:
    """What each parameter ``params`` left at 'auto' became on this cloud (the run's own
    ``result.params``; lengths in units of sigma, the case's noise), and which weighting
    the facet statistic picked (flat faces or curved surfaces)."""
    got = {name: getattr(result.params, name) for name in automatic(params)}
    for name in ("boundary_blur", "curvature_sigma"):
        if name in got:
            got[name] = float(got[name]) / truth.cloud.sigma
    noise = result.frame.noise if result.frame is not None else None
    if noise is not None:
        got["surface"] = "curved" if curved_surface(noise) else "flat"
        got["facet_density"] = float(noise.facet_density)
    return got


def choices_table(rows: Sequence[dict], method: str = "mrpca") -> str:
    """What the default's automatic choices became per case (Markdown)."""
    cols = ("surface", "facet_density", *AUTOMATIC)
    lines = ["| case | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in rows:
        if r["method"] != method or "resolved" not in r:
            continue
        got = r["resolved"]
        cells = [f"{v:.2f}" if isinstance(v := got.get(c, "–"), float) else str(v)
                 for c in cols]
        lines.append(f"| {r['label']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _mrpca_once(truth: Truth, params: Params, method: str,
                done: list[tuple[Params, dict]]) -> dict:
    """run_mrpca, reusing an earlier row of the same case with equal Params (the core is
    deterministic, so equal parameters give the same bits)."""
    for p, row in done:
        if p == params:
            return {**row, "method": method, "same_as": row["method"]}
    row = run_mrpca(truth, params, method)
    done.append((params, row))
    return row


def _scaled(setting: dict, case: D.Case) -> dict:
    """A sweep setting moved to a cloud of another size: k scaled by n / 20K."""
    if case.n == 20_000 or "k" not in setting:
        return dict(setting)
    return {**setting, "k": max(6, int(round(setting["k"] * case.n / 20_000)))}


class NotCached(LookupError):
    """A baseline row is not in the cache and the run was told not to compute it."""


def _baseline_rows(truth: Truth, baseline: Baseline, settings: Sequence[dict],
                   cache: BaselineCache, log=None, cached_only: bool = False) -> list[dict]:
    """Rows of ``baseline`` at ``settings`` on the case, from the cache or run now
    (``cached_only``: raise NotCached instead of running)."""
    rows: dict[int, dict] = {}
    todo = []
    for i, s in enumerate(settings):
        hit = cache.get(truth, baseline, s)
        if hit is not None:
            rows[i] = hit
        else:
            todo.append(i)
    if todo and cached_only:
        raise NotCached(f"{baseline.name} on {truth.case.label}: {len(todo)} setting(s)")
    if todo:
        if log:
            log(f"  {baseline.name}: {len(todo)} setting(s) on {truth.case.label}")
        want = [settings[i] for i in todo]
        try:
            for s, out, dt in baseline.sweep(truth.cloud.points, want):
                i = todo[want.index(s)]
                rows[i] = _row(truth, baseline.name, s, out, dt)
        except Exception as exc:  # a library failing on a case is a result, not a crash
            for i in todo:
                rows.setdefault(i, _row(truth, baseline.name, settings[i], None, 0.0,
                                        f"{type(exc).__name__}: {exc}"))
        for i in todo:
            cache.put(truth, baseline, settings[i], rows[i])
        cache.save()
    return [rows[i] for i in range(len(settings))]


def _best(rows: Iterable[dict]) -> dict | None:
    ok = [r for r in rows if "error" not in r]
    return min(ok, key=lambda r: r["rmse"]) if ok else None


def _sigma_level(case: D.Case, truth: Truth) -> float:
    """The sweep sigma (fraction of d_bb) a case's noise is closest to (log scale)."""
    sigma = case.sigma if case.protocol == "dbb" else truth.cloud.sigma / truth.d_bb
    return min(D.SIGMAS, key=lambda s: abs(math.log(s / sigma)))


@dataclass
class _Context:
    cache: BaselineCache
    log: Any = None
    cached_only: bool = False

    def __post_init__(self):
        self._truths: dict[str, Truth] = {}
        self._transfer: dict[tuple[str, float], dict] = {}

    def truth(self, case: D.Case) -> Truth:
        if case.key not in self._truths:
            self._truths[case.key] = prepare(case)
        return self._truths[case.key]

    def transferred(self, baseline: Baseline, sigma: float) -> dict:
        """The grid setting with the lowest median relative RMSE on the sweep cases."""
        key = (baseline.name, sigma)
        if key not in self._transfer:
            ratios: list[list[float]] = [[] for _ in baseline.grid]
            for case in sweep_cases():
                if case.sigma != sigma:
                    continue
                rows = _baseline_rows(self.truth(case), baseline, baseline.grid, self.cache,
                                      self.log, self.cached_only)
                best = _best(rows)
                for i, r in enumerate(rows):
                    ok = best is not None and "error" not in r
                    ratios[i].append(r["rmse"] / best["rmse"] if ok else math.inf)
            med = [float(np.median(r)) for r in ratios]
            self._transfer[key] = baseline.grid[int(np.argmin(med))]
        return self._transfer[key]

    def best(self, case: D.Case, baseline: Baseline) -> dict | None:
        """The baseline's row on the case: best of the grid, or the transferred setting."""
        truth = self.truth(case)
        try:
            if _is_sweep_case(case):
                best = _best(_baseline_rows(truth, baseline, baseline.grid, self.cache,
                                            self.log, self.cached_only))
                return None if best is None else {**best, "chosen": "best of sweep"}
            setting = _scaled(self.transferred(baseline, _sigma_level(case, truth)), case)
            row = _baseline_rows(truth, baseline, [setting], self.cache, self.log,
                                 self.cached_only)[0]
        except NotCached as exc:
            if self.log:
                self.log(f"  not cached, left out: {exc}")
            return None
        return {**row, "chosen": "transferred"} if "error" not in row else row


def _available(names: Iterable[str], log=None) -> list[Baseline]:
    out = []
    for name in names:
        b = BASELINES[name]
        why = b.unavailable()
        if why is None:
            out.append(b)
        elif log:
            log(f"skipping {name}: {why}")
    return out


def best_baselines(cases: Sequence[D.Case | dict | str], names: Iterable[str] | None = None,
                   cache: BaselineCache | None = None, log=None) -> list[dict]:
    """Every available baseline's row (best or transferred setting) on every case."""
    ctx = _Context(cache or BaselineCache(), log)
    rows = []
    for spec in cases:
        case = case_from(spec)
        for b in _available(names or BASELINES, log):
            r = ctx.best(case, b)
            if r is not None:
                rows.append(r)
    return rows


def evaluate_candidate(params_dict: dict, cases: Sequence[D.Case | dict | str] | None = None,
                       *, baselines: Iterable[str] | None = None, log=None,
                       cached_only: bool = False) -> list[dict]:
    """Compare one MRPCA setting with the cached best baselines.

    Returns one row per case and method (``mrpca_candidate``, ``input`` and every
    available baseline). The candidate's row also carries ``beats``: for each figure
    (rmse, chamfer, edge_rmse), whether it is below every baseline's, and ``margin``: its
    figure over the best baseline's (< 1 wins). ``cached_only`` leaves out baselines whose
    rows are not cached instead of running them.

    >>> rows = evaluate_candidate({"k": 100, "sigma_theta": 30}, ["dbb/planes150/n20000/"
    ...                           "normal/s0.01/o0/seed0"])  # doctest: +SKIP
    """
    params = Params.from_dict(params_dict)
    cases = [case_from(c) for c in (cases if cases is not None else quick_cases())]
    ctx = _Context(BaselineCache(), log, cached_only)
    rows = []
    for case in cases:
        truth = ctx.truth(case)
        base = [r for b in _available(baselines or BASELINES, log)
                if (r := ctx.best(case, b)) is not None and "error" not in r]
        cand = run_mrpca(truth, params, "mrpca_candidate")
        cand["beats"], cand["margin"] = compare(cand, base)
        rows += [cand, run_input(truth), *base]
    return rows


def compare(row: dict, others: Sequence[dict],
            figures: Sequence[str] = SCORED[:3]) -> tuple[dict, dict]:
    """Per figure of ``figures`` that ``row`` and some of ``others`` have: whether the row's
    is below all of theirs, and its ratio to their least (< 1: ahead of all)."""
    beats, margin = {}, {}
    for fig in figures:
        vals = [o[fig] for o in others if o.get(fig) is not None]
        if row.get(fig) is None or not vals:
            continue
        beats[fig] = bool(row[fig] < min(vals))
        margin[fig] = row[fig] / min(vals)
    return beats, margin


# -- tables -------------------------------------------------------------------------------
def _fmt(v: Any, fig: str) -> str:
    if v is None:
        return "–"
    if fig == "seconds":
        return f"{v:.1f}"
    return f"{v:.2f}"


def _pivot(rows: Sequence[dict], fig: str) -> tuple[list[str], list[str], dict]:
    cases, methods, cell = [], [], {}
    for r in rows:
        if r["label"] not in cases:
            cases.append(r["label"])
        if r["method"] not in methods:
            methods.append(r["method"])
        cell[(r["label"], r["method"])] = r.get(fig) if "error" not in r else None
    return cases, methods, cell


def markdown_table(rows: Sequence[dict], fig: str) -> str:
    """Cases down, methods across; the best non-input figure of each row in bold."""
    cases, methods, cell = _pivot(rows, fig)
    lines = ["| case | " + " | ".join(methods) + " |",
             "|---|" + "---:|" * len(methods)]
    for c in cases:
        vals = {m: cell.get((c, m)) for m in methods}
        cand = [v for m, v in vals.items() if v is not None and m != "input"]
        best = min(cand) if cand and fig != "seconds" else None
        txt = []
        for m in methods:
            s = _fmt(vals[m], fig)
            txt.append(f"**{s}**" if best is not None and vals[m] == best and m != "input"
                       else s)
        lines.append(f"| {c} | " + " | ".join(txt) + " |")
    return "\n".join(lines)


def text_table(rows: Sequence[dict], fig: str) -> str:
    """The same pivot as plain text for the terminal."""
    cases, methods, cell = _pivot(rows, fig)
    w = max([len(c) for c in cases] + [4])
    cols = [max(len(m), 6) for m in methods]
    out = [f"{fig}".ljust(w) + "  " + "  ".join(m.rjust(c) for m, c in zip(methods, cols,
                                                                                strict=True))]
    for c in cases:
        out.append(c.ljust(w) + "  " + "  ".join(
            _fmt(cell.get((c, m)), fig).rjust(cw) for m, cw in zip(methods, cols, strict=True)))
    return "\n".join(out)


def settings_table(rows: Sequence[dict]) -> str:
    """Each baseline's chosen setting per case (Markdown)."""
    lines = ["| case | method | setting | how chosen |", "|---|---|---|---|"]
    for r in rows:
        if r["method"] in BASELINES:
            s = ", ".join(f"{k}={v}" for k, v in r["setting"].items())
            lines.append(f"| {r['label']} | {r['method']} | {s} | {r.get('chosen', '')} |")
    return "\n".join(lines)


def grids_table() -> str:
    """Every baseline's sweep grid (Markdown), read from the registry itself."""
    lines = ["| baseline | settings | grid |", "|---|---:|---|"]
    for b in BASELINES.values():
        axes: dict[str, list] = {}
        for s in b.grid:
            for k, v in s.items():
                axes.setdefault(k, [])
                if v not in axes[k]:
                    axes[k].append(v)
        text = "; ".join(f"{k} in {{{', '.join(map(str, v))}}}" for k, v in axes.items())
        lines.append(f"| {b.name} | {len(b.grid)} | {text} |")
    return "\n".join(lines)


def leader(rows: Sequence[dict], fig: str) -> str:
    """The method of the row with the least ``fig`` (the first of a tie)."""
    return min((r for r in rows if r.get(fig) is not None), key=lambda r: r[fig])["method"]


def behind(row: dict, others: Sequence[dict],
           figures: Sequence[str] = SCORED) -> dict[str, tuple[float, str]]:
    """Each figure of ``figures`` on which ``row`` is not below every one of ``others``:
    its ratio to the least of theirs, and whose that is."""
    beats, margin = compare(row, others, figures)
    return {f: (margin[f], leader(others, f)) for f, ok in beats.items() if not ok}


def ahead_on_every_figure(row: dict, others: Sequence[dict],
                          figures: Sequence[str] = SCORED) -> list[dict]:
    """The rows of ``others`` below ``row`` on every figure of ``figures`` that ``row``
    has: one filter at one setting that is ahead of it on all of them at once. A row that
    lacks one of those figures is not counted."""
    figs = [f for f in figures if row.get(f) is not None]
    return [o for o in others
            if figs and all(o.get(f) is not None and o[f] < row[f] for f in figs)]


def _by_case(rows: Sequence[dict], method: str) -> Iterator[tuple[str, dict, list[dict]]]:
    """(label, ``method``'s row, the baselines' rows) of each case that has both, failed
    runs left out."""
    by_case: dict[str, list[dict]] = {}
    for r in rows:
        if "error" not in r:
            by_case.setdefault(r["label"], []).append(r)
    for label, rs in by_case.items():
        mine = next((r for r in rs if r["method"] == method), None)
        base = [r for r in rs if r["method"] in BASELINES]
        if mine is not None and base:
            yield label, mine, base


def dominance(rows: Sequence[dict], method: str = "mrpca") -> str:
    """One line: in how many rows one baseline's row is ahead of ``method`` on every
    scored figure at once, and which rows and baselines those are."""
    n, hit = 0, []
    for label, mine, base in _by_case(rows, method):
        n += 1
        who = ahead_on_every_figure(mine, base)
        if who:
            hit.append(f"{label}: {', '.join(r['method'] for r in who)}")
    return (f"Rows where one baseline (at the setting in its row) is ahead of {method} on "
            f"every scored figure at once: {len(hit)} of {n}"
            + (f" ({'; '.join(hit)})." if hit else "."))


def _verdict(rows: Sequence[dict], method: str) -> str:
    """One line per row where ``method`` is not below every baseline on some scored
    figure: each such figure over the best baseline's, and which baseline that is."""
    lines = []
    for label, mine, base in _by_case(rows, method):
        lost = [f"{f} ({r:.2f}x {who})" for f, (r, who) in behind(mine, base).items()]
        if lost:
            who = [r["method"] for r in ahead_on_every_figure(mine, base)]
            lines.append(f"- {label}: behind on " + ", ".join(lost) + "; "
                         + (f"ahead on every figure at once: {', '.join(who)}" if who else
                            "no one baseline is ahead on every figure at once"))
        # a figure a baseline row lacks is left out of the comparison: say so, so that a
        # missing figure (a stale cached row) cannot pass for a row ahead
        for f in SCORED:
            lack = [b["method"] for b in base if b.get(f) is None]
            if mine.get(f) is None or not lack:
                continue
            lines.append(f"- {label}: not compared on {f} (no baseline row has the figure)"
                         if len(lack) == len(base) else
                         f"- {label}: not compared with {', '.join(lack)} on {f} (their "
                         "rows lack the figure)")
    return "\n".join(lines) if lines else f"- {method} is ahead of every baseline in every row"


def scorecard(rows: Sequence[dict], method: str = "mrpca") -> str:
    """A Markdown table: per figure, in how many rows ``method`` is ahead of every baseline
    present, the geometric mean and the worst of its figure over the best baseline's, and
    in how many rows it is ahead of each baseline alone."""
    cases = list(_by_case(rows, method))
    names = [b for b in BASELINES if any(r["method"] == b for r in rows)]
    head = ["figure", "ahead of all", "vs best: geo-mean", "vs best: worst",
            *(f"ahead of {b}" for b in names)]
    lines = ["| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
    for fig in SCORED:
        n = wins = 0
        logs: list[float] = []
        each = dict.fromkeys(names, 0)
        seen = dict.fromkeys(names, 0)
        for _, mine, rs in cases:
            base = {r["method"]: r[fig] for r in rs if r.get(fig) is not None}
            if mine.get(fig) is None or not base:
                continue
            n += 1
            wins += mine[fig] < min(base.values())
            logs.append(math.log(mine[fig] / min(base.values())))
            for b, v in base.items():
                seen[b] += 1
                each[b] += mine[fig] < v
        if n:
            lines.append(f"| {fig} | {wins}/{n} | {math.exp(sum(logs) / n):.3f} | "
                         f"{math.exp(max(logs)):.2f} | "
                         + " | ".join(f"{each[b]}/{seen[b]}" for b in names) + " |")
    return "\n".join(lines)


# -- the command line ---------------------------------------------------------------------
def run(cases: Sequence[D.Case], methods: Sequence[str], candidate: Params | None = None,
        log=print, cached_only: bool = False) -> list[dict]:
    """Every method on every case; baselines from the cache where they can be
    (``cached_only``: baseline rows not in the cache are left out, never computed)."""
    ctx = _Context(BaselineCache(), log, cached_only)
    baselines = _available([m for m in methods if m in BASELINES], log)
    rows = []
    for case in cases:
        try:
            truth = ctx.truth(case)
        except D.DataUnavailable as exc:
            log(f"skipping {case.label}: {exc}")
            continue
        log(f"{case.label}")
        if "input" in methods:
            rows.append(run_input(truth))
        done: list[tuple[Params, dict]] = []
        for name, make in MRPCA_PRESETS.items():
            if name in methods:
                rows.append(_mrpca_once(truth, make(), name, done))
        if candidate is not None:
            rows.append(_mrpca_once(truth, candidate, "mrpca_candidate", done))
        for b in baselines:
            r = ctx.best(case, b)
            if r is not None:
                rows.append(r)
    return rows


def write_reports(rows: Sequence[dict], stem: str, command: str,
                  meta: dict | None = None, markdown_only: bool = False) -> tuple[Path, ...]:
    """docs/benchmarks/<stem>.json and .md (``meta``: a re-rendered report's own;
    ``markdown_only``: the .md alone, from a report's own JSON); the paths written."""
    OUT_DIR.mkdir(parents=True, exist_ok=True)
    meta = meta or dict(command=command, units="distances in 1e-3 * d_bb; normal error in "
                        "degrees; time in seconds", python=platform.python_version(),
                        machine=platform.machine(), cpus=os.cpu_count(),
                        generated=time.strftime("%Y-%m-%d"))
    jpath, mpath = OUT_DIR / f"{stem}.json", OUT_DIR / f"{stem}.md"
    if not markdown_only:
        jpath.write_text(json.dumps({"meta": meta, "rows": list(rows)}, indent=1,
                                    default=float))
    titles = dict(rmse="RMSE to the true surface", chamfer="Chamfer distance",
                  edge_rmse="Edge RMSE (points within 2 sigma of a crease)",
                  normal_deg="Mean unoriented normal error (degrees)",
                  seconds="Time (seconds, this machine)")
    parts = [f"# Accuracy benchmark ({stem})", "",
             f"Regenerate: `{command}`. Distances in 1e-3 x d_bb (the clean cloud's "
             "bounding-box diagonal); the best non-input figure of each row in bold. "
             "See [README](README.md) for the protocol.", ""]
    for fig in FIGURES:
        parts += [f"## {titles[fig]}", "", markdown_table(rows, fig), ""]
    if any("punet_cd" in r for r in rows):
        pu = [r for r in rows if "punet_cd" in r]
        parts += ["## PU-Net protocol: Chamfer (squared, x1e4)", "",
                  markdown_table(pu, "punet_cd"), "",
                  "## PU-Net protocol: P2M (squared, x1e4)", "", markdown_table(pu, "punet_p2m"),
                  ""]
    parts += ["## Scorecard of mrpca (default)", "",
              "Rows counted where the figure exists; a ratio below 1 is ahead of the best "
              "baseline of the row (each baseline at its best setting for that row or its "
              "transferred setting, mrpca at its one default).", "",
              scorecard(rows, "mrpca"), "", dominance(rows, "mrpca"), "",
              "## Where mrpca (default) is not ahead", "", _verdict(rows, "mrpca"), ""]
    if any(r["method"] == "mrpca_candidate" for r in rows):
        parts += ["## Where the candidate is not ahead", "",
                  _verdict(rows, "mrpca_candidate"), ""]
    if any(r["method"] == "mrpca" and "resolved" in r for r in rows):
        parts += ["## What the default chose", "",
                  "Each automatic parameter of `Params()` as the cloud's noise estimate "
                  "resolved it (`CloudFrame.resolve`): the facet statistic and the "
                  "weighting it picks (flat faces above 2.3: eq. (2), sigma_theta 15, "
                  "best-fit normals; curved surfaces: the curved similarity, 20, own "
                  "normals), K, the outer iterations, the in-plane blur and normal "
                  "excess of steps 9 and 11 in units of the case's sigma, the crease "
                  "step's neighbourhood of step 13 (0: off), the two-sides gate of "
                  "step 15 (0: off), the spreading moves of step 14, the reference "
                  "density of step 16's K per point (0: off; '–' in a row run before "
                  "it, which `python -m benchmarks.density --spread` reads off on every "
                  "cloud of the table) and the bilateral passes of step 17 ('–' in a "
                  "row run before it: the rows of flat faces and of thin parts, where "
                  "it is 0 and which it leaves bit for bit).", "",
                  choices_table(rows), ""]
    parts += ["## Chosen baseline settings", "", settings_table(rows), "",
              "## Sweep grids", "", "(o3d_laplacian and o3d_taubin grids are unions of "
              "products: see `benchmarks/baselines.py`.)", "", grids_table(), ""]
    mpath.write_text("\n".join(parts))
    return (mpath,) if markdown_only else (jpath, mpath)


def _report_stem(args: argparse.Namespace) -> str:
    """The report a run with these options writes (and ``--render`` rewrites)."""
    if args.out:
        return args.out
    stem = ("accuracy" if args.full else "accuracy-punet" if args.punet
            else "accuracy-only" if args.only else "accuracy-quick")
    return stem + "-candidate" if args.mrpca_params else stem


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.accuracy", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="the headline subset (default)")
    mode.add_argument("--full", action="store_true", help="every case")
    mode.add_argument("--punet", action="store_true", help="the PU-Net protocol cases only")
    ap.add_argument("--only", help="comma-separated datasets (a subset of the full cases)")
    ap.add_argument("--methods", help="comma-separated methods (default: all)")
    ap.add_argument("--mrpca-params", help="JSON dict of Params fields: adds mrpca_candidate")
    ap.add_argument("--out", help="report name under docs/benchmarks (default by mode)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    ap.add_argument("--cached-only", action="store_true",
                    help="leave out baseline rows that are not cached instead of running them")
    ap.add_argument("--render", action="store_true",
                    help="rewrite the report's Markdown from its JSON (no method runs)")
    args = ap.parse_args(argv)
    if args.render:
        if args.no_write:
            ap.error("--render writes the report's Markdown and runs nothing: leave out "
                     "--no-write (or leave out --render to print the tables of a run)")
        stem = _report_stem(args)
        src = OUT_DIR / f"{stem}.json"
        if not src.is_file():
            ap.error(f"no report to render: {src.relative_to(REPO)} does not exist")
        report = json.loads(src.read_text())
        for p in write_reports(report["rows"], stem, report["meta"]["command"],
                               report["meta"], markdown_only=True):
            print(f"wrote {p.relative_to(REPO)}", file=sys.stderr)
        return 0

    cases = full_cases() if args.full or args.only else (
        punet_cases() if args.punet else quick_cases())
    if args.only:
        wanted = set(args.only.split(","))
        unknown = wanted - set(D.SYNTHETIC) - set(D.MESHES)
        if unknown:
            ap.error(f"unknown dataset(s): {', '.join(sorted(unknown))}")
        cases = [c for c in cases if c.dataset in wanted]
    all_methods = ["input", *MRPCA_PRESETS, *BASELINES]
    methods = args.methods.split(",") if args.methods else all_methods
    bad = set(methods) - set(all_methods)
    if bad:
        ap.error(f"unknown method(s): {', '.join(sorted(bad))}; known: {', '.join(all_methods)}")
    candidate = Params.from_dict(json.loads(args.mrpca_params)) if args.mrpca_params else None

    t0 = time.perf_counter()
    rows = run(cases, methods, candidate, log=lambda m: print(m, file=sys.stderr, flush=True),
               cached_only=args.cached_only)
    for fig in ("rmse", "chamfer", "edge_rmse"):
        print(text_table(rows, fig), end="\n\n")
    print(f"{len(rows)} rows in {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    if not args.no_write:
        stem = _report_stem(args)
        cmd = "python -m benchmarks.accuracy " + shlex.join(  # quoted: pasted as it is
            sys.argv[1:] if argv is None else argv)
        for p in write_reports(rows, stem, cmd.strip()):
            print(f"wrote {p.relative_to(REPO)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
