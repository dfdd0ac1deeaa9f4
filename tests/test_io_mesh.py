"""Ground truth for `mrpca eval`: OBJ, OFF and PLY meshes become triangles (polygons
fanned, OBJ v/vt/vn and negative indices understood); clouds give no faces."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import CorruptInput, UnsupportedFormat
from mrpca.core.io import read_truth
from test_io_ply import FACES, _vertices, make_ply

SQUARE = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\n"


def _obj(tmp_path, text: str):
    p = tmp_path / "m.obj"
    p.write_text(text)
    return read_truth(p)


def test_obj_quads_are_fan_triangulated_and_slashes_ignored(tmp_path):
    v, f = _obj(tmp_path, "# square\n" + SQUARE + "vt 0 0\nvn 0 0 1\nf 1/1/1 2/2/1 3//1 4/4\n")
    np.testing.assert_array_equal(v[2], [1, 1, 0])
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3]])


def test_obj_negative_indices_count_back_from_the_vertices_so_far(tmp_path):
    v, f = _obj(tmp_path, SQUARE + "f -4 -3 -2\nv 2 2 0\nf -1 -2 -3\n")
    np.testing.assert_array_equal(f, [[0, 1, 2], [4, 3, 2]])


def test_obj_without_faces_is_a_point_truth(tmp_path):
    v, f = _obj(tmp_path, SQUARE)
    assert f is None and v.shape == (4, 3)


@pytest.mark.parametrize("text, match", [
    ("", "the file is empty"),
    ("# nothing\nvt 0 0\n", "no 'v' vertex lines"),
    (SQUARE + "f 1 2 9\n", "refers to vertex 9 but there are 4"),
    (SQUARE + "f 0 1 2\n", "start at 1"),
    (SQUARE + "f 1 2 x\n", "not an integer"),
    ("v 0 0 0\nv 1 0 x\n", r"vertex 2: coordinate 'x' is not a number$"),
])
def test_malformed_obj_is_corrupt_input(text, match, tmp_path):
    with pytest.raises(CorruptInput, match=match):
        _obj(tmp_path, text)


@pytest.mark.parametrize("rel, nv, nf", [("meshes/spot.obj", 2930, 5856),
                                         ("meshes/fandisk.obj", 6475, 12946),
                                         ("meshes/punet_icosahedron.off", 2562, 5120),
                                         ("meshes/fertility.off", 4494, 9000)])
def test_shared_meshes_read_with_their_face_counts(rel, nv, nf):
    v, f = read_truth(shared_file(rel))
    assert v.shape == (nv, 3) and f.shape == (nf, 3)
    assert f.min() >= 0 and f.max() < nv


def test_off_faces_match_the_file(tmp_path):
    p = tmp_path / "q.off"
    p.write_text("OFF\n# a comment\n5 2 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 2 2\n"
                 "4 0 1 2 3\n3 1 4 2 255 0 0\n")
    v, f = read_truth(p)
    np.testing.assert_array_equal(f, [[0, 1, 2], [0, 2, 3], [1, 4, 2]])


@pytest.mark.parametrize("encoding", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_ply_mixed_polygons_are_read_in_every_encoding(encoding, tmp_path):
    v = _vertices(12)
    src = make_ply(tmp_path / "m.ply", encoding, v, FACES)
    verts, f = read_truth(src)
    np.testing.assert_array_equal(verts[:, 0], v["x"])
    expected = []
    for poly in FACES:
        expected += [(poly[0], poly[j], poly[j + 1]) for j in range(1, len(poly) - 1)]
    np.testing.assert_array_equal(f, expected)


def test_ply_uniform_triangles_take_the_fast_path_and_agree(tmp_path):
    tris = [(i, i + 1, i + 2) for i in range(10)]
    src = make_ply(tmp_path / "t.ply", "binary_little_endian", _vertices(12), tris)
    _, f = read_truth(src)
    np.testing.assert_array_equal(f, tris)


def test_truncated_binary_ply_faces_are_rejected(tmp_path):
    src = make_ply(tmp_path / "m.ply", "binary_little_endian", _vertices(12), FACES)
    data = src.read_bytes()
    src.write_bytes(data[:-10])
    with pytest.raises(CorruptInput, match="truncated"):
        read_truth(src)


def test_cloud_files_are_point_truths():
    v, f = read_truth(shared_file("las/simple.laz"))
    assert f is None and v.shape == (1065, 3)


def test_unknown_truth_extension_lists_obj_too(tmp_path):
    p = tmp_path / "t.stl"
    p.write_bytes(b"solid")
    with pytest.raises(UnsupportedFormat, match=r"\.obj"):
        read_truth(p)
