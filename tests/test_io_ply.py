"""PLY I/O: ASCII and binary (both byte orders) keep every vertex property and every other
element; truncated and malformed files give a reason."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import CorruptInput, UnsupportedFormat
from mrpca.core.io import FormatWarning, read_cloud, read_truth, write_cloud

ENCODINGS = {"ascii": "<", "binary_little_endian": "<", "binary_big_endian": ">"}
_PLY_TYPE = {"f4": "float", "f8": "double", "u1": "uchar", "i4": "int", "i2": "short"}


def _vertices(n: int = 60, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    v = np.zeros(n, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "u1"),
                           ("green", "u1"), ("blue", "u1"), ("label", "i4"),
                           ("quality", "f8"), ("nx", "f4"), ("ny", "f4"), ("nz", "f4")])
    for f in ("x", "y", "z", "quality", "nx", "ny", "nz"):
        v[f] = rng.normal(size=n)
    for f in ("red", "green", "blue"):
        v[f] = rng.integers(0, 256, n)
    v["label"] = rng.integers(-1000, 1000, n)
    return v


def make_ply(path: Path, encoding: str, vertices: np.ndarray, faces=()) -> Path:
    """A PLY file written independently of mrpca (triangles and quads mixed)."""
    head = ["ply", f"format {encoding} 1.0", "comment made by the test",
            f"element vertex {len(vertices)}"]
    head += [f"property {_PLY_TYPE[vertices.dtype[f].str[1:]]} {f}" for f in vertices.dtype.names]
    if len(faces):
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    body = b""
    if encoding == "ascii":
        rows = [" ".join(repr(x.item()) for x in row) for row in vertices]
        rows += [" ".join(map(str, [len(f), *f])) for f in faces]
        body = ("\n".join(rows) + "\n").encode()
    else:
        order = ENCODINGS[encoding]
        body = vertices.astype(vertices.dtype.newbyteorder(order)).tobytes()
        for f in faces:
            body += np.array([len(f)], "u1").tobytes() + np.array(f, order + "i4").tobytes()
    path.write_bytes(("\n".join(head) + "\n").encode() + body)
    return path


FACES = [(0, 1, 2), (2, 3, 4, 5), (5, 6, 7), (7, 8, 9, 10, 11)]


@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_ply_round_trip_keeps_properties_faces_and_encoding(encoding, tmp_path):
    v = _vertices()
    src = make_ply(tmp_path / "in.ply", encoding, v, FACES)
    cloud = read_cloud(src)
    assert cloud.format == "ply" and len(cloud) == len(v)
    np.testing.assert_array_equal(cloud.points, np.stack([v["x"], v["y"], v["z"]], 1))
    moved = cloud.points + 0.25
    write_cloud(tmp_path / "out.ply", cloud, moved)
    out = read_cloud(tmp_path / "out.ply")
    assert out.header.encoding == encoding
    # positions in the declared type (float), the rest untouched
    np.testing.assert_array_equal(out.points, moved.astype(np.float32).astype(np.float64))
    for name in ("red", "green", "blue", "label", "quality", "nx", "ny", "nz"):
        assert out.attributes[name].dtype.str[1:] == v.dtype[name].str[1:]
        np.testing.assert_array_equal(out.attributes[name], v[name])
    # the face element survives byte for byte
    assert out.trailer == cloud.trailer and len(out.trailer) > 0
    _, faces = read_truth(tmp_path / "out.ply")
    assert len(faces) == 1 + 2 + 1 + 3  # fan triangles of a 3-, 4-, 3- and 5-gon


def test_ply_normals_overwrite_existing_nx_and_score_is_added(tmp_path):
    v = _vertices()
    cloud = read_cloud(make_ply(tmp_path / "in.ply", "binary_little_endian", v))
    normals = np.tile([0.0, 0.0, 1.0], (len(v), 1))
    write_cloud(tmp_path / "o.ply", cloud, cloud.points, normals=normals,
                outlier_score=np.full(len(v), 0.5))
    out = read_cloud(tmp_path / "o.ply")
    names = [p[0] for p in out.header.vertices.props]
    assert names.count("nx") == 1 and names[-1] == "mrpca_outlier"
    assert (out.attributes["nz"] == 1).all() and (out.attributes["mrpca_outlier"] == 0.5).all()


def test_real_ascii_ply_keeps_colours(tmp_path):
    src = shared_file("pointclouds/sfm2view_statue.ply")
    cloud = read_cloud(src)
    assert cloud.points.shape == (12892, 3)
    write_cloud(tmp_path / "s.ply", cloud, cloud.points)
    out = read_cloud(tmp_path / "s.ply")
    np.testing.assert_array_equal(out.points, cloud.points)
    for c in ("red", "green", "blue"):
        np.testing.assert_array_equal(out.attributes[c], cloud.attributes[c])


@pytest.mark.parametrize("encoding", list(ENCODINGS))
def test_truncated_ply_is_rejected_with_reason(encoding, tmp_path):
    src = make_ply(tmp_path / "in.ply", encoding, _vertices(200))
    data = src.read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(data[:len(data) * 2 // 3])
    with pytest.raises(CorruptInput, match=r"cut.ply: truncated: the header says 200 "
                                           r"vertices but the file ends after \d+"):
        read_cloud(cut)


@pytest.mark.parametrize("text, match", [
    (b"", "the file is empty"),
    (b"plyx\n", "not a PLY file"),
    (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n", "no end_header"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"end_header\n1 2\n", "no z property"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quux x\nend_header\n",
     "unknown property type"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n1 2 3\n1 2 oops\n", "line 9: cannot read"),
    (b"ply\nformat binary_little_endian 1.0\ncomment cut\nelement ver",
     r"truncated: the file ends in the middle of the PLY header \(line 4\)"),
    # an integer property's text not wrapped or truncated into its type (found by review:
    # uchar 300 read as 44, -1 as 255, an int's 1.7 as 1; 0..1 colours as 0)
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
     b"property float z\nproperty uchar red\nend_header\n1 2 3 10\n1 2 3 300\n",
     r"vertex 2: property red is a uint8 \(0 to 255\), but holds 300"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nproperty int id\nend_header\n1 2 3 1.7\n",
     r"vertex 1: property id is a int32 .* but holds 1.7"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
     b"property float z\nproperty uchar red\nend_header\n1 2 3 -1\n", "holds -1"),
])
def test_malformed_ply_is_corrupt_input_naming_the_problem(text, match, tmp_path):
    assert_unreadable(tmp_path / "bad.ply", text, match)


def test_a_property_named_twice_is_kept_under_a_distinct_name_said_where_written(tmp_path):
    """Two vertex properties of one name (the second 'x' too) are both attributes, the
    second as 'a_2': a PLY written back has the input's header; another format has both,
    with a warning naming the property's places and the name written."""
    src = tmp_path / "in.ply"
    src.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n"
                    b"property float y\nproperty float z\nproperty uchar a\nproperty float a"
                    b"\nproperty float x\nend_header\n1 2 3 4 5.5 9\n6 7 8 9 10.5 9\n")
    cloud = read_cloud(src)
    np.testing.assert_array_equal(cloud.points, [[1, 2, 3], [6, 7, 8]])
    assert {k: v.tolist() for k, v in cloud.attributes.items()} == {
        "a": [4, 9], "a_2": [5.5, 10.5], "x_2": [9, 9]}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_cloud(tmp_path / "out.ply", cloud, cloud.points)
    assert (tmp_path / "out.ply").read_bytes().split(b"end_header")[0] == \
        src.read_bytes().split(b"end_header")[0]
    with pytest.warns(FormatWarning) as said:
        write_cloud(tmp_path / "out.csv", cloud, cloud.points)
    assert [str(w.message) for w in said] == [
        "in.ply: the vertex element names 'x' in properties 1 and 6: property 6 is written "
        "as 'x_2' (rename them to choose the names)",
        "in.ply: the vertex element names 'a' in properties 4 and 5: property 5 is written "
        "as 'a_2' (rename them to choose the names)"]
    assert (tmp_path / "out.csv").read_text().splitlines() == [
        "x,y,z,a,a_2,x_2", "1.0,2.0,3.0,4,5.5,9.0", "6.0,7.0,8.0,9,10.5,9.0"]


