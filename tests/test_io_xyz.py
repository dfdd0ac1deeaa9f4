"""Text clouds (XYZ/TXT/CSV) and OFF: extra columns kept as written, headers recognised,
normals and scores added or overwritten by name, bad lines reported by number."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import CorruptInput, InvalidParameters, UnsupportedFormat
from mrpca.core.io import FormatWarning, open_reader, read_cloud, write_cloud
from test_io_ply import assert_unreadable


def _lines(path) -> list[str]:
    return path.read_text().splitlines()


def test_xyz_round_trip_writes_every_other_column_back_as_its_input_text(tmp_path):
    # IDs past 2**53 and with leading zeros, numbers as written: nothing is re-formatted
    src = tmp_path / "in.xyz"
    src.write_text("# scanned 2024\n1.5 2 3 255 00042 9007199254740993 0.100\n"
                   "4 5 6.25 0 00043 9007199254740995 0.2\n7 8 9 0 00044 -1 1e-3\n")
    cloud = read_cloud(src)
    np.testing.assert_array_equal(cloud.points, [[1.5, 2, 3], [4, 5, 6.25], [7, 8, 9]])
    np.testing.assert_array_equal(cloud.attributes["col3"], [255, 0, 0])
    write_cloud(tmp_path / "out.xyz", cloud, cloud.points + [[0.1, 0, 0]])
    assert _lines(tmp_path / "out.xyz") == [
        "# scanned 2024", "1.6 2.0 3.0 255 00042 9007199254740993 0.100",
        "4.1 5.0 6.25 0 00043 9007199254740995 0.2", "7.1 8.0 9.0 0 00044 -1 1e-3"]


def test_csv_with_a_header_keeps_big_integer_ids_exactly(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("x,y,z,id\n0,0,0,9007199254740993\n1,0,0,9007199254740995\n")
    cloud = read_cloud(src)
    write_cloud(tmp_path / "out.csv", cloud, cloud.points,
                normals=np.tile([0.0, 0.0, 1.0], (2, 1)))
    assert _lines(tmp_path / "out.csv") == [
        "x,y,z,id,nx,ny,nz", "0.0,0.0,0.0,9007199254740993,0.0,0.0,1.0",
        "1.0,0.0,0.0,9007199254740995,0.0,0.0,1.0"]


def test_text_with_a_non_numeric_column_keeps_every_token_exactly(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("1 2 3 ground 0.100\n4 5 6 roof 1e-3\n7 8 9 tree 7\n")
    cloud = read_cloud(src)
    assert list(cloud.attributes) == ["col4"]  # the numeric one; labels stay text
    write_cloud(tmp_path / "o.txt", cloud, cloud.points)
    assert _lines(tmp_path / "o.txt") == ["1.0 2.0 3.0 ground 0.100", "4.0 5.0 6.0 roof 1e-3",
                                          "7.0 8.0 9.0 tree 7"]


def test_csv_header_finds_xyz_by_name_and_keeps_the_column_order(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text("id,X,Y,Z,intensity\n7,1,2,3,10\n8,4,5,6,20\n9,7,8,9,30\n")
    cloud = read_cloud(src)
    np.testing.assert_array_equal(cloud.points[:, 0], [1, 4, 7])
    np.testing.assert_array_equal(cloud.attributes["intensity"], [10, 20, 30])
    write_cloud(tmp_path / "out.csv", cloud, cloud.points * 2,
                normals=np.tile([0.0, 0.0, 1.0], (3, 1)), outlier_score=np.zeros(3))
    assert _lines(tmp_path / "out.csv") == [
        "id,X,Y,Z,intensity,nx,ny,nz,mrpca_outlier",
        "7,2.0,4.0,6.0,10,0.0,0.0,1.0,0.0", "8,8.0,10.0,12.0,20,0.0,0.0,1.0,0.0",
        "9,14.0,16.0,18.0,30,0.0,0.0,1.0,0.0"]


def test_quoted_csv_header_names_are_found_and_written_back_as_they_were(tmp_path):
    src = tmp_path / "in.csv"
    src.write_text('"id","x","y","z"\n0,0.25,0.5,0.125\n1,1.5,2.5,3.5\n')
    cloud = read_cloud(src)
    np.testing.assert_array_equal(cloud.points, [[0.25, 0.5, 0.125], [1.5, 2.5, 3.5]])
    write_cloud(tmp_path / "out.csv", cloud, cloud.points + 1)
    assert _lines(tmp_path / "out.csv") == ['"id","x","y","z"', "0,1.25,1.5,1.125",
                                            "1,2.5,3.5,4.5"]


@pytest.mark.parametrize("header, missing", [("id,a,b,c", "x, y, z columns"),
                                             ("x,y,depth,id", "z column")])
def test_a_header_without_x_y_z_names_is_refused_naming_its_columns(header, missing,
                                                                    tmp_path):
    assert_unreadable(tmp_path / "in.csv", f"{header}\n0,1,2,3\n1,2,3,4\n".encode(),
                      f"header without {missing} \\(found: {header.replace(',', ', ')}\\)")


def test_tab_separated_text_stays_tab_separated(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("x\ty\tz\tv\n1\t2\t3\t7\n4\t5\t6\t8\n")
    write_cloud(tmp_path / "o.txt", read_cloud(src), np.ones((2, 3)))
    assert _lines(tmp_path / "o.txt") == ["x\ty\tz\tv", "1.0\t1.0\t1.0\t7",
                                          "1.0\t1.0\t1.0\t8"]


def test_a_csv_written_from_a_whitespace_file_is_comma_separated(tmp_path):
    src = tmp_path / "in.xyz"
    src.write_text("# scan\n1 2 3 7\n4 5 6 8\n")
    cloud = read_cloud(src)
    write_cloud(tmp_path / "out.csv", cloud, cloud.points)
    assert _lines(tmp_path / "out.csv") == ["# scan", "1.0,2.0,3.0,7", "4.0,5.0,6.0,8"]
    np.testing.assert_array_equal(read_cloud(tmp_path / "out.csv").points, cloud.points)
    write_cloud(tmp_path / "back.xyz", read_cloud(tmp_path / "out.csv"), cloud.points)
    assert _lines(tmp_path / "back.xyz")[1] == "1.0,2.0,3.0,7"  # a text file keeps its own


def test_existing_normal_columns_are_overwritten_not_duplicated(tmp_path):
    src = tmp_path / "in.txt"
    src.write_text("x y z nx ny nz\n0 0 0 1 0 0\n1 0 0 1 0 0\n0 1 0 1 0 0\n")
    cloud = read_cloud(src)
    write_cloud(tmp_path / "o.txt", cloud, cloud.points, normals=np.tile([0, 0, 1.0], (3, 1)))
    lines = _lines(tmp_path / "o.txt")
    assert lines[0] == "x y z nx ny nz"
    assert lines[1] == "0.0 0.0 0.0 0.0 0.0 1.0"


def test_headerless_xyz_appends_normal_columns(tmp_path):
    src = tmp_path / "in.xyz"
    src.write_text("0 0 0\n1 0 0\n0 1 0\n")
    write_cloud(tmp_path / "o.xyz", read_cloud(src), np.eye(3),
                normals=np.tile([0, 0, -1.0], (3, 1)))
    assert _lines(tmp_path / "o.xyz")[0] == "1.0 0.0 0.0 0.0 0.0 -1.0"


def test_positions_are_written_to_full_double_precision(tmp_path):
    src = tmp_path / "in.xyz"
    src.write_text("0 0 0\n1 1 1\n2 2 2\n")
    pts = np.random.default_rng(0).normal(size=(3, 3)) * 1e6
    write_cloud(tmp_path / "o.xyz", read_cloud(src), pts)
    np.testing.assert_array_equal(read_cloud(tmp_path / "o.xyz").points, pts)


def test_quoted_numbers_of_a_spreadsheet_csv_are_read_as_numbers(tmp_path):
    src = tmp_path / "sheet.csv"
    src.write_text('"x","y","z","i","tag"\n"1.5","2","-3e2","7","a b"\n"4",\'5\',"6","8","c"\n')
    cloud = read_cloud(src)
    np.testing.assert_array_equal(cloud.points, [[1.5, 2, -300], [4, 5, 6]])
    np.testing.assert_array_equal(cloud.attributes["i"], [7, 8])
    # written back as text, the other columns keep their tokens, quotes and all
    write_cloud(tmp_path / "o.csv", cloud, cloud.points + 1)
    lines = (tmp_path / "o.csv").read_text().splitlines()
    assert lines[0] == '"x","y","z","i","tag"'
    assert lines[1].split(",")[3:] == ['"7"', '"a b"']
    np.testing.assert_array_equal(read_cloud(tmp_path / "o.csv").points,
                                  cloud.points + 1)
    # without a header the quoted first row is data, not names
    bare = tmp_path / "bare.csv"
    bare.write_text('"1","2","3"\n"4","5","6"\n')
    np.testing.assert_array_equal(read_cloud(bare).points, [[1, 2, 3], [4, 5, 6]])


@pytest.mark.parametrize("ext", [".las", ".ply"])
def test_a_column_name_repeated_in_the_header_keeps_both_columns(ext, tmp_path):
    """'a' twice: both columns are attributes, the second as 'a_2' (a dict by name kept
    the last alone), written as such to another format with a warning naming the
    columns; written back as text, the header is the input's, without a warning."""
    src = tmp_path / "in.csv"
    src.write_text("x,y,z,a,a,a_2,a\n0,0,0,1,2,3,4\n1,0,0,5,6,7,8\n0,1,0,9,10,11,12\n")
    cloud = read_cloud(src)
    assert {k: v.tolist() for k, v in cloud.attributes.items()} == {
        "a": [1, 5, 9], "a_3": [2, 6, 10], "a_2": [3, 7, 11], "a_4": [4, 8, 12]}
    with pytest.warns(FormatWarning, match=r"^in.csv: the header names 'a' in columns 4, 5 "
                                           r"and 7: column 5 is written as 'a_3', column 7 "
                                           r"is written as 'a_4' \(rename them to choose "
                                           r"the names\)$"):
        write_cloud(tmp_path / f"o{ext}", cloud, cloud.points)
    back = read_cloud(tmp_path / f"o{ext}").attributes
    for k, v in cloud.attributes.items():
        np.testing.assert_array_equal(back[k], v)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_cloud(tmp_path / "o.csv", cloud, cloud.points)
    assert _lines(tmp_path / "o.csv")[0] == "x,y,z,a,a,a_2,a"


