"""The studies that docs/benchmarks/README.md quotes. benchmarks/recentre.py: with noise
along the normals the default's output sits inside a sphere, and re-centring it in the
input's noise band takes that bias out, gross outliers left out. benchmarks/oracles.py:
the bend it ranks points by is |H| r_K of the noise-free surface, and the thickness is
the distance to the other side of a part. benchmarks/seeds.py: which rows and baselines it
re-runs on other draws, and why seed 1 is not one. benchmarks/table.py: the rows behind,
each with the share of its surface on thin parts."""

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from scipy.spatial import cKDTree

from benchmarks import oracles, seeds
from benchmarks import recentre as recentre_study
from benchmarks.accuracy import case_from
from benchmarks.datasets import Case, mesh_available
from benchmarks.oracles import bend
from benchmarks.recentre import recentre
from benchmarks.scoring import Truth, prepare, thickness
from benchmarks.table import baseline_rows, margins, table_rows


def _radial(cloud, pos):
    rho = np.linalg.norm(cloud.clean[~cloud.is_outlier], axis=1).mean()
    return (np.linalg.norm(pos[~cloud.is_outlier], axis=1) - rho) / cloud.d_bb


def test_recentring_takes_out_the_default_s_inward_bias():
    cloud = synthetic.sphere(6000, noise=0.02, seed=3)             # noise along the normals
    # MRPCA's own output: the final bilateral pass moves a sphere out and takes part of
    # the bias itself (-1.42e-3 -> -0.61e-3 d_bb here)
    res = denoise(cloud.points, Params(bilateral_passes=0))
    sigma = res.frame.noise.measured_sigma
    before = _radial(cloud, res.positions).mean()
    moved = recentre(cloud.points, res.positions, res.normals, res.outlier_score > 0.5, sigma)
    after = _radial(cloud, moved).mean()
    assert before < -0.5e-3                       # inside the sphere by sigma^2 / rho or so
    assert abs(after) < 0.25 * abs(before)


def test_gross_outliers_do_not_pull_the_surface():
    """Most of the outliers' residuals are far over 3 sigma: they give nothing, whether
    or not the run's score flags them (RMSE 0.95 of the default's here; with every
    residual counted 1.02)."""
    cloud = synthetic.sphere(6000, noise=0.01, outliers=0.05, seed=5)
    res = denoise(cloud.points, Params())
    sigma = res.frame.noise.measured_sigma
    moved = recentre(cloud.points, res.positions, res.normals, res.outlier_score > 0.5, sigma)
    keep = ~cloud.is_outlier
    rmse = lambda x: np.sqrt((cloud.surface.distance(x[keep]) ** 2).mean())  # noqa: E731
    assert rmse(moved) <= 0.99 * rmse(res.positions)


def test_the_oracle_reads_a_sphere_s_bend_as_r_k_over_its_radius():
    cloud = synthetic.sphere(6000, noise=0.0, seed=2)
    rho = np.linalg.norm(cloud.clean, axis=1).mean()
    q = bend(cloud.clean, cloud.normals, 40)
    r_k = np.median(np.sort(np.linalg.norm(cloud.clean[:200, None] - cloud.clean[None], axis=2),
                            axis=1)[:, 40])
    assert np.median(q) == pytest.approx(r_k / rho, rel=0.1)
    plane = synthetic.two_planes(6000, 180.0, noise=0.0, seed=2)
    assert np.median(bend(plane.clean, plane.normals, 40)) < 1e-6


def test_the_oracle_reads_a_slab_s_thickness_and_no_other_side_on_a_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 1, (4000, 2))
    top = np.c_[xy[:2000], np.full(2000, 0.05)]
    bottom = np.c_[xy[2000:], np.zeros(2000)]
    n = np.r_[np.tile([0, 0, 1.0], (2000, 1)), np.tile([0, 0, -1.0], (2000, 1))]
    t = thickness(np.r_[top, bottom], n)
    assert np.median(t) == pytest.approx(0.05, rel=0.1)       # the gap, plus in-plane reach
    assert np.isinf(thickness(bottom, n[2000:])).all()
    # a reach of 8 holds one side only; bounded by a distance, the search widens until it
    # finds the other side or passes the bound
    assert np.isinf(thickness(np.r_[top, bottom], n, reach=8)).mean() > 0.9
    wide = thickness(np.r_[top, bottom], n, reach=8, within=0.1)
    np.testing.assert_allclose(wide, t, rtol=1e-12)
    assert np.isinf(thickness(np.r_[top, bottom], n, reach=8, within=0.04)).all()
    # one neighbour (the point itself) finds no other side; widened, the same gap
    assert np.isinf(thickness(top, n[:2000], reach=1)).all()
    np.testing.assert_allclose(thickness(np.r_[top, bottom], n, reach=1, within=0.1), t)