def assert_unreadable(path: Path, content: bytes, match: str, error=CorruptInput) -> None:
    """A file with ``content`` is rejected with ``error`` whose message matches."""
    path.write_bytes(content)
    with pytest.raises(error, match=match):
        read_cloud(path)


@pytest.mark.parametrize("prop", ["property int64 x", "property list uint64 int faces",
                                  "property float16 quality"])
def test_a_numeric_type_ply_does_not_have_is_unsupported_not_corrupt(prop, tmp_path):
    """int64 and the like are types other tools' PLY writers use, not damage."""
    element = "element face 1\n" if "list" in prop else ""
    text = (f"ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z"
            f"\nproperty float w\n{element}{prop}\nend_header\n1 2 3\n")
    name, t = prop.split()[-1], prop.split()[-2 if "list" not in prop else 2]
    assert_unreadable(tmp_path / "odd.ply", text.encode(),
                      rf"^odd.ply: property '{name}' has type '{t}', which PLY does not have "
                      r"\(PLY's: char, uchar, short, ushort, int, uint, float, double\): "
                      r"write it as int or double$", UnsupportedFormat)


def test_unknown_ply_format_is_unsupported(tmp_path):
    assert_unreadable(tmp_path / "odd.ply",
                      b"ply\nformat binary_middle_endian 1.0\nelement vertex 0\nend_header\n",
                      "binary_middle_endian", UnsupportedFormat)