@pytest.mark.parametrize("head", ["", "# a\nx y z\n"])
def test_comment_lines_among_the_rows_are_not_kept_and_a_warning_says_so(head, tmp_path):
    """Comment lines above the first row are written back; those among the rows (after
    a header line too) are not, and one warning counts them (a comment after a row's
    values is not a comment line: it is not counted)."""
    src = tmp_path / "in.xyz"
    src.write_text(f"# top\n{head}0 0 0\n# mid\n1 0 0 # inline\n  # indented\n0 1 0\n")
    cloud = read_cloud(src)
    above = "header line" if head else "first row"
    with pytest.warns(FormatWarning, match=rf"^out.xyz: 2 comment lines of in.xyz below its "
                                           rf"{above} not kept \(only those above it are: "
                                           rf"move them there to keep them\)$"):
        write_cloud(tmp_path / "out.xyz", cloud, cloud.points)
    assert _lines(tmp_path / "out.xyz") == [
        "# top", *head.splitlines(), "0.0 0.0 0.0", "1.0 0.0 0.0", "0.0 1.0 0.0"]


def test_text_reader_streams_in_order_past_comments(tmp_path):
    src = tmp_path / "in.xyz"
    rows = [f"{i} {i % 7} {i % 3}" for i in range(1000)]
    rows.insert(500, "# a comment in the middle")
    rows.insert(10, "")
    src.write_text("\n".join(rows) + "\n")
    with open_reader(src) as r:
        assert r.count == 1000
        chunks = list(r.iter_chunks(128))
    xyz = np.concatenate([c for _, c in chunks])
    np.testing.assert_array_equal(xyz[:, 0], np.arange(1000))
    assert [s for s, _ in chunks][:3] == [0, 128, 256]


