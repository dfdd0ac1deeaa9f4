"""Conversions between formats: values kept where the target can hold them (LAS 1.4 for
classes LAS 1.2 cannot store, 8-bit colours scaled to LAS's 16 bits and back), and a
FormatWarning for everything dropped or changed (text columns, faces, CRS/VLRs/EVLRs,
clipped or rounded values)."""

from __future__ import annotations

import warnings
from pathlib import Path

import laspy
import numpy as np
import pytest
from conftest import shared_file
from laspy.vlrs.known import WktCoordinateSystemVlr
from laspy.vlrs.vlrlist import VLRList
from mrpca.core.errors import CorruptInput
from mrpca.core.io import FormatWarning, open_reader, open_writer, read_cloud, write_cloud

_NUMPY = {"uchar": "u1", "ushort": "<u2", "float": "<f4", "int": "<i4"}


def _ply(path: Path, props: dict[str, tuple[str, list]], faces=()) -> Path:
    """A binary PLY whose vertex properties are ``name: (ply type, values)``."""
    n = len(next(iter(props.values()))[1])
    v = np.zeros(n, dtype=[(k, _NUMPY[t]) for k, (t, _) in props.items()])
    for k, (_, vals) in props.items():
        v[k] = vals
    head = ["ply", "format binary_little_endian 1.0", f"element vertex {n}",
            *[f"property {t} {k}" for k, (t, _) in props.items()]]
    body = v.tobytes()
    if len(faces):
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
        for f in faces:
            body += np.array([len(f)], "u1").tobytes() + np.array(f, "<i4").tobytes()
    path.write_bytes(("\n".join([*head, "end_header"]) + "\n").encode() + body)
    return path


def _xyz(n: int) -> dict[str, tuple[str, list]]:
    rng = np.random.default_rng(0)
    return {a: ("float", rng.random(n).tolist()) for a in "xyz"}


def _no_warnings(fn) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fn()


@pytest.mark.parametrize("classes, version, fmt", [([2, 6, 64, 200], "1.4", 6),
                                                   ([0, 2, 9, 31], "1.2", 0)])
def test_ply_classification_goes_to_las_unclipped(classes, version, fmt, tmp_path):
    src = _ply(tmp_path / "c.ply", {**_xyz(4), "classification": ("uchar", classes)})
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "c.las", cloud, cloud.points))
    out = laspy.read(tmp_path / "c.las")
    assert (str(out.header.version), out.header.point_format.id) == (version, fmt)
    assert out.header.global_encoding.wkt == (fmt >= 6)  # LAS 1.4: required from format 6
    np.testing.assert_array_equal(out.classification, classes)
    assert list(out.point_format.extra_dimension_names) == []
    # the streaming writer (which re-reads the source for the classes) writes the same
    bounds = (cloud.points.min(axis=0), cloud.points.max(axis=0))
    with open_reader(src) as r, open_writer(tmp_path / "s.las", src, bounds=bounds) as w:
        for _, xyz in r.iter_chunks(3):
            w.write(xyz)
    assert (tmp_path / "s.las").read_bytes() == (tmp_path / "c.las").read_bytes()


def test_values_no_las_field_holds_are_clipped_with_a_warning(tmp_path):
    src = _ply(tmp_path / "c.ply", {**_xyz(3), "classification": ("int", [1, 300, -2])})
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning, match=r"classification .* values outside 0\.\.255 "
                                           "clipped"):
        write_cloud(tmp_path / "c.las", cloud, cloud.points)
    np.testing.assert_array_equal(laspy.read(tmp_path / "c.las").classification, [1, 255, 0])


def test_text_intensity_of_any_case_is_the_las_dimension_and_rounding_warns(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("X Y Z Intensity\n0 0 0 7\n1 0 0 8\n0 1 0 9\n")
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "o.las", cloud, cloud.points))
    out = laspy.read(tmp_path / "o.las")
    assert list(out.point_format.extra_dimension_names) == []
    np.testing.assert_array_equal(out.intensity, [7, 8, 9])
    src.write_text("x y z intensity\n0 0 0 0.25\n1 0 0 0.5\n0 1 0 1\n")
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning, match="intensity .*non-integer values rounded"):
        write_cloud(tmp_path / "o.las", cloud, cloud.points)