def test_nan_in_ply_is_read_and_left_to_validation(tmp_path):
    v = _vertices(10)
    v["y"][3] = np.nan
    cloud = read_cloud(make_ply(tmp_path / "nan.ply", "ascii", v))
    assert np.isnan(cloud.points[3, 1]) and np.isfinite(np.delete(cloud.points, 3, 0)).all()


def _int_ply(path: Path, ptype: str, xyz) -> Path:
    v = np.zeros(len(xyz), dtype=[(a, _PLY_NUMPY[ptype]) for a in "xyz"])
    for i, a in enumerate("xyz"):
        v[a] = np.asarray(xyz)[:, i]
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {len(v)}",
            *[f"property {ptype} {a}" for a in "xyz"], "end_header"]
    path.write_bytes(("\n".join(head) + "\n").encode() + v.tobytes())
    return path


_PLY_NUMPY = {"short": "<i2", "uchar": "u1", "int": "<i4"}


def test_integer_ply_coordinates_are_rounded_to_the_nearest_value(tmp_path):
    cloud = read_cloud(_int_ply(tmp_path / "s.ply", "short", [[0, 0, 0], [5, 5, 5]]))
    new = np.array([[0.9, -0.9, 1.6], [4.4, -1.6, 30000.2]])
    write_cloud(tmp_path / "o.ply", cloud, new)
    out = read_cloud(tmp_path / "o.ply")
    assert out.header.vertices.props[0][1] == "short"
    np.testing.assert_array_equal(out.points, [[1, -1, 2], [4, -2, 30000]])


def test_integer_ply_coordinates_out_of_range_are_clipped_with_a_warning(tmp_path):
    cloud = read_cloud(_int_ply(tmp_path / "u.ply", "uchar", [[0, 0, 0], [255, 1, 1]]))
    with pytest.warns(FormatWarning, match=r"outside the range of the file's uchar "
                                           r"coordinates \(0\.\.255\)"):
        write_cloud(tmp_path / "o.ply", cloud, np.array([[-1.2, 0.2, 3], [256.4, 1, 1]]))
    np.testing.assert_array_equal(read_cloud(tmp_path / "o.ply").points,
                                  [[0, 0, 3], [255, 1, 1]])  # not 255 and 0 (wrapped)