@pytest.mark.parametrize("head, sep, extra", [
    ("", " ", ""),          # no header, the comment on the first row
    ("", ",", ",4"),        # a comma and a semicolon in the comment: not separators
    ("x y z\n", " ", ""),  # after a header
])
def test_a_comment_after_a_rows_values_is_dropped_on_every_row(head, sep, extra, tmp_path):
    """'#' after the values opens a comment on the first data row as on any other: not
    columns (nor a separator) to count, and not in the output."""
    rows = [sep.join(map(str, (i, i % 7, i % 3))) + extra for i in range(1, 51)]
    rows[0] += " # a note, or two; three"
    rows[30] += " # later"
    src = tmp_path / "in.csv"
    src.write_text(head + "\n".join(rows) + "\n")
    cloud = read_cloud(src)
    assert len(cloud) == 50 and cloud.points[0].tolist() == [1, 1, 1]
    write_cloud(tmp_path / "out.csv", cloud, cloud.points)
    assert "#" not in (tmp_path / "out.csv").read_text()


@pytest.mark.parametrize("text, match", [
    ("", "the file is empty"),
    ("1 2\n3 4\n", "has 2 column"),
    ("1 2 3\n4 5 6\n7 8\n9 9 9\n", "line 3: cannot read '7 8'"),
    ("1 2 3\n4 5 six\n", "line 2: cannot read '4 5 six'"),
    ("x y z c\n1 2 3 a\n4 5 six b\n", "point 2: coordinates '4 5 six' are not numbers"),
    ("x,y,z,i\n1,2,3,4\n5,6,7,\n", "line 3: cannot read '5,6,7,': a field is empty"),
    ("1 2 3\n4 5 6\n7 8", "truncated: the file ends in the middle of line 3"),
])
def test_malformed_text_is_corrupt_input_naming_the_line(text, match, tmp_path):
    assert_unreadable(tmp_path / "bad.xyz", text.encode(), match)


