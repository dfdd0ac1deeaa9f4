"""Bad input through `mrpca`: one line `mrpca: error: <reason>` on stderr, the error's exit
code, no traceback and no output file."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import CorruptInput, InvalidInput, InvalidParameters, UnsupportedFormat
from mrpca.service.cli import denoise as denoise_cmd
from mrpca.service.cli import main
from test_io_ply import _vertices, make_ply


def fails(argv, capsys, code: int, match: str) -> str:
    """Run the CLI; it must exit ``code`` with one error line containing ``match``."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == code, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrpca: error: "), err
    assert match in lines[0], lines[0]
    return lines[0]


def _denoise(tmp_path, src, *extra, out="o.ply"):
    return ["denoise", str(src), str(tmp_path / out), "--k", "5", "--iterations", "1",
            *extra]


@pytest.mark.parametrize("name", ["empty.laz", "empty.las", "empty.ply", "empty.xyz",
                                  "empty.off"])
def test_empty_file_is_rejected(name, tmp_path, capsys):
    (tmp_path / name).write_bytes(b"")
    fails(_denoise(tmp_path, tmp_path / name), capsys, CorruptInput.exit_code,
          f"{name}: the file is empty")
    assert not (tmp_path / "o.ply").exists()


@pytest.mark.parametrize("rel", ["las/autzen_trim.laz", "las/autzen_trim.las"])
def test_truncated_las_and_laz_are_rejected(rel, tmp_path, capsys):
    data = shared_file(rel).read_bytes()
    cut = tmp_path / ("cut" + rel[-4:])
    cut.write_bytes(data[:len(data) // 3])
    fails(_denoise(tmp_path, cut), capsys, CorruptInput.exit_code,
          "truncated: the header says 110000 points")


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_truncated_ply_is_rejected(encoding, tmp_path, capsys):
    src = make_ply(tmp_path / "in.ply", encoding, _vertices(300))
    data = src.read_bytes()
    src.write_bytes(data[:len(data) // 2])
    fails(_denoise(tmp_path, src), capsys, CorruptInput.exit_code,
          "truncated: the header says 300 vertices")


@pytest.mark.parametrize("inp, out", [("in.pcd", "o.ply"), ("in.xyz", "o.e57")])
def test_unknown_extension_is_rejected_before_any_work(inp, out, tmp_path, capsys):
    (tmp_path / inp).write_text("1 2 3\n" * 20)
    bad = inp if inp.endswith(".pcd") else out
    fails(_denoise(tmp_path, tmp_path / inp, out=out), capsys, UnsupportedFormat.exit_code,
          f"{bad}: unsupported file format")


@pytest.mark.parametrize("out, why", [("missing/o.xyz", "no such folder"),
                                      ("folder.xyz", "it is a folder"),
                                      ("in.xyz/o.xyz", "not a folder")])
@pytest.mark.parametrize("command", ["denoise", "submit"])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(command, out, why,
                                                                     tmp_path, capsys):
    (tmp_path / "in.xyz").write_text("1 2 3\n" * 20)
    (tmp_path / "folder.xyz").mkdir()
    argv = _denoise(tmp_path, tmp_path / "in.xyz", out=out)
    if command == "submit":  # refused before the (unreachable) server is asked anything
        argv = ["submit", argv[1], "-o", argv[2], *argv[3:], "--server", "http://127.0.0.1:9"]
    line = fails(argv, capsys, 1, f"cannot write {tmp_path / out}: ")
    assert line.endswith(why), line


def test_a_ply_whose_vertices_are_not_its_first_element_is_refused_before_any_work(
        tmp_path, capsys, monkeypatch):
    """The PLY writer cannot keep such a file's elements: said before the denoising,
    not after it (the reader takes the file)."""
    rows = "".join(f"{i % 5} {i // 5} {(i * 7) % 3}\n" for i in range(40))
    (tmp_path / "cam.ply").write_text("ply\nformat ascii 1.0\nelement camera 1\n"
                                      "property float f\nelement vertex 40\nproperty float x\n"
                                      "property float y\nproperty float z\nend_header\n1.0\n"
                                      + rows)

    def work(job, progress=None):
        raise AssertionError("the work started")

    monkeypatch.setattr(denoise_cmd, "execute", work)
    fails(_denoise(tmp_path, tmp_path / "cam.ply"), capsys, UnsupportedFormat.exit_code,
          "cam.ply: writing PLY files whose vertex element is not the first")
    monkeypatch.undo()
    assert main(_denoise(tmp_path, tmp_path / "cam.ply", "-q", out="o.xyz")) == 0


def test_outlier_score_into_off_is_refused_before_any_work(tmp_path, capsys):
    # a parameter error, as the service's 422 says (found by a docs audit: exit 4 here,
    # which says "a format mrpca does not read or write", and OFF is one it writes)
    fails(_denoise(tmp_path, tmp_path / "missing.xyz", "--outlier-score", out="o.off"),
          capsys, InvalidParameters.exit_code, "OFF has no place for the outlier score")


def test_format_warnings_are_one_line_each(tmp_path, capsys):
    src = shared_file("meshes/punet_camel.off")
    assert main(_denoise(tmp_path, src, "-q", out="o.xyz")) == 0
    assert capsys.readouterr().err == \
        "mrpca: warning: o.xyz: not representable in XYZ, dropped: 5000 faces\n"


def test_fewer_than_k_points(tmp_path, capsys):
    (tmp_path / "few.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n1 1 0\n")
    fails(_denoise(tmp_path, tmp_path / "few.xyz"), capsys, InvalidInput.exit_code,
          "few.xyz: the cloud has 4 point(s); K=5 needs at least 5")


def test_exactly_k_points_is_enough(tmp_path):
    # K counts the point itself (the help says so): K points make one neighbourhood.
    (tmp_path / "five.xyz").write_text("0 0 0\n1 0 0\n0 1 0\n1 1 0\n0.5 0.5 0.01\n")
    assert main(_denoise(tmp_path, tmp_path / "five.xyz", "-q", out="o.xyz")) == 0
    out = np.loadtxt(tmp_path / "o.xyz")
    assert out.shape == (5, 3) and np.isfinite(out).all()


@pytest.mark.parametrize("bad", ["nan", "inf", "-inf"])
def test_nan_or_inf_coordinates_in_xyz(bad, tmp_path, capsys):
    rows = [f"{i} {i % 3} {i % 5}" for i in range(30)]
    rows[7] = f"7 {bad} 2"
    (tmp_path / "n.xyz").write_text("\n".join(rows) + "\n")
    fails(_denoise(tmp_path, tmp_path / "n.xyz"), capsys, InvalidInput.exit_code,
          "n.xyz: 1 point(s) have NaN or infinite coordinates (first at index 7)")


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian"])
def test_nan_or_inf_coordinates_in_ply(encoding, tmp_path, capsys):
    v = _vertices(40)
    v["x"][3], v["z"][9] = np.nan, np.inf
    src = make_ply(tmp_path / "n.ply", encoding, v)
    fails(_denoise(tmp_path, src), capsys, InvalidInput.exit_code,
          "2 point(s) have NaN or infinite coordinates (first at index 3)")


def test_all_points_identical(tmp_path, capsys):
    (tmp_path / "same.xyz").write_text("1 2 3\n" * 40)
    fails(_denoise(tmp_path, tmp_path / "same.xyz"), capsys, InvalidInput.exit_code,
          "all points are identical")


@pytest.mark.parametrize("tiled", [[], ["--tile-points", "100", "--workers", "1"]])
@pytest.mark.parametrize("kind", ["line", "two places"])
def test_points_on_one_line_are_refused(kind, tiled, tmp_path, capsys):
    """No surface to fit: every plane through the line fits it, and the output would be
    the input unchanged. In one process and through the tiles (the file streamed)."""
    t = np.linspace(0.0, 1.0, 300)[:, None]
    pts = (np.c_[t, 2 * t, 3 * t + 1] if kind == "line"
           else np.repeat([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], 150, axis=0))
    np.savetxt(tmp_path / "l.xyz", pts)
    fails(_denoise(tmp_path, tmp_path / "l.xyz", *tiled, out="o.xyz"), capsys,
          InvalidInput.exit_code, "l.xyz: the points lie on one line: there is no surface")
    assert not (tmp_path / "o.xyz").exists()


@pytest.mark.parametrize("tiled", [[], ["--tile-points", "100", "--workers", "1"]])
@pytest.mark.parametrize("scale", [1e-40, 1e40, 1e160])
def test_coordinates_too_small_or_too_large_to_compute_with_are_refused(
        scale, tiled, tmp_path, capsys):
    """Found by review: a cloud scaled by 1e160 failed in the eigensolver ('did not
    converge'), one by 1e-200 was called a line, and between them runs failed inside.
    The cloud's extent is held to what float64 squared distances compute with."""
    rng = np.random.default_rng(0)
    pts = np.c_[rng.random((300, 2)), 0.01 * rng.random(300)] * scale
    np.savetxt(tmp_path / "s.xyz", pts)
    fails(_denoise(tmp_path, tmp_path / "s.xyz", *tiled, out="o.xyz"), capsys,
          InvalidInput.exit_code, f"s.xyz: the cloud is {np.ptp(pts, axis=0).max():.3g} "
          f"units across, outside the 1e-30 to 1e+30")
    assert not (tmp_path / "o.xyz").exists()


def test_a_strip_a_millionth_as_wide_as_long_is_a_surface(tmp_path):
    rng = np.random.default_rng(0)
    pts = np.c_[rng.uniform(0, 1000, 400), rng.uniform(0, 1e-3, 400), np.zeros(400)]
    np.savetxt(tmp_path / "s.xyz", pts)
    assert main(_denoise(tmp_path, tmp_path / "s.xyz", "-q", out="o.xyz")) == 0


def test_duplicate_points_are_legal(tmp_path, capsys):
    rng = np.random.default_rng(0)
    pts = np.repeat(rng.normal(size=(60, 3)), 3, axis=0)
    (tmp_path / "dup.xyz").write_text("".join(" ".join(map(repr, p)) + "\n"
                                              for p in pts.tolist()))
    assert main(_denoise(tmp_path, tmp_path / "dup.xyz", "-q", out="o.xyz")) == 0
    assert len((tmp_path / "o.xyz").read_text().splitlines()) == 180


@pytest.mark.parametrize("args, match", [
    (["--k", "2"], "integer >= 3, got 2"),
    (["--rpca-iters", "0"], "rpca_iters (t) must be an integer >= 1 and <= 1000, got 0"),
    (["--tau", "-1"], "tau (τ) must be a finite number >= 0"),
    (["--lambda0", "-0.5"], "lambda0 (λ0) must be a finite number >= 0"),
    (["--sigma-theta", "0"], "sigma_theta (σθ) must be 'auto' or a finite number > 0"),
    (["--sigma-theta", "-3"], "sigma_theta (σθ) must be 'auto' or a finite number > 0"),
    (["--faithful", "--preset", "paper"], "--faithful conflicts with --preset paper"),
    (["--orient", "viewpoint"], "needs --viewpoint"),
    (["--orient", "mst", "--no-normals"], "cannot go with --no-normals"),
])
def test_bad_parameters_are_rejected_before_reading(args, match, tmp_path, capsys):
    # the input does not even exist: parameters are checked first
    argv = ["denoise", str(tmp_path / "missing.laz"), str(tmp_path / "o.laz"), *args]
    fails(argv, capsys, InvalidParameters.exit_code, match)


def test_workers_with_a_scheduler_is_refused_before_the_scheduler_is_tried(tmp_path, capsys):
    # found by a user test: --workers was ignored; nothing listens at port 9
    src = tmp_path / "in.xyz"
    src.write_text("0 0 0\n1 0 0\n0 1 0\n1 1 0.1\n")
    argv = ["denoise", str(src), str(tmp_path / "o.xyz"), "--scheduler", "tcp://127.0.0.1:9",
            "--workers", "7"]
    fails(argv, capsys, InvalidParameters.exit_code,
          "workers (--workers) sizes the embedded cluster; with a scheduler")


def test_missing_input_file(tmp_path, capsys):
    fails(_denoise(tmp_path, tmp_path / "missing.laz"), capsys, InvalidInput.exit_code,
          "missing.laz: no such file")


@pytest.mark.parametrize("command", ["denoise", "submit"])
def test_an_output_that_is_the_input_is_refused_before_any_work(command, tmp_path, capsys):
    """Writing the result over the input would destroy it: refused by name, the file
    kept, and for submit before any server is asked (none listens on port 9)."""
    src = tmp_path / "in.xyz"
    src.write_text("".join(f"{i % 7} {i // 7} {i % 3}\n" for i in range(60)))
    before = src.read_bytes()
    (tmp_path / "link.xyz").symlink_to(src)
    server = ["--server", "http://127.0.0.1:9"] if command == "submit" else []
    for out in ("in.xyz", "link.xyz", "./in.xyz"):
        argv = [command, str(src), *(["-o"] if command == "submit" else []),
                str(tmp_path / out), *server]
        fails(argv, capsys, InvalidParameters.exit_code, "is the input: choose another path")
    assert src.read_bytes() == before


@pytest.mark.parametrize("name", ["scans", "scans.ply"])
def test_a_folder_as_input_is_named_a_folder(name, tmp_path, capsys):
    (tmp_path / name).mkdir()
    fails(_denoise(tmp_path, tmp_path / name), capsys, InvalidInput.exit_code,
          f"{name}: is a folder, not a point-cloud file")


@pytest.mark.parametrize("argv", [["denoise"], ["denoise", "a.las", "b.las", "--k", "x"],
                                  ["denoise", "a.las", "b.las", "--tau", "big"],
                                  ["frobnicate"], []])
def test_usage_errors_exit_2(argv, capsys):
    """One line, like every other error, pointing at the help (not the usage block)."""
    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrpca: error: "), lines
    assert lines[0].endswith("--help)") and "usage:" not in lines[0]


@pytest.mark.parametrize("args", [["--solver", "IRLS"], ["--k", "AUTO"],
                                  ["--preset", "Fandisk"], ["--orient", "Up"],
                                  ["--split", "2D"]])
def test_words_are_case_insensitive_as_on_the_server(args):
    from mrpca.service.cli import build_parser
    ns = build_parser().parse_args(["denoise", "a.las", "b.las", *args])
    dest = args[0].lstrip("-")
    assert getattr(ns, dest) == args[1].lower()


@pytest.mark.parametrize(("args", "match"), [
    (["--limit", "0"], "argument --limit: expected a whole number 1-1000, got '0'"),
    (["--limit", "5000"], "argument --limit: expected a whole number 1-1000, got '5000'"),
    (["--offset", "-1"], "argument --offset: expected a whole number 0 or more, got '-1'"),
])
def test_a_page_out_of_range_is_refused_here_not_by_the_server(args, match, capsys):
    # port 9: nothing listens, so a request sent would fail with exit 12 instead
    assert main(["jobs", *args, "--server", "http://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.strip().splitlines()) == 1


def test_a_count_option_says_what_it_wants_not_a_function_name(capsys):
    assert main(["serve", "--jobs", "0"]) == 2
    err = capsys.readouterr().err
    assert "argument --jobs: invalid positive integer value: '0'" in err, err


def test_ctrl_c_exits_130_without_traceback(tmp_path, capsys, monkeypatch):
    def interrupted(job, progress=None):
        raise KeyboardInterrupt

    monkeypatch.setattr(denoise_cmd, "execute", interrupted)
    assert main(_denoise(tmp_path, shared_file("las/simple.las"))) == 130
    err = capsys.readouterr().err
    assert err == "mrpca: interrupted\n"
    # with a work folder of its own, what a rerun does with it
    work = tmp_path / "work"
    assert main([*_denoise(tmp_path, shared_file("las/simple.las")), "--work-dir",
                 str(work)]) == 130
    err = capsys.readouterr().err
    assert err == (f"mrpca: interrupted; the stages done are kept in {work}: run the same "
                   "command to resume\n")


@pytest.mark.parametrize("how", ["SIGTERM", "Ctrl-C"])
def test_sigterm_and_ctrl_c_clean_up_with_one_line(how, tmp_path):
    """A container stop or a batch time limit sends SIGTERM: the run stops with one line,
    exit 128 + 15, and leaves no temporary work folder behind (a tiled run's shards). A
    terminal's Ctrl-C sends SIGINT to the whole process group, the Dask workers
    included: one line too, exit 130 (each worker printed a KeyboardInterrupt traceback)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from mrpca.core import synthetic
    cloud = synthetic.two_planes(6000, 150.0, noise=0.01, seed=0)
    np.savetxt(tmp_path / "in.xyz", cloud.points)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    cmd = [sys.executable, "-m", "mrpca.service.cli", "denoise", str(tmp_path / "in.xyz"),
           str(tmp_path / "out.xyz"), "--tile-points", "1500", "--workers", "2",
           "--iterations", "30"]
    proc = subprocess.Popen(cmd, env=dict(os.environ, TMPDIR=str(tmp)), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    deadline = time.monotonic() + 90
    # the workers are up: a tile-stage is done
    while not any(tmp.glob("mrpca-*/**/s001/t*.json")) and proc.poll() is None:
        assert time.monotonic() < deadline, "no tile-stage was done"
        time.sleep(0.1)
    if how == "SIGTERM":
        proc.send_signal(signal.SIGTERM)
    else:
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    sig, line = (signal.SIGTERM, "terminated") if how == "SIGTERM" else \
        (signal.SIGINT, "interrupted")
    assert proc.returncode == 128 + sig, err
    assert err.strip().splitlines() == [f"mrpca: {line}"], err
    assert not list(tmp.glob("mrpca-*")), "the work folder was left behind"
    assert not (tmp_path / "out.xyz").exists()


def test_unexpected_error_is_one_line_unless_debug(tmp_path, capsys, monkeypatch):
    def broken(job, progress=None):
        raise ZeroDivisionError("float division by zero")

    monkeypatch.setattr(denoise_cmd, "execute", broken)
    line = fails(_denoise(tmp_path, shared_file("las/simple.las")), capsys, 1,
                 "unexpected ZeroDivisionError: float division by zero")
    assert line.endswith("(run with --debug for the traceback)")
    with pytest.raises(ZeroDivisionError):
        main(["--debug", *_denoise(tmp_path, shared_file("las/simple.las"))])
    with pytest.raises(ZeroDivisionError):
        main([*_denoise(tmp_path, shared_file("las/simple.las")), "--debug"])


@pytest.mark.parametrize("argv, match", [
    (["demo", "--points", "2000", "--seed", "-1"], "--seed must be at least 0, got -1"),
    (["demo", "--points", "2000", "--keep", "{file}"], "--keep {file}: not a folder"),
    (["denoise", "{src}", "{out}", "--k", "5", "--work-dir", "{file}"],
     "work_dir {file}: not a folder"),
    (["jobs", "--server", "http://127.0.0.1:9", "--timeout", "0"],
     "the timeout must be a positive number of seconds, got 0.0"),
    (["jobs", "--server", "http://127.0.0.1:9", "--timeout", "-1"],
     "the timeout must be a positive number of seconds, got -1.0"),
])
def test_bad_folders_seeds_and_timeouts_are_named_not_crashes(argv, match, tmp_path, capsys):
    names = dict(file=str(tmp_path / "a-file"), src=str(tmp_path / "in.xyz"),
                 out=str(tmp_path / "o.xyz"))
    (tmp_path / "a-file").write_text("not a folder")
    (tmp_path / "in.xyz").write_text("1 2 3\n" * 20)
    fails([a.format(**names) for a in argv], capsys, InvalidParameters.exit_code,
          match.format(**names))
    assert not (tmp_path / "o.xyz").exists()


def test_eval_refuses_a_truth_without_size_or_area(tmp_path, capsys):
    (tmp_path / "out.xyz").write_text("0 0 0\n1 1 0\n0 1 1\n")
    (tmp_path / "flat.obj").write_text("v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n")
    (tmp_path / "point.xyz").write_text("1 2 3\n1 2 3\n")
    fails(["eval", str(tmp_path / "out.xyz"), "--truth", str(tmp_path / "flat.obj")], capsys,
          InvalidInput.exit_code, "flat.obj: the truth mesh has no area")
    fails(["eval", str(tmp_path / "out.xyz"), "--truth", str(tmp_path / "point.xyz"),
           "--json"], capsys, InvalidInput.exit_code, "point.xyz: the truth is a single point")


def test_a_negative_ply_vertex_count_is_a_corrupt_file(tmp_path, capsys):
    (tmp_path / "neg.ply").write_text("ply\nformat ascii 1.0\nelement vertex -300\n"
                                      "property float x\nproperty float y\nproperty float z\n"
                                      "end_header\n")
    fails(_denoise(tmp_path, tmp_path / "neg.ply"), capsys, CorruptInput.exit_code,
          "element needs a name and a count >= 0")


def test_a_reader_that_stops_early_ends_the_command_quietly(tmp_path):
    """`mrpca denoise ... --json | head`: stdout's reader gone is no error of the run (no
    "unexpected BrokenPipeError", no "Exception ignored" at exit); the status is a
    SIGPIPE death's, 141, and the output file is written."""
    import os
    import subprocess
    import sys

    rng = np.random.default_rng(0)
    src = tmp_path / "small.xyz"
    np.savetxt(src, np.c_[rng.random((400, 2)), 0.01 * rng.standard_normal(400)])
    read, write = os.pipe()
    os.close(read)  # the reader has gone before the command writes
    try:
        p = subprocess.run([sys.executable, "-m", "mrpca.service.cli", "denoise", str(src),
                            str(tmp_path / "out.xyz"), "--k", "10", "--iterations", "1",
                            "--json"], stdout=write, stderr=subprocess.PIPE, timeout=300)
    finally:
        os.close(write)
    assert p.returncode == 141 and p.stderr == b"", p.stderr.decode()
    assert (tmp_path / "out.xyz").is_file()