def test_nan_and_infinities_in_a_las_integer_field_warn_saying_what_was_stored(tmp_path):
    """An integer field has no NaN: a text column's 'nan' stored as 0 (and an infinity as
    the field's bound) is said, with how many, as a clipped or rounded value is; counted
    over the whole file when it is written in chunks."""
    src = tmp_path / "in.csv"
    src.write_text("x,y,z,intensity,classification\n0,0,0,5,2\n1,0,0,nan,nan\n"
                   "0,1,0,inf,-inf\n1,1,0,nan,nan\n")
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning) as said:
        write_cloud(tmp_path / "o.las", cloud, cloud.points)
    text = sorted(str(w.message) for w in said)
    assert text == [
        "o.las: classification is an integer field of LAS point format 0: 2 NaN values "
        "stored as 0, 1 -inf value stored as 0 (under another name they would stay, in a "
        "float extra dimension)",
        "o.las: intensity is an integer field of LAS point format 0: 2 NaN values stored "
        "as 0, 1 +inf value stored as 65535 (under another name they would stay, in a "
        "float extra dimension)"]
    out = laspy.read(tmp_path / "o.las")
    np.testing.assert_array_equal(out.intensity, [5, 0, 65535, 0])
    np.testing.assert_array_equal(out.classification, [2, 0, 0, 0])
    bounds = (cloud.points.min(axis=0), cloud.points.max(axis=0))
    with pytest.warns(FormatWarning) as said:
        with open_reader(src) as r, open_writer(tmp_path / "s.las", src, bounds=bounds) as w:
            for _, xyz in r.iter_chunks(1):
                w.write(xyz)
    assert sorted(str(w.message) for w in said) == [t.replace("o.las", "s.las") for t in text]


@pytest.mark.parametrize("names", [("red", "green", "blue"), ("Red", "Green", "Blue")])
def test_8_bit_ply_colours_are_scaled_for_las_and_come_back_as_uchar(tmp_path, names):
    rgb = {c: ("uchar", [0, 7, 128, 255]) for c in names}
    cloud = read_cloud(_ply(tmp_path / "c.ply", {**_xyz(4), **rgb}))
    write_cloud(tmp_path / "c.las", cloud, cloud.points)
    las = laspy.read(tmp_path / "c.las")
    np.testing.assert_array_equal(las.red, np.array([0, 7, 128, 255]) * 257)
    write_cloud(tmp_path / "back.ply", read_cloud(tmp_path / "c.las"), cloud.points)
    back = read_cloud(tmp_path / "back.ply")
    for c in ("red", "green", "blue"):  # LAS's names, whatever the PLY's case
        assert back.attributes[c].dtype == np.uint8
        np.testing.assert_array_equal(back.attributes[c], [0, 7, 128, 255])


@pytest.mark.parametrize("head, sep", [("//X Y Z R G B", " "), ("x,y,z,r,g,b", ","),
                                       ("x,y,z,red,green,blue", ",")])
def test_8_bit_text_colours_are_las_colours_scaled_to_16_bits(head, sep, tmp_path):
    """CloudCompare's '//X Y Z R G B' header and r/g/b columns are LAS's colours; text
    colours that are all whole numbers 0..255 are 8-bit ones, scaled as PLY's uchar (not
    stored as near-black 16-bit values), read through the streaming writer alike; one
    value outside 0..255 or not whole: 16-bit values, stored as they are. The scaling is
    said (found by review: a LAS of 0..255 in its 16-bit fields, through text and back,
    came back x257 without a word)."""
    rows = ["0 0 0 255 0 9", "1 0 0 0 128 9", "0 1 0 7 255 9"]
    src = tmp_path / "in.txt"
    src.write_text("\n".join([head, *(r.replace(" ", sep) for r in rows)]) + "\n")
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning) as said:
        write_cloud(tmp_path / "c.las", cloud, cloud.points)
    assert [str(w.message) for w in said] == [
        "c.las: red, green and blue are whole numbers 0..255 in in.txt: read as 8-bit "
        "colours and scaled x257 to LAS's 16 bits"]
    las = laspy.read(tmp_path / "c.las")
    assert las.header.point_format.id == 2 and not list(las.point_format.extra_dimension_names)
    np.testing.assert_array_equal(np.c_[las.red, las.green, las.blue],
                                  np.array([[255, 0, 9], [0, 128, 9], [7, 255, 9]]) * 257)
    bounds = (cloud.points.min(axis=0), cloud.points.max(axis=0))
    with pytest.warns(FormatWarning, match="s.las: red, green and blue .* scaled x257"):
        with open_writer(tmp_path / "s.las", src, bounds=bounds) as w:
            w.write(cloud.points)
    np.testing.assert_array_equal(laspy.read(tmp_path / "s.las").red, las.red)
    src.write_text("\n".join([head, *(r.replace(" ", sep) for r in rows),
                              sep.join("0 0 1 256 0 0".split())]) + "\n")
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "c.las", cloud, cloud.points))
    np.testing.assert_array_equal(laspy.read(tmp_path / "c.las").red, [255, 0, 7, 256])