@pytest.mark.parametrize("text, what", [("# only a comment\n\n", "has no rows"),
                                        ("x y z\n", "has a header line and no rows")])
def test_a_text_file_of_no_rows_is_an_empty_cloud_as_a_ply_of_none_is(text, what, tmp_path):
    # it was CorruptInput (exit 5) where a PLY or LAS of 0 points is InvalidInput (exit 3)
    from mrpca.core.errors import InvalidInput

    assert_unreadable(tmp_path / "none.xyz", text.encode(),
                      f"none.xyz: the cloud is empty \\(the file {what}\\)", InvalidInput)


def test_binary_garbage_with_a_text_extension_is_corrupt_input(tmp_path):
    assert_unreadable(tmp_path / "bad.txt", bytes(range(256)) * 10, "bad.txt")


def test_unknown_extension_names_it_and_the_supported_ones(tmp_path):
    assert_unreadable(tmp_path / "cloud.e57", b"1 2 3\n",
                      r"'\.e57'.*\.las, \.laz, \.off, \.ply", UnsupportedFormat)


# -- OFF --------------------------------------------------------------------------------

def test_noff_cloud_keeps_its_normals_and_mesh_off_keeps_faces(tmp_path):
    cloud = read_cloud(shared_file("pointclouds/sfpcd_fandisk_noisy_normals.off"))
    assert cloud.points.shape == (25894, 3) and set(cloud.attributes) == {"nx", "ny", "nz"}
    write_cloud(tmp_path / "f.off", cloud, cloud.points)
    back = read_cloud(tmp_path / "f.off")
    np.testing.assert_array_equal(back.points, cloud.points)
    np.testing.assert_array_equal(back.attributes["nz"], cloud.attributes["nz"])
    mesh = read_cloud(shared_file("meshes/punet_camel.off"))
    write_cloud(tmp_path / "camel.off", mesh, mesh.points + 1.0,
                normals=np.tile([1.0, 0, 0], (len(mesh), 1)))
    out = read_cloud(tmp_path / "camel.off")
    assert out.header.keyword(False) == "NOFF" and out.header.nf == 5000
    assert out.trailer == mesh.trailer


