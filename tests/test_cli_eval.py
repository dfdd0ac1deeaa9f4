"""`mrpca eval OUT --truth TRUTH`: exact distances to a mesh or nearest-point distances to a
cloud, absolute and relative to the truth's bounding-box diagonal."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import metrics, synthetic
from mrpca.core.errors import CorruptInput, InvalidInput, UnsupportedFormat
from mrpca.core.io import read_truth
from mrpca.service.cli import main
from test_cli_errors import fails


def _write_xyz(path, pts) -> None:
    path.write_text("".join(" ".join(map(repr, p)) + "\n" for p in pts.tolist()))


def _eval_json(cloud, truth, capsys) -> dict:
    assert main(["eval", str(cloud), "--truth", str(truth), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_eval_against_a_mesh_uses_exact_triangle_distances(tmp_path, capsys):
    truth = shared_file("meshes/fandisk.obj")
    verts, faces = read_truth(truth)
    surface = metrics.TriangleSurface(verts, faces)
    noisy = synthetic.from_mesh(surface, 3000, noise=0.004, seed=1).points
    _write_xyz(tmp_path / "c.xyz", noisy)
    doc = _eval_json(tmp_path / "c.xyz", truth, capsys)
    d = surface.distance(noisy)
    assert doc["truth"] == "mesh" and doc["n"] == 3000
    assert doc["rmse"] == pytest.approx(metrics.rmse(d), rel=1e-12)
    assert doc["max_distance"] == pytest.approx(d.max(), rel=1e-12)
    diag = np.linalg.norm(verts.max(0) - verts.min(0))
    assert doc["bbox_diagonal"] == pytest.approx(diag)
    assert doc["rmse_relative"] == pytest.approx(metrics.rmse(d) / diag)


def test_points_on_the_truth_score_zero(tmp_path, capsys):
    truth = shared_file("meshes/spot.obj")
    verts, faces = read_truth(truth)
    _write_xyz(tmp_path / "v.xyz", verts[faces].mean(axis=1))  # face centroids
    doc = _eval_json(tmp_path / "v.xyz", truth, capsys)
    assert doc["rmse"] == pytest.approx(0.0, abs=1e-12)
    assert doc["max_distance"] == pytest.approx(0.0, abs=1e-12)


def test_eval_against_a_point_truth_uses_nearest_points(tmp_path, capsys):
    truth = shared_file("las/simple.las")
    verts, _ = read_truth(truth)
    shifted = verts + [0.0, 0.0, 0.5]
    _write_xyz(tmp_path / "s.xyz", shifted)
    doc = _eval_json(tmp_path / "s.xyz", truth, capsys)
    assert doc["truth"] == "points"
    assert doc["max_distance"] <= 0.5 + 1e-9 and doc["rmse"] > 0


def test_human_readable_report_names_each_figure(tmp_path, capsys):
    truth = shared_file("meshes/punet_camel.off")
    verts, _ = read_truth(truth)
    _write_xyz(tmp_path / "v.xyz", verts + 0.001)
    assert main(["eval", str(tmp_path / "v.xyz"), "--truth", str(truth)]) == 0
    out = capsys.readouterr().out
    for word in ("rmse", "mean_distance", "max_distance", "chamfer", "of the diagonal"):
        assert word in out


@pytest.mark.parametrize("truth, code, match", [
    ("missing.obj", InvalidInput.exit_code, "missing.obj: no such file"),
    ("t.stl", UnsupportedFormat.exit_code, "unsupported truth format"),
    ("bad.obj", CorruptInput.exit_code, "no 'v' vertex lines"),
    ("scans", InvalidInput.exit_code, "scans: is a folder"),
])
def test_bad_truth_is_a_one_line_error(truth, code, match, tmp_path, capsys):
    _write_xyz(tmp_path / "c.xyz", np.eye(3))
    (tmp_path / "t.stl").write_text("solid x\n")
    (tmp_path / "bad.obj").write_text("# nothing here\n")
    (tmp_path / "scans").mkdir()
    fails(["eval", str(tmp_path / "c.xyz"), "--truth", str(tmp_path / truth)], capsys, code,
          match)


@pytest.mark.parametrize("name, text, match", [
    ("t.xyz", "0 0 0\n1 0 0\n0 1 0\ninf 2 2\n1 1 1\n",
     "t.xyz: 1 point(s) have NaN or infinite coordinates (first at index 3)"),
    ("t.obj", "v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n",
     "t.obj: 1 vertex(es) have NaN or infinite coordinates (first at index 2)"),
])
def test_a_truth_with_one_bad_vertex_says_which(name, text, match, tmp_path, capsys):
    _write_xyz(tmp_path / "c.xyz", np.eye(3))
    (tmp_path / name).write_text(text)
    fails(["eval", str(tmp_path / "c.xyz"), "--truth", str(tmp_path / name)], capsys,
          InvalidInput.exit_code, match)


def test_nan_in_the_evaluated_cloud_is_rejected(tmp_path, capsys):
    (tmp_path / "c.xyz").write_text("0 0 0\nnan 1 1\n")
    fails(["eval", str(tmp_path / "c.xyz"), "--truth", str(shared_file("meshes/spot.obj"))],
          capsys, InvalidInput.exit_code, "NaN or infinite")


def test_a_cloud_in_other_units_than_the_truth_is_warned_about(tmp_path, capsys):
    truth = shared_file("meshes/fandisk.obj")
    surface = metrics.TriangleSurface(*read_truth(truth))
    pts = synthetic.from_mesh(surface, 2000, noise=0.004, seed=1).points
    _write_xyz(tmp_path / "m.xyz", pts)
    assert main(["eval", str(tmp_path / "m.xyz"), "--truth", str(truth)]) == 0
    assert "warning" not in capsys.readouterr().err  # the same units: no word
    _write_xyz(tmp_path / "mm.xyz", pts * 1000.0)
    assert main(["eval", str(tmp_path / "mm.xyz"), "--truth", str(truth), "--json"]) == 0
    out, err = capsys.readouterr()
    assert "of the truth's diagonal from fandisk.obj (RMSE), outside its bounding box: " \
        "are the two in the same units and the same frame?" in err
    assert json.loads(out)["warning"] in err


def test_a_cloud_just_beside_a_flat_truth_is_not_warned_about(tmp_path, capsys):
    (tmp_path / "square.off").write_text("OFF\n4 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n"
                                         "3 0 1 2\n3 0 2 3\n")
    rng = np.random.default_rng(0)
    pts = np.c_[rng.random((500, 2)), 1e-4 + 1e-5 * rng.random(500)]  # all above z = 0
    _write_xyz(tmp_path / "c.xyz", pts)
    doc = _eval_json(tmp_path / "c.xyz", tmp_path / "square.off", capsys)
    assert "warning" not in doc and doc["rmse"] < 2e-4