def test_r_g_b_columns_that_hold_no_colours_stay_extra_dimensions(tmp_path):
    """Found by review: r, g, b taken for colours whatever they held put floats 0..1
    into 16-bit colour fields as 0 and 1. Where they are not whole numbers 0..65535
    they stay what they were, float extra dimensions, bit for bit."""
    src = tmp_path / "in.txt"
    src.write_text("x y z r g b\n0 0 0 0.25 0.5 1\n1 0 0 0 0.75 0.125\n0 1 0 1 1 0\n")
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "c.las", cloud, cloud.points))
    las = laspy.read(tmp_path / "c.las")
    assert las.header.point_format.id == 0
    assert list(las.point_format.extra_dimension_names) == ["r", "g", "b"]
    np.testing.assert_array_equal(las.r, [0.25, 0, 1])


def test_16_bit_las_colours_stay_16_bit_in_ply(tmp_path):
    rgb = {c: ("ushort", [0, 1000, 65535]) for c in ("red", "green", "blue")}
    cloud = read_cloud(_ply(tmp_path / "c.ply", {**_xyz(3), **rgb}))
    write_cloud(tmp_path / "c.las", cloud, cloud.points)
    np.testing.assert_array_equal(laspy.read(tmp_path / "c.las").red, [0, 1000, 65535])
    write_cloud(tmp_path / "back.ply", read_cloud(tmp_path / "c.las"), cloud.points)
    back = read_cloud(tmp_path / "back.ply").attributes["red"]
    assert back.dtype == np.uint16
    np.testing.assert_array_equal(back, [0, 1000, 65535])


@pytest.mark.parametrize("colours, scaled", [("255 0 0|0 128 0|9 9 9", [65535, 0, 2313]),
                                             ("1.0 0 0|0 0.5 0|0 0 0", [65535, 0, 0])])
def test_coff_colours_are_scaled_to_las_16_bits(colours, scaled, tmp_path):
    rows = colours.split("|")
    src = tmp_path / "c.off"
    src.write_text("COFF\n3 0 0\n" + "".join(f"{i} {i % 2} 0 {c}\n"
                                             for i, c in enumerate(rows)))
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "c.las", cloud, cloud.points))
    np.testing.assert_array_equal(laspy.read(tmp_path / "c.las").red, scaled)


@pytest.mark.parametrize("ext", [".las", ".ply", ".off"])
def test_a_text_column_dropped_by_a_conversion_is_named_in_a_warning(ext, tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("x,y,z,label\n0,0,0,L0\n1,0,0,L1\n0,1,0,L2\n")
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning, match="dropped: text column label"):
        write_cloud(tmp_path / f"o{ext}", cloud, cloud.points)


@pytest.mark.parametrize("faces, what", [([(0, 1, 2)], "1 face$"),
                                         ([(0, 1, 2), (2, 1, 0)], "2 faces$")])
def test_ply_faces_dropped_by_a_conversion_to_las_are_named(faces, what, tmp_path):
    cloud = read_cloud(_ply(tmp_path / "m.ply", _xyz(3), faces))
    with pytest.warns(FormatWarning, match=f"not representable in LAS, dropped: {what}"):
        write_cloud(tmp_path / "o.las", cloud, cloud.points)


def _ply_faces(path: Path) -> tuple[list[int], list[int]]:
    """A binary PLY's face element (``list uchar int``): each face's count, and all the
    indices, read byte by byte from what follows the vertices."""
    cloud = read_cloud(path)
    assert "element face" in path.read_bytes().split(b"end_header")[0].decode()
    rest, counts, idx, at = cloud.trailer, [], [], 0
    while at < len(rest):
        n = rest[at]
        counts.append(n)
        idx += np.frombuffer(rest[at + 1:at + 1 + 4 * n], "<i4").tolist()
        at += 1 + 4 * n
    return counts, idx