@pytest.mark.parametrize("text, match, error", [
    ("0.5 1 2\n1 2 3\n", "not an OFF file \\(it starts with '0.5'\\)", CorruptInput),
    ("x y z\n1 2 3\n", "not an OFF file", CorruptInput),
    ("4OFF\n3 0 0\n0 0 0 0\n1 0 0 0\n0 1 0 0\n", "4OFF .* not supported",
     UnsupportedFormat),
    ("nOFF\n3\n3 0 0\n0 0 0\n1 0 0\n0 1 0\n", "nOFF .* not supported", UnsupportedFormat),
    ("OFF\n-4 0 0\n", "negative element counts -4 0 0", CorruptInput),
    ("OFF\n4 x 0\n", "malformed OFF counts line '4 x 0'", CorruptInput),
    ("OFF\n", "the OFF header is incomplete", CorruptInput),
    ("OFF\n1 0 0\n", "the header says 1 vertex but the file has none", CorruptInput),
])
def test_bad_off_headers_name_the_problem(text, match, error, tmp_path):
    assert_unreadable(tmp_path / "bad.off", text.encode(), match, error)


def test_off_cannot_store_an_outlier_score(tmp_path):
    cloud = read_cloud(shared_file("pointclouds/sfpcd_cube_clean_normals.off"))
    with pytest.raises(InvalidParameters, match="outlier score"):
        write_cloud(tmp_path / "c.off", cloud, cloud.points,
                    outlier_score=np.zeros(len(cloud)))
    assert list(tmp_path.iterdir()) == []


def test_truncated_off_says_how_many_vertices_were_read(tmp_path):
    text = shared_file("meshes/fertility.off").read_text().splitlines()
    p = tmp_path / "cut.off"
    p.write_text("\n".join(text[:1002]) + "\n")
    with pytest.raises(CorruptInput, match="expected 4494 points but the file ends after 1000"):
        read_cloud(p)


def test_a_long_table_keeps_its_tokens_across_blocks_and_streams_positions_only(tmp_path):
    """More rows than one block of the token parse, ids with leading zeros and 64-bit
    ones: every token comes back as written; reading positions in chunks (what the
    worker's ingest does) gives the same coordinates."""
    n = 70_000
    ids = [f"{i:07d}" if i < 65_536 else f"{2**53 + i}" for i in range(n)]
    xyz = np.random.default_rng(0).random((n, 3))
    src = tmp_path / "long.csv"
    src.write_text("x,y,z,id,w\n" + "".join(
        f"{a!r},{b!r},{c!r},{t},0.{i % 7}00\n" for (a, b, c), t, i in
        zip(xyz.tolist(), ids, range(n), strict=True)), encoding="utf-8")
    cloud = read_cloud(src)
    out = tmp_path / "out.csv"
    write_cloud(out, cloud, cloud.points)
    assert out.read_text(encoding="utf-8") == src.read_text(encoding="utf-8")
    with open_reader(src) as r:
        chunks = [p for _, p in r.iter_chunks(30_000)]
    assert np.array_equal(np.concatenate(chunks), cloud.points)


@pytest.mark.parametrize("head, order", [
    ("Easting,Northing,Elevation,id", (0, 1, 2)),
    ("id,lat,lon,height", (2, 1, 3)),
    ("E;N;H;class", (0, 1, 2)),
])
def test_survey_and_gis_coordinate_names_are_read(tmp_path, head, order):
    sep = ";" if ";" in head else ","
    rows = np.arange(30.0).reshape(10, 3) + [[0.5, 1.25, 2.0]]
    lines = [sep.join([*(f"{v:g}" for v in r), "7"]) if order == (0, 1, 2) else
             sep.join(["7", f"{r[1]:g}", f"{r[0]:g}", f"{r[2]:g}"]) for r in rows]
    src = tmp_path / "survey.csv"
    src.write_text(head + "\n" + "\n".join(lines) + "\n")
    np.testing.assert_array_equal(read_cloud(src).points, rows)


