"""The accuracy report's scorecard and its re-rendering from JSON.

The scorecard is how a reader sees, in one table, how often the default MRPCA is ahead of
the classical filters; a miscount there would misreport the benchmark.
"""

from __future__ import annotations

import json
import math
import sys

import pytest
from conftest import REPO

sys.path.insert(0, str(REPO))  # the benchmarks folder is not an installed package

from benchmarks import accuracy as A  # noqa: E402


def _row(label, method, rmse, edge=None):
    return dict(label=label, case=label, method=method, setting={}, rmse=rmse, chamfer=rmse,
                edge_rmse=edge, seconds=0.0, normal_deg=1.0)


ROWS = [
    _row("a", "input", 10.0, 9.0), _row("a", "mrpca", 1.0, 2.0),
    _row("a", "cgal_jet", 2.0, 1.0), _row("a", "o3d_taubin", 4.0, 4.0),
    _row("b", "input", 10.0), _row("b", "mrpca", 3.0),
    _row("b", "cgal_jet", 1.5), _row("b", "o3d_taubin", 6.0),
]


def _cells(table: str, figure: str) -> list[str]:
    line = next(ln for ln in table.splitlines() if ln.startswith(f"| {figure} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_scorecard_counts_rows_ahead_and_ratios_to_the_best_baseline():
    table = A.scorecard(ROWS)
    head = [c.strip() for c in table.splitlines()[0].strip("|").split("|")]
    assert head[-2:] == ["ahead of cgal_jet", "ahead of o3d_taubin"]
    fig, ahead, geo, worst, jet, taubin = _cells(table, "rmse")
    assert ahead == "1/2"                                   # a: 1 < 2; b: 3 > 1.5
    assert float(geo) == pytest.approx(math.sqrt(0.5 * 2.0), abs=1e-3)
    assert float(worst) == pytest.approx(2.0)
    assert (jet, taubin) == ("1/2", "2/2")
    # edge RMSE exists in one row only, and there mrpca (2.0) is behind cgal_jet (1.0)
    assert _cells(table, "edge_rmse")[1:3] == ["0/1", "2.000"]


def test_the_verdict_names_a_figure_that_no_baseline_row_has():
    rows = [_row("c", "mrpca", 1.0, 2.0), _row("c", "cgal_jet", 2.0)]
    verdict = A._verdict(rows, "mrpca")
    assert "- c: not compared on edge_rmse (no baseline row has the figure)" in verdict
    rows.append(_row("c", "o3d_taubin", 3.0, 2.5))
    assert ("- c: not compared with cgal_jet on edge_rmse (their rows lack the figure)"
            in A._verdict(rows, "mrpca"))
    assert "not compared" not in A._verdict(ROWS, "mrpca")


def test_the_verdict_names_the_leading_baseline_and_counts_the_punet_figures():
    # mrpca ahead on the three distance figures, behind o3d_mls on the PU-Net Chamfer
    # alone: the row is behind, and the line says on what and against whom
    rows = [dict(_row("p", "mrpca", 1.0, 1.0), punet_cd=3.3, punet_p2m=1.0),
            dict(_row("p", "cgal_jet", 2.0, 2.0), punet_cd=3.5, punet_p2m=2.0),
            dict(_row("p", "o3d_mls", 1.5, 1.5), punet_cd=3.0, punet_p2m=2.5)]
    assert A._verdict(rows, "mrpca") == ("- p: behind on punet_cd (1.10x o3d_mls); no one "
                                         "baseline is ahead on every figure at once")
    rows[0]["punet_cd"] = 2.9
    assert A._verdict(rows, "mrpca") == "- mrpca is ahead of every baseline in every row"


def test_a_baseline_ahead_on_every_figure_at_once_is_named_apart_from_one_per_figure():
    # row b: cgal_jet is ahead on RMSE and Chamfer, the only figures b has; row a:
    # cgal_jet is ahead on edge RMSE alone, o3d_taubin on none
    assert A.dominance(ROWS) == ("Rows where one baseline (at the setting in its row) is "
                                 "ahead of mrpca on every scored figure at once: 1 of 2 "
                                 "(b: cgal_jet).")
    verdict = A._verdict(ROWS, "mrpca").splitlines()
    assert verdict == ["- a: behind on edge_rmse (2.00x cgal_jet); no one baseline is "
                       "ahead on every figure at once",
                       "- b: behind on rmse (2.00x cgal_jet), chamfer (2.00x cgal_jet); "
                       "ahead on every figure at once: cgal_jet"]
    # a baseline row that lacks a figure the default's row has is not ahead on it
    rows = [_row("c", "mrpca", 1.0, 2.0), _row("c", "cgal_jet", 0.5)]
    assert A.ahead_on_every_figure(rows[0], rows[1:]) == []
    rows[1]["edge_rmse"] = 1.9
    assert A.ahead_on_every_figure(rows[0], rows[1:]) == [rows[1]]


def test_render_rewrites_the_markdown_and_keeps_the_json(tmp_path, monkeypatch):
    out = tmp_path / "docs" / "benchmarks"
    out.mkdir(parents=True)
    monkeypatch.setattr(A, "OUT_DIR", out)
    monkeypatch.setattr(A, "REPO", tmp_path)
    meta = dict(command="python -m benchmarks.accuracy --quick", generated="2000-01-01")
    text = json.dumps({"meta": meta, "rows": ROWS})   # not the layout the report writes
    (out / "accuracy-quick.json").write_text(text)
    assert A.main(["--quick", "--render"]) == 0
    assert (out / "accuracy-quick.json").read_text() == text    # the source, untouched
    md = (out / "accuracy-quick.md").read_text()
    assert "## Scorecard of mrpca (default)" in md
    assert f"Regenerate: `{meta['command']}`" in md
    # --no-write would have nothing to leave undone: refused, not silently ignored
    (out / "accuracy-quick.md").unlink()
    with pytest.raises(SystemExit) as exc:
        A.main(["--quick", "--render", "--no-write"])
    assert exc.value.code == 2 and not (out / "accuracy-quick.md").exists()
    assert "- b: behind on rmse (2.00x cgal_jet), chamfer (2.00x cgal_jet)" in md


@pytest.mark.parametrize(("dataset", "surface", "similarity"),
                         [("planes150", "flat", "angle"), ("sphere", "curved", "curved")])
def test_a_default_row_says_what_each_automatic_parameter_became(dataset, surface,
                                                                 similarity):
    from mrpca.core import Params
    from mrpca.core.mrpca import CloudFrame

    from benchmarks.datasets import Case
    from benchmarks.scoring import prepare

    truth = prepare(Case(dataset, n=3000, sigma=0.01))
    row = A.run_mrpca(truth, Params())
    # what denoise runs with: the frame's resolution of the defaults
    used = CloudFrame.of(truth.cloud.points, Params()).resolve(Params())
    got = row["resolved"]
    assert (got["surface"], got["similarity"]) == (surface, similarity)
    assert (got["k"], got["iterations"], got["sigma_theta"], got["normal_source"]) == (
        used.k, used.iterations, used.sigma_theta, used.normal_source)
    assert got["boundary_blur"] == pytest.approx(used.boundary_blur / truth.cloud.sigma)
    assert got["crease_k"] == used.crease_k and (used.crease_k > 0) == (surface == "flat")
    table = A.choices_table([row])
    assert table.splitlines()[2].startswith(f"| {truth.case.label} | {surface} | ")
    # an explicit value is no choice of the cloud's
    explicit = A.run_mrpca(truth, Params(k=20, iterations=2))["resolved"]
    assert "k" not in explicit and "iterations" not in explicit


def test_a_cached_baseline_row_is_not_reused_once_the_case_s_ground_truth_changes(tmp_path):
    """The cache key holds the ground truth, not only the input: the cube's creases were
    once found late, and its cached rows (without an edge figure) kept being served."""
    import dataclasses

    from mrpca.core import synthetic

    from benchmarks.datasets import Case
    from benchmarks.scoring import Truth

    case = Case("cube", n=1500)
    cloud = synthetic.cube(1500, noise=0.01, seed=3)
    same = synthetic.cube(1500, noise=0.01, seed=3)
    no_creases = dataclasses.replace(cloud, creases=cloud.creases[:0])
    other_surface = dataclasses.replace(cloud, surface=synthetic.octahedron(10).surface)
    moved = dataclasses.replace(cloud, clean=cloud.clean + 1e-3)
    flagged = dataclasses.replace(cloud, is_outlier=~cloud.is_outlier)
    noisier = dataclasses.replace(cloud, sigma=2 * cloud.sigma)
    baseline = A.BASELINES["pca_projection"]
    cache = A.BaselineCache(tmp_path / "cache.json")
    cache.put(Truth(case, cloud), baseline, {"k": 20}, {"rmse": 1.0, "edge_rmse": 2.0})
    assert cache.get(Truth(case, same), baseline, {"k": 20}) == {"rmse": 1.0, "edge_rmse": 2.0}
    for changed in (no_creases, other_surface, moved, flagged, noisier):
        assert Truth(case, changed).fingerprint != Truth(case, cloud).fingerprint
        assert cache.get(Truth(case, changed), baseline, {"k": 20}) is None
    ball = synthetic.sphere(800, noise=0.01, seed=1)
    bigger = dataclasses.replace(ball, surface=synthetic.Sphere(ball.surface.centre, 1.5))
    assert Truth(case, ball).fingerprint == Truth(case, synthetic.sphere(800, noise=0.01,
                                                                         seed=1)).fingerprint
    assert Truth(case, bigger).fingerprint != Truth(case, ball).fingerprint