def test_off_mesh_faces_become_a_ply_face_element(tmp_path):
    src = shared_file("meshes/punet_camel.off")
    mesh = read_cloud(src)
    out = tmp_path / "camel.ply"
    _no_warnings(lambda: write_cloud(out, mesh, mesh.points + 1.0))
    lines = src.read_text().splitlines()
    want = np.loadtxt(lines[2 + len(mesh.points):], dtype=np.int64)
    counts, idx = _ply_faces(out)
    assert counts == want[:, 0].tolist() and len(counts) == 5000
    assert idx == want[:, 1:].ravel().tolist()
    np.testing.assert_array_equal(read_cloud(out).points, mesh.points + 1.0)


def test_off_polygons_of_mixed_sizes_with_colours_and_comments_keep_their_vertices(
        tmp_path):
    src = tmp_path / "m.off"
    src.write_text("OFF\n5 3 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 2 0\n"
                   "4  0 1\t2 3   # a quad\n\n3 1 4 2 255 0 0\n# a comment line\n"
                   "5 0 1 4 2 3 0.5 0.5 0.5 1\n")
    cloud = read_cloud(src)
    _no_warnings(lambda: write_cloud(tmp_path / "m.ply", cloud, cloud.points))
    assert _ply_faces(tmp_path / "m.ply") == ([4, 3, 5], [0, 1, 2, 3, 1, 4, 2, 0, 1, 4, 2, 3])


@pytest.mark.parametrize("faces, match", [
    ("3 0 1 2\n3 0 1 9\n", "face 2: '3 0 1 9' names a vertex that is not one of the 3"),
    ("3 0 1 2\n4 0 1 2\n", "face 2: '4 0 1 2' does not list as many vertices"),
    ("3 0 1 2\n", "truncated: the header says 2 faces but the file has 1"),
    ("3 0 1 2\n3 0 x 2\n", "face 2: '3 0 x 2' is not numbers"),
    ("3 0 1 2\n3 0 1 \"2\"\n", "face 2: '3 0 1 \"2\"' is not numbers"),
    ("3 0 1 2\n3 0 1.5 2\n", "face 2: .* names a vertex that is not one"),
])
def test_bad_off_faces_going_to_ply_are_named_and_leave_no_file(faces, match, tmp_path):
    src = tmp_path / "m.off"
    src.write_text("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n" + faces)
    cloud = read_cloud(src)
    with pytest.raises(CorruptInput, match=match):
        write_cloud(tmp_path / "m.ply", cloud, cloud.points)
    assert not (tmp_path / "m.ply").exists()


def _las_with_records(path: Path) -> Path:
    h = laspy.LasHeader(version="1.4", point_format=6)
    h.vlrs.append(WktCoordinateSystemVlr('GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID['
                                         '"WGS 84",6378137,298.257223563]],PRIMEM['
                                         '"Greenwich",0],UNIT["degree",0.0174532925]]'))
    h.vlrs.append(laspy.VLR("acme", 7, record_data=b"hello"))
    las = laspy.LasData(h)
    las.x, las.y, las.z = np.arange(4.0), np.zeros(4), np.ones(4)
    las.evlrs = VLRList([laspy.VLR("acme_wave", 8, record_data=b"x" * 10)])
    las.write(path)
    return path


def _las_with_extra(path: Path, extra: dict[str, np.ndarray]) -> Path:
    las = laspy.LasData(laspy.LasHeader(version="1.4", point_format=6))
    for name, values in extra.items():
        las.add_extra_dim(laspy.ExtraBytesParams(name=name, type=values.dtype))
    n = len(next(iter(extra.values())))
    las.x, las.y, las.z = np.arange(n, dtype=float), np.zeros(n), np.ones(n)
    for name, values in extra.items():
        las[name] = values
    las.write(path)
    return path


