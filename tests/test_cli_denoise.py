"""`mrpca denoise IN OUT` end to end: whole real files through the CLI, every attribute kept,
only the positions changed (to the core's result), normals and scores written on request."""

from __future__ import annotations

import io
import json
import re
import subprocess
import sys

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import Params, denoise
from mrpca.core.io import read_cloud
from mrpca.core.sides import auto_side_gate
from mrpca.service.cli import build_parser, main
from mrpca.service.cli import denoise as denoise_cmd
from test_io_las import assert_las_round_trip
from test_io_ply import _vertices, make_ply

FAST = ["--k", "6", "--iterations", "1", "--rpca-iters", "5"]


@pytest.fixture
def results(monkeypatch):
    """For each run of the command, what the in-memory core gives on the same points with
    the same parameters: the file written through the worker must hold exactly that."""
    seen = []
    real = denoise_cmd.execute

    def spy(job, progress=None):
        out = real(job, progress)
        seen.append(denoise(read_cloud(job.src).points, job.params))
        return out

    monkeypatch.setattr(denoise_cmd, "execute", spy)
    return seen


@pytest.mark.parametrize("rel", [
    "las/simple.las", "las/autzen_trim.laz", "las/test1_4.las", "las/1_4_w_evlr.laz",
    pytest.param("las/las_with_several_extra_byte_bloc.laz", marks=pytest.mark.slow)])
def test_las_and_laz_round_trip_through_mrpca_denoise(rel, tmp_path, results, capsys):
    src = shared_file(rel)
    dst = tmp_path / ("out" + src.suffix)
    assert main(["denoise", str(src), str(dst), *FAST]) == 0
    (res,) = results
    # both noise figures resolved from the measured noise: isotropic assumed, so all of
    # it is in-plane and no curvature correction is left to make
    assert res.params.boundary_blur > 0
    assert res.params.curvature_sigma == 0.0
    # the weights' similarity and normals by the facet statistic (step 12 of
    # docs/algorithm.md): one of its two pairs, whichever this file reads as
    assert (res.params.similarity, res.params.normal_source) in (("curved", "own"),
                                                                 ("angle", "best"))
    # the crease step's fits: 2K, raised to its floor of 16 (mrpca.core.crease), on
    # flat-face clouds; 0 on curved ones
    assert res.params.crease_k == (16 if res.params.normal_source == "best" else 0)
    # the spreading moves by the measured noise-to-spacing ratio (mrpca.core.spread)
    assert res.params.spread_iterations == (5 if res.frame.noise.ratio >= 0.5 else 0)
    # the two-sides test where the noise estimate sees thin parts (mrpca.core.sides)
    assert res.params.side_gate == auto_side_gate(res.frame.noise)
    # the bilateral pass on curved surfaces without thin parts (mrpca.core.bilateral)
    assert res.params.bilateral_passes == (0 if res.params.normal_source == "best"
                                           or res.params.side_gate else 1)
    # one K for every point: a K given is every point's (mrpca.core.density)
    assert res.params.density_ref == 0.0
    assert res.params.replace(boundary_blur="auto", curvature_sigma="auto", sigma_theta="auto",
                              similarity="auto", normal_source="auto", crease_k="auto",
                              side_gate="auto", spread_iterations="auto",
                              bilateral_passes="auto", density_ref="auto") == \
        Params(k=6, iterations=1, rpca_iters=5)
    assert_las_round_trip(src, dst, res.positions)
    assert "denoised" in capsys.readouterr().out


def test_laz_to_las_conversion_through_the_cli(tmp_path, results):
    src = shared_file("las/simple.laz")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), *FAST, "-q"]) == 0
    assert_las_round_trip(src, tmp_path / "o.las", results[0].positions)
    assert read_cloud(tmp_path / "o.las").format == "las"