@pytest.mark.parametrize("header", ["", "x,y,z\n"], ids=["no-header", "header"])
def test_a_byte_order_mark_before_a_comment_is_no_row(tmp_path, header):
    """A spreadsheet's UTF-8 file opens with a byte-order mark: on a '#' line it was
    counted as a row, and the file refused as truncated (found by a user test)."""
    sep = "," if header else " "
    rows = "".join(f"{i}{sep}{i % 7}{sep}{i % 3}\n" for i in range(20))
    (tmp_path / "bom.csv").write_text("# exported\n" + header + rows, encoding="utf-8-sig")
    cloud = read_cloud(tmp_path / "bom.csv")
    assert len(cloud.points) == 20
    np.testing.assert_array_equal(cloud.points[:, 0], np.arange(20))


def test_numbers_with_a_decimal_comma_are_named_so(tmp_path):
    """A European spreadsheet's '500000,856;5000004,635;100,227' was refused as 'a header
    without x, y, z columns' (found by a user test): the message says what it is, with
    a header line too."""
    rows = "".join(f"5000{i},856;500000{i},635;10{i},227\n" for i in range(5))
    (tmp_path / "eu.csv").write_text(rows)
    with pytest.raises(CorruptInput, match=r"eu.csv: line 1 holds numbers with a decimal "
                                           r"comma \(50000,856; 5000000,635; 100,227\).*'\.'"):
        read_cloud(tmp_path / "eu.csv")
    (tmp_path / "eu.csv").write_text("Easting;Northing;Elevation\n" + rows)
    with pytest.raises(CorruptInput, match=r"eu.csv: point 1: coordinates .* are not "
                                           r"numbers: they have a decimal comma"):
        read_cloud(tmp_path / "eu.csv")


@pytest.mark.parametrize("end", ["\r", "\r\n"], ids=["CR", "CRLF"])
@pytest.mark.parametrize("header", [True, False], ids=["header", "headerless"])
def test_every_line_end_gives_every_row(end, header, tmp_path):
    """Found by review: a file of classic-Mac line ends (CR only) was counted as one line:
    without a header one point came back, with one 'the cloud is empty'. Rows cross the
    counter's 4 MiB blocks too."""
    rows = [f"{i * 0.001:.3f} {i % 97 * 0.01:.2f} {i % 5} {i}" for i in range(300_000)]
    path = tmp_path / "scan.xyz"
    path.write_bytes(end.join((["x y z label"] if header else []) + rows + [""]).encode())
    assert path.stat().st_size > 4 << 20
    cloud = read_cloud(path)
    assert len(cloud.points) == 300_000
    for i in (0, 1, 150_000, 299_999):
        np.testing.assert_array_equal(cloud.points[i], [float(t) for t in rows[i].split()[:3]])


def test_rows_past_the_count_are_corrupt_input_not_left_out(tmp_path, monkeypatch):
    from mrpca.core.io import xyz

    path = tmp_path / "scan.xyz"
    path.write_text("0 0 0\n1 0 0\n0 1 0\n1 1 1\n")
    monkeypatch.setattr(xyz, "count_rows", lambda p: (3, 0))   # a counter that misses one
    with pytest.raises(CorruptInput, match="scan.xyz: more rows than the 3 counted"):
        read_cloud(path)


def test_a_line_longer_than_the_counters_block_is_counted_once(tmp_path):
    # found by review: a line without an end was read on and searched again whole, in
    # 64 KiB steps (80 MiB in 44 s); now in linear time, and counted right
    from mrpca.core.io.xyz import count_rows

    path = tmp_path / "long.txt"
    path.write_bytes(b"# a comment\n1 2 3\n" + b"1 " * (5 << 20) + b"\n4 5 6\r7 8 9")
    assert count_rows(path) == (4, 1)
    path.write_bytes(b"1 " * (5 << 20))
    assert count_rows(path) == (1, 0)