@pytest.mark.parametrize("ext, renamed", [
    (".txt", {"Amplitude dB": "Amplitude_dB", "a,b": "a_b"}),
    (".csv", {"Amplitude dB": "Amplitude_dB", "a,b": "a_b"}),
    (".ply", {"Amplitude dB": "Amplitude_dB", "a,b": "a,b"}),
])
def test_a_name_the_target_header_cannot_hold_is_renamed_and_reads_back(ext, renamed,
                                                                       tmp_path):
    """LAS names may hold spaces and commas; a text header or a PLY property line,
    split into words, cannot: such a name gets '_' for it, with a warning, and the file
    written reads back with every value under the new name."""
    values = {"Amplitude dB": np.array([1.5, 2.5, 3.5], np.float32),
              "a,b": np.array([7, 8, 9], np.uint8)}
    cloud = read_cloud(_las_with_extra(tmp_path / "in.las", values))
    with pytest.warns(FormatWarning, match="renamed for the .* header, whose names are "
                                           "single words: 'Amplitude dB' -> 'Amplitude_dB'"):
        write_cloud(tmp_path / f"o{ext}", cloud, cloud.points)
    back = read_cloud(tmp_path / f"o{ext}")
    for old, new in renamed.items():
        np.testing.assert_array_equal(back.attributes[new], values[old])


def test_64_bit_integers_written_to_ply_warn_that_they_become_doubles(tmp_path):
    big = np.array([2**63 + 1, 5, 2**53 + 1], np.uint64)
    cloud = read_cloud(_las_with_extra(tmp_path / "in.las", {"e_u64": big}))
    with pytest.warns(FormatWarning, match="PLY has no 64-bit integers: e_u64 stored as "
                                           "double, which rounds their values beyond "
                                           "2\\*\\*53"):
        write_cloud(tmp_path / "o.ply", cloud, cloud.points)
    small = read_cloud(_las_with_extra(tmp_path / "s.las", {"e_u64": big % 1000}))
    _no_warnings(lambda: write_cloud(tmp_path / "s.ply", small, small.points))
    np.testing.assert_array_equal(read_cloud(tmp_path / "s.ply").attributes["e_u64"],
                                  big % 1000)      # as doubles, but every value exact


@pytest.mark.parametrize("ext", [".ply", ".xyz", ".off"])
def test_las_crs_vlrs_and_evlrs_dropped_by_a_conversion_are_named(ext, tmp_path):
    cloud = read_cloud(_las_with_records(tmp_path / "in.las"))
    with pytest.warns(FormatWarning, match=r"dropped: .*the CRS, 1 VLR \(acme\), "
                                           r"1 EVLR \(acme_wave\)"):
        write_cloud(tmp_path / f"o{ext}", cloud, cloud.points)


def test_las_to_las_keeps_its_records_without_a_warning(tmp_path):
    cloud = read_cloud(_las_with_records(tmp_path / "in.las"))
    _no_warnings(lambda: write_cloud(tmp_path / "o.laz", cloud, cloud.points))
    out = laspy.read(tmp_path / "o.laz")
    assert [v.user_id for v in out.header.evlrs] == ["acme_wave"]


@pytest.mark.parametrize("values, dtype, want, clipped", [
    ([300.0, -1.2, 7.5], "u1", [255, 0, 8], 2),
    ([1e19, -1e19, 5.0], "i8", [2**63 - 1024, -2**63, 5], 2),   # not wrapped to -2**63
    ([1e20, -3.0], "u8", [2**64 - 2048, 0], 2),                  # nor to 0
])
def test_integers_are_rounded_and_clipped_never_wrapped(values, dtype, want, clipped):
    from mrpca.core.io.base import to_integers

    got, n_clipped, _, nonfinite = to_integers(np.array(values), dtype)
    assert got.tolist() == want and n_clipped == clipped and nonfinite == {}


@pytest.mark.parametrize("dtype, lo, hi, want", [
    ("u2", None, None, [0, 65535, 0, 7]),
    ("i8", None, None, [0, 2**63 - 1024, -2**63, 7]),
    ("u1", 1, 31, [1, 31, 1, 7]),   # NaN: the bound nearest 0 where 0 is not in the range
])
def test_nan_and_infinities_are_counted_with_the_value_stored(dtype, lo, hi, want):
    from mrpca.core.io.base import to_integers

    got, clipped, rounded, nonfinite = to_integers(
        np.array([np.nan, np.inf, -np.inf, 7.0]), dtype, lo, hi)
    assert got.tolist() == want and (clipped, rounded) == (0, 0)
    assert nonfinite == {"NaN": (1, want[0]), "+inf": (1, want[1]), "-inf": (1, want[2])}