def test_normals_and_outlier_score_dims_when_asked(tmp_path, results):
    src = shared_file("las/simple.las")
    dst = tmp_path / "o.laz"
    assert main(["denoise", str(src), str(dst), *FAST, "--normals", "--outlier-score",
                 "-q"]) == 0
    out = laspy.read(dst)
    res = results[0]
    for i, name in enumerate(("normal_x", "normal_y", "normal_z")):
        np.testing.assert_array_equal(out[name], res.normals[:, i].astype(np.float32))
    np.testing.assert_array_equal(out["mrpca_outlier"], res.outlier_score.astype(np.float32))
    assert main(["denoise", str(src), str(tmp_path / "p.laz"), *FAST, "-q"]) == 0
    assert list(laspy.read(tmp_path / "p.laz").point_format.extra_dimension_names) == []


def test_orient_up_writes_upward_normals(tmp_path):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), *FAST, "--orient", "up",
                 "-q"]) == 0
    assert (laspy.read(tmp_path / "o.las")["normal_z"] >= 0).all()


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_ply_round_trip_through_the_cli_keeps_properties(encoding, tmp_path, results):
    v = _vertices(400, seed=2)
    src = make_ply(tmp_path / "in.ply", encoding, v)
    assert main(["denoise", str(src), str(tmp_path / "o.ply"), *FAST, "-q"]) == 0
    out = read_cloud(tmp_path / "o.ply")
    assert out.header.encoding == encoding
    np.testing.assert_array_equal(out.points,
                                  results[0].positions.astype(np.float32).astype(float))
    for name in ("red", "label", "quality", "nx"):
        np.testing.assert_array_equal(out.attributes[name], v[name])


@pytest.mark.parametrize("name, sep", [("in.xyz", " "), ("in.csv", ",")])
def test_text_round_trip_through_the_cli_keeps_columns(name, sep, tmp_path, results):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(300, 3))
    src = tmp_path / name
    src.write_text("".join(sep.join([*map(repr, p), str(i), "ok1"]) + "\n"
                           for i, p in enumerate(pts.tolist())))
    dst = tmp_path / ("o" + src.suffix)
    assert main(["denoise", str(src), str(dst), *FAST, "--outlier-score", "-q"]) == 0
    rows = [line.split(sep) for line in dst.read_text().splitlines()]
    assert [r[3:5] for r in rows] == [[str(i), "ok1"] for i in range(300)]
    got = np.array([[float(t) for t in r[:3]] for r in rows])
    np.testing.assert_array_equal(got, results[0].positions)
    assert all(0.0 <= float(r[5]) <= 1.0 for r in rows)


def test_json_prints_per_iteration_stats(tmp_path, capsys):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), "--k", "6", "--iterations",
                 "2", "--rpca-iters", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["points"] == 1065 and len(doc["iterations"]) == 2
    assert doc["params"]["engine"] in ("numba", "numpy")  # the one that ran, not 'auto'
    assert (doc["reruns"], doc["reused"]) == (0, 0) and doc["phases"]["stages"] > 0
    assert doc["params"]["k"] == 6 and doc["iterations"][1]["iteration"] == 2
    assert all(it["mean_displacement"] > 0 for it in doc["iterations"])


def test_classes_denoise_the_ground_alone_and_the_summary_says_how_far_points_moved(
        tmp_path, capsys):
    """Found by a user test: on a sparse aerial tile the default flattened the trees
    into the ground and pulled the ground up to them, and the summary's "the last
    iteration moved points by 0.18 on average" hid a mean move of 12.95 (at most 142)."""
    src = shared_file("las/simple.las")
    s = laspy.read(src)
    ground = np.asarray(s.classification) == 2
    dst = tmp_path / "ground.laz"
    assert main(["denoise", str(src), str(dst), *FAST, "--classes", "2"]) == 0
    said = capsys.readouterr().out
    a = laspy.read(dst)
    assert np.array_equal(a.Z[~ground], s.Z[~ground]), "the trees moved"
    moved = np.linalg.norm(np.column_stack([a.x - s.x, a.y - s.y, a.z - s.z])[ground], axis=1)
    m = re.search(r"denoised 276 points of 1065 \(classes 2; the other 789 written as they "
                  r"were\) .*; points moved ([\d.]+) on average, at most ([\d.]+); the last "
                  r"iteration [\d.]+\)", said)
    assert m, said
    assert float(m[1]) == pytest.approx(moved.mean(), rel=1e-2)
    assert float(m[2]) == pytest.approx(moved.max(), rel=1e-2)
    assert main(["denoise", str(src), str(dst), "--classes", "2,x"]) == 2
    assert "--classes: expected classification codes 0-255" in capsys.readouterr().err