def _slab(sigma):
    """A slab 0.05 thick, its two faces sampled without noise, at a stated sigma."""
    rng = np.random.default_rng(1)
    xy = rng.uniform(0, 1, (6000, 2))
    clean = np.c_[xy, np.where(np.arange(6000) < 3000, 0.05, 0.0)]
    normals = np.zeros_like(clean)
    normals[:, 2] = np.where(np.arange(6000) < 3000, 1.0, -1.0)
    cloud = synthetic.SyntheticCloud(clean, clean, normals, None, np.empty((0, 2, 3)),
                                     np.zeros(6000, bool), sigma)
    return Truth(Case("probe", sigma=sigma), cloud)


@pytest.mark.parametrize(("sigma", "share"), [(0.02, 1.0), (0.01, 0.0)])
def test_a_slab_is_thin_where_its_gap_is_under_three_sigma(sigma, share):
    """Truth.thin, the table's reading of a thin part: a slab 0.05 thick is thin at
    sigma 0.02 (3 sigma 0.06) and not at 0.01 (0.03)."""
    assert _slab(sigma).thin.mean() == pytest.approx(share, abs=0.01)


def test_the_table_command_lists_the_rows_behind_with_their_thin_share(monkeypatch, capsys):
    from benchmarks import table

    def rows(label, mine, jet, taubin):
        return {"mrpca": dict(label=label, method="mrpca", rmse=mine),
                "cgal_jet": dict(method="cgal_jet", rmse=jet),
                "o3d_taubin": dict(method="o3d_taubin", rmse=taubin)}

    failed = rows("failed", 9.0, 1.0, 1.1)
    failed["mrpca"]["error"] = "MemoryError"       # a failed run: no verdict, as in the report
    fake = {"dbb/thin/n6000/normal/s0.02/o0/seed0": rows("thin", 1.2, 1.0, 1.1),
            "dbb/thick/n6000/normal/s0.01/o0/seed0": rows("thick", 0.9, 1.0, 1.1),
            "dbb/failed/n6000/normal/s0.01/o0/seed0": failed}
    monkeypatch.setattr(table, "table_rows", lambda: fake)
    monkeypatch.setattr(table, "prepare", lambda case: _slab(case.sigma))

    class Cache:      # the cached runs of the row behind: one of them ahead on its figure
        def rows_of(self, truth):
            return [dict(method="cgal_jet", setting={"k": 24}, rmse=1.0),
                    dict(method="o3d_taubin", setting={"k": 20}, rmse=1.3)]

    monkeypatch.setattr(table, "BaselineCache", Cache)
    assert table.main([]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1 and out[0].split() == [
        "thin", "thin", "1.000", "edge", "band", "-", "rmse", "1.20x", "cgal_jet;", "ahead",
        "on", "every", "figure", "at", "once:", "cgal_jet", "k=24"]
    table.main(["--all"])
    out = capsys.readouterr().out
    assert "thick" in out and "ahead" in out and "failed" not in out
    assert "0.00-0.01     0 of  1" in out and "0.60-1.00     1 of  1" in out


def test_the_seed_study_re_runs_every_row_behind_and_those_within_near_of_it():
    by = table_rows()
    behind = {m["mrpca"]["label"] for m in by.values()
              if max(margins(m["mrpca"], baseline_rows(m)).values()) > 1}
    picked = {label: max(margins(m0, base).values())
              for _key, label, m0, base in seeds.close_rows()}
    assert behind and behind <= set(picked)
    assert all(v > 1 - seeds.NEAR for v in picked.values())
    assert "cube nrm 0.5%" in picked and picked["cube nrm 0.5%"] < 1   # near, ahead
    assert len(picked) < len(by)                   # the far-ahead rows are not re-run


def test_the_seed_study_keeps_each_figure_s_best_baseline_and_drops_the_far_ones():
    row = lambda name, **f: dict(method=name, **f)  # noqa: E731
    base = [row("a", rmse=1.0, chamfer=2.0), row("b", rmse=1.2, chamfer=1.0),
            row("c", rmse=1.3, chamfer=2.4), row("d", rmse=2.0, chamfer=3.0)]
    kept = [r["method"] for r in seeds.rivals(base, rival=1.25)]
    assert kept == ["a", "b"]                      # c is 1.3x and 2.4x, d further
    assert [r["method"] for r in seeds.rivals(base, rival=1.35)] == ["a", "b", "c"]


def test_the_seed_study_refuses_the_table_s_draw_the_reference_seed_and_unknown_rows(capsys):
    for args in (["--seeds", "0"], ["--seeds", "1"], ["--seeds", "2,1"],
                 ["--cases", "cube nrm 0.7%"]):
        with pytest.raises(SystemExit) as exc:
            seeds.main(args)
        assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "reference" in err and "no row of the table is labelled 'cube nrm 0.7%'" in err


@pytest.mark.parametrize("args", [["k", "--cases", "cube nrm 1.0%,cube nrm 0.7%"],
                                  ["--cases", "sphere nrm 2.0%,bogus"]])
def test_the_oracle_and_recentring_studies_refuse_a_row_the_table_lacks(args, capsys):
    # before, a study of an unknown label studied nothing and exited 0, which reads as
    # "no row behind"
    study = oracles if args[0] == "k" else recentre_study
    with pytest.raises(SystemExit) as exc:
        study.main(args)
    assert exc.value.code == 2
    named = capsys.readouterr().err.split("labelled ", 1)[1].split(" (", 1)[0]
    assert named == ("'cube nrm 0.7%'" if args[0] == "k" else "'bogus'")   # not the known


def test_the_pictures_command_refuses_a_picture_it_does_not_draw(capsys):
    from benchmarks import pictures

    with pytest.raises(SystemExit) as exc:
        pictures.main(["--only", "fandisk,transects"])
    assert exc.value.code == 2
    assert "no picture named 'transects'" in capsys.readouterr().err


def test_seed_1_s_clean_sample_is_the_chamfer_reference():
    """Why the study refuses seed 1: a mesh case drawn with it samples its clean points
    with the reference's own draws, so every output's Chamfer reads low."""
    why = mesh_available("fandisk")
    if why:
        pytest.skip(why)
    key = "dbb/fandisk/n20000/normal/s0.01/o0/seed"
    one, two = prepare(case_from(key + "1")), prepare(case_from(key + "2"))
    assert np.array_equal(one.cloud.clean, one.reference)
    ref = set(map(tuple, two.reference))
    assert not any(tuple(p) in ref for p in two.cloud.clean)


@pytest.mark.parametrize(("mine", "run"), [(0.9, ["a", "b", "far"]), (1.1, ["a", "b"])])
def test_a_draw_ahead_of_the_rivals_is_checked_against_every_baseline(monkeypatch, mine, run):
    """Only the rivals run first; where the default is ahead of them all, the far
    baselines run too, so that a draw read as ahead is ahead of every baseline."""
    figs = {"a": 1.0, "b": 1.1, "far": 3.0}
    ran = []

    def fake_rows(truth, baseline, settings, cache):
        ran.append(settings[0]["name"])
        return [dict(method=settings[0]["name"], rmse=figs[settings[0]["name"]])]

    monkeypatch.setattr(seeds, "prepare", lambda case: case)
    monkeypatch.setattr(seeds, "BASELINES", dict.fromkeys(figs))
    monkeypatch.setattr(seeds, "_baseline_rows", fake_rows)
    monkeypatch.setattr(seeds, "run_mrpca", lambda truth, params: dict(rmse=mine))
    base = [dict(method=n, setting={"name": n}, rmse=v) for n, v in figs.items()]
    _, rows = seeds.rerun("dbb/cube/n20000/normal/s0.01/o0/seed0", 2, base, None, None)
    assert ran == run and [r["method"] for r in rows] == run



def test_the_density_study_thins_a_cloud_as_a_scanner_sees_it():
    """benchmarks/density.py: each drawn point kept with probability (r_min / r)^2, so
    at twice the distance a quarter as many are kept."""
    from benchmarks.density import thinned

    case = Case("planes150", n=40_000, noise_kind="normal", sigma=0.005)
    full, cloud = prepare(case).cloud, thinned(case, 0.03)
    lo, hi = full.clean.min(axis=0), full.clean.max(axis=0)
    scanner = lo - 0.03 * (hi - lo)
    r_all = np.linalg.norm(full.clean - scanner, axis=1)
    r_kept = np.linalg.norm(cloud.clean - scanner, axis=1)

    def kept(x):  # the share kept of the points drawn at about x from the scanner
        return (np.abs(r_kept / x - 1) < 0.05).sum() / (np.abs(r_all / x - 1) < 0.05).sum()

    near, far = np.quantile(r_all, [0.2, 0.9])
    assert kept(near) / kept(far) == pytest.approx((far / near) ** 2, rel=0.15)
    assert len(cloud.points) < 0.5 * len(full.points)
    # the kept points are drawn points, their noise as drawn
    assert cKDTree(full.points).query(cloud.points)[0].max() == 0.0


def test_the_density_rule_grows_k_as_the_density_to_the_power_gamma():
    from benchmarks.density import density_multiplier, spacing

    rng = np.random.default_rng(4)
    dense = np.c_[rng.uniform(0, 1, (8000, 2)), np.zeros(8000)]
    sparse = np.c_[rng.uniform([1, 0], [2, 1], (2000, 2)), np.zeros(2000)]  # 1/4 as dense

    def inner(x, x0):  # away from the square's rim
        return ((x[:, :2] - [x0, 0] > 0.15) & (x[:, :2] - [x0, 0] < 0.85)).all(axis=1)

    m = density_multiplier(spacing(np.r_[dense, sparse])[1], 2 / 3)
    ratio = np.median(m[:8000][inner(dense, 0)]) / np.median(m[8000:][inner(sparse, 1)])
    assert ratio == pytest.approx(4 ** (2 / 3), rel=0.1)
    plane = np.c_[rng.uniform(0, 1, (10000, 2)), np.zeros(10000)]
    uniform = density_multiplier(spacing(plane)[1], 2 / 3)[inner(plane, 0)]
    # a uniform plane's K stays about as it is: the median's, give or take the spacing's
    # own scatter (x 0.82-1.26 over 90% of the points at gamma 2/3)
    assert np.median(uniform) == pytest.approx(1.0, abs=0.03)
    assert np.quantile(uniform, 0.05) > 0.75 and np.quantile(uniform, 0.95) < 1.35


def test_the_in_plane_density_reads_the_sampling_not_the_noise():
    """benchmarks/density.py: the density read in the surface's plane tells a thinned
    cloud from a noisy one, where the distance to the 16th nearest mixes the two."""
    from mrpca.core.density import SPREAD_GATE

    from benchmarks.density import density_spread, inplane_density

    rng = np.random.default_rng(5)
    dense = np.c_[rng.uniform(0, 1, (8000, 2)), np.zeros(8000)]
    sparse = np.c_[rng.uniform([1, 0], [2, 1], (2000, 2)), np.zeros(2000)]  # 1/4 as dense
    rho = inplane_density(np.r_[dense, sparse])

    def inner(x, x0):  # away from the squares' rims
        return ((x[:, :2] - [x0, 0] > 0.2) & (x[:, :2] - [x0, 0] < 0.8)).all(axis=1)

    ratio = np.median(rho[:8000][inner(dense, 0)]) / np.median(rho[8000:][inner(sparse, 1)])
    assert ratio == pytest.approx(4.0, rel=0.1)
    # a uniform plane's own density: 10000 points on the unit square
    plane = np.c_[rng.uniform(0, 1, (10000, 2)), np.zeros(10000)]
    assert np.median(inplane_density(plane)[inner(plane, 0)]) == pytest.approx(1e4, rel=0.1)
    # noise across the plane as wide as the spacing: the density read is the same, and
    # its spread that of the sampling's own scatter, far below the two squares'
    noisy = plane + np.c_[np.zeros((10000, 2)), rng.normal(0, 0.01, 10000)]
    assert np.median(inplane_density(noisy)[inner(plane, 0)]) == pytest.approx(1e4, rel=0.1)
    noisy_spread = density_spread(noisy)[0]
    assert noisy_spread < 1.1 * density_spread(plane)[0]
    assert density_spread(np.r_[dense, sparse])[0] > SPREAD_GATE > noisy_spread