def test_json_reports_the_k_that_auto_picked(tmp_path, capsys, results):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), "--k", "auto", "--iterations",
                 "1", "--rpca-iters", "5", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["params"]["k"] == results[0].params.k
    assert isinstance(doc["params"]["k"], int) and doc["params"]["k"] >= 3


def test_progress_bar_draws_once_per_tile_stage(tmp_path, capsys):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), "--k", "6", "--iterations",
                 "3", "--rpca-iters", "5", "--spread-iterations", "2", "--progress",
                 "-q"]) == 0
    captured = capsys.readouterr()
    assert captured.out == ""
    # stderr is not a terminal here (a log): one plain line per step, no redraw codes
    lines = captured.err.splitlines()
    # before the first tile-stage has finished, what runs until then
    assert lines[0].startswith("reading simple.las, estimating its noise, the first"), lines
    lines = lines[1:]
    # three iterations, then the spreading moves, each one tile-stage of the one tile
    n = 3 + 2
    assert [s[:40].count("#") for s in lines] == [round(30 * k / n) for k in range(1, n + 1)]
    assert f"{n}/{n} tile-stages" in lines[-1]
    assert f"spreading {n - 3} of {n - 3}" in lines[-1] and "iteration 3 of 3" in lines[2]
    assert "\r" not in captured.err and "\x1b" not in captured.err


def test_progress_bar_redraws_one_line_on_a_terminal():
    from mrpca.service.cli.progress import ProgressBar

    class Terminal(io.StringIO):
        def isatty(self):
            return True

    out = Terminal()
    with ProgressBar("steps", stream=out) as bar:
        for done in (1, 2):
            bar.update(done, 2)
    text = out.getvalue()
    assert text.count("\r") == 2 and text.count("\x1b[K") == 2 and text.endswith("\n")
    assert text.count("\n") == 1


def test_version_and_a_commands_own_usage(capsys):
    with pytest.raises(SystemExit) as stop:
        build_parser().parse_args(["--version"])
    assert stop.value.code == 0
    assert capsys.readouterr().out.startswith("mrpca ")
    assert main(["denoise", "a.las", "b.las", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == ("mrpca: error: unrecognized arguments: --bogus (see: mrpca denoise "
                           "--help)")


def test_no_progress_when_stderr_is_not_a_terminal(tmp_path, capsys):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), *FAST, "-q"]) == 0
    assert capsys.readouterr().err == ""


def test_preset_and_overrides_build_the_params(tmp_path, results):
    src = shared_file("las/simple.las")
    assert main(["denoise", str(src), str(tmp_path / "o.las"), "--faithful", "--k", "8",
                 "--iterations", "1", "--rpca-iters", "3", "-q"]) == 0
    assert results[0].params == Params.faithful(k=8, iterations=1, rpca_iters=3)


def test_help_names_each_parameter_with_symbol_and_default(capsys):
    assert main(["denoise", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for flag, symbol in (("--k", "K"), ("--iterations", "r"), ("--rpca-iters", "t"),
                         ("--lambda0", "λ0"), ("--sigma-theta", "σθ"), ("--tau", "τ")):
        assert flag in text
        assert f"[{symbol}; default:" in text


def test_python_dash_m_runs_the_cli(tmp_path):
    src = shared_file("las/simple.laz")
    ok = subprocess.run([sys.executable, "-m", "mrpca.service.cli", "denoise", str(src),
                         str(tmp_path / "o.laz"), *FAST, "-q"], capture_output=True,
                        text=True, timeout=300)
    assert (ok.returncode, ok.stdout, ok.stderr) == (0, "", "")
    assert len(read_cloud(tmp_path / "o.laz")) == 1065
