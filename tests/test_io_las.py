"""LAS/LAZ I/O: only X/Y/Z change; every dimension, VLR, EVLR and CRS survives; offsets
move instead of overflowing; COPC becomes plain LAZ; bad files give a reason."""

from __future__ import annotations

import warnings
from pathlib import Path

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import CorruptInput, InvalidInput
from mrpca.core.io import FormatWarning, open_reader, open_writer, read_cloud, write_cloud
from test_io_ply import assert_unreadable

_XYZ = ("X", "Y", "Z")


def _vlr_bytes(vlrs) -> list[tuple[str, int, bytes]]:
    """VLRs as comparable tuples (the extra-bytes and laszip VLRs are rebuilt on write)."""
    out = []
    for v in vlrs or []:
        if type(v).__name__ in ("ExtraBytesVlr", "LasZipVlr"):
            continue
        data = v.record_data_bytes() if hasattr(v, "record_data_bytes") else v.record_data
        out.append((v.user_id, v.record_id, bytes(data)))
    return out


def assert_las_round_trip(src: Path, dst: Path, positions: np.ndarray) -> laspy.LasData:
    """``dst`` is ``src`` with new positions: same points in the same order, every other
    dimension bit-identical, VLRs/EVLRs/CRS kept, X/Y/Z = round((x - offset) / scale),
    header bounds those of the new coordinates."""
    a, b = laspy.read(src), laspy.read(dst)
    assert b.header.point_count == a.header.point_count == len(positions)
    assert b.header.version == a.header.version
    assert b.header.point_format.id == a.header.point_format.id
    for f in a.points.array.dtype.names:
        if f not in _XYZ:
            assert a.points.array[f].tobytes() == b.points.array[f].tobytes(), f
    assert set(a.point_format.extra_dimension_names) <= set(b.point_format.extra_dimension_names)
    assert _vlr_bytes(b.header.vlrs) == _vlr_bytes(a.header.vlrs)
    assert _vlr_bytes(b.header.evlrs) == _vlr_bytes(a.header.evlrs)
    np.testing.assert_array_equal(b.header.scales, a.header.scales)
    for axis, d in enumerate(_XYZ):
        s, o = b.header.scales[axis], b.header.offsets[axis]
        np.testing.assert_array_equal(b.points.array[d],
                                      np.round((positions[:, axis] - o) / s).astype(np.int32))
        raw = b.points.array[d]
        assert b.header.mins[axis] == raw.min() * s + o
        assert b.header.maxs[axis] == raw.max() * s + o
    return b


@pytest.mark.parametrize("rel", ["las/simple.las", "las/simple1_1.las", "las/extrabytes.las",
                                 "las/autzen_trim_7.las", "las/1_4_w_evlr.laz",
                                 "las/plane.laz", "las/vegetation_1_3.las"])
def test_las_write_keeps_everything_but_xyz(rel, tmp_path):
    src = shared_file(rel)
    cloud = read_cloud(src)
    moved = cloud.points + np.random.default_rng(0).normal(scale=0.05, size=cloud.points.shape)
    dst = tmp_path / ("out" + src.suffix)
    write_cloud(dst, cloud, moved)
    assert_las_round_trip(src, dst, moved)


def test_las_to_laz_and_back_keeps_dimensions(tmp_path):
    src = shared_file("las/autzen_trim.las")
    cloud = read_cloud(src)
    write_cloud(tmp_path / "a.laz", cloud, cloud.points)
    assert read_cloud(tmp_path / "a.laz").format == "laz"
    write_cloud(tmp_path / "b.las", read_cloud(tmp_path / "a.laz"), cloud.points)
    assert_las_round_trip(src, tmp_path / "b.las", cloud.points)
    assert (tmp_path / "b.las").read_bytes() == _rewritten(src, tmp_path)


def _rewritten(src: Path, tmp_path: Path) -> bytes:
    cloud = read_cloud(src)
    write_cloud(tmp_path / "direct.las", cloud, cloud.points)
    return (tmp_path / "direct.las").read_bytes()


def test_normals_and_outlier_score_are_float32_extra_dims(tmp_path):
    cloud = read_cloud(shared_file("las/simple.las"))
    rng = np.random.default_rng(1)
    normals = rng.normal(size=cloud.points.shape)
    score = rng.random(len(cloud))
    write_cloud(tmp_path / "n.laz", cloud, cloud.points, normals=normals, outlier_score=score)
    out = laspy.read(tmp_path / "n.laz")
    for i, name in enumerate(("normal_x", "normal_y", "normal_z")):
        assert out[name].dtype == np.float32
        np.testing.assert_array_equal(out[name], normals[:, i].astype(np.float32))
    np.testing.assert_array_equal(out["mrpca_outlier"], score.astype(np.float32))


def test_existing_normal_dims_are_overwritten_not_duplicated(tmp_path):
    cloud = read_cloud(shared_file("las/simple.las"))
    first = np.ones((len(cloud), 3))
    write_cloud(tmp_path / "a.las", cloud, cloud.points, normals=first, outlier_score=first[:, 0])
    again = read_cloud(tmp_path / "a.las")
    write_cloud(tmp_path / "b.las", again, cloud.points, normals=-first,
                outlier_score=0 * first[:, 0])
    out = laspy.read(tmp_path / "b.las")
    names = list(out.point_format.extra_dimension_names)
    assert names == ["normal_x", "normal_y", "normal_z", "mrpca_outlier"]
    assert (out["normal_z"] == -1).all() and (out["mrpca_outlier"] == 0).all()


def test_offset_moves_with_a_warning_instead_of_overflowing(tmp_path):
    # test1_4.las has a scale of ~1e-6: 32-bit integers reach only ~2100 units either side
    src = shared_file("las/test1_4.las")
    cloud = read_cloud(src)
    far = cloud.points + np.array([5000.0, 0.0, 0.0])
    with pytest.warns(FormatWarning, match="offsets moved"):
        write_cloud(tmp_path / "far.las", cloud, far)
    out = laspy.read(tmp_path / "far.las")
    a = laspy.read(src)
    assert out.header.offsets[0] != a.header.offsets[0]
    assert out.header.offsets[1:].tolist() == a.header.offsets[1:].tolist()
    # the new offset is on the old quantisation grid (to float precision: the shift is
    # ~6e9 steps), and positions are within half a step
    steps = (out.header.offsets[0] - a.header.offsets[0]) / a.header.scales[0]
    assert abs(steps - round(steps)) < 1e-3
    np.testing.assert_allclose(out.x, far[:, 0], atol=a.header.scales[0] / 2 + 1e-9, rtol=0)
    for f in a.points.array.dtype.names:
        if f not in _XYZ:
            assert a.points.array[f].tobytes() == out.points.array[f].tobytes()


def test_streaming_writer_without_bounds_rejects_overflow_with_reason(tmp_path):
    src = shared_file("las/test1_4.las")
    cloud = read_cloud(src)
    with pytest.raises(InvalidInput, match="does not fit LAS 32-bit"), \
            open_writer(tmp_path / "far.las", src) as w:
        w.write(cloud.points + 5000.0)
    assert list(tmp_path.iterdir()) == []


def test_copc_input_becomes_plain_laz_without_copc_records(tmp_path):
    src = shared_file("las/lion_takanawa.copc.laz")
    cloud = read_cloud(src)
    with pytest.warns(FormatWarning, match="COPC"):
        write_cloud(tmp_path / "lion.laz", cloud, cloud.points)
    out = laspy.read(tmp_path / "lion.laz")
    assert not any(v.user_id == "copc" for v in out.header.vlrs)
    assert not any(v.user_id == "copc" for v in out.header.evlrs or [])
    assert "OriginId" in out.point_format.extra_dimension_names
    a = laspy.read(src)
    np.testing.assert_array_equal(out.points.array, a.points.array)


def test_las_converts_to_ply_and_xyz_with_its_dimensions(tmp_path):
    cloud = read_cloud(shared_file("las/extrabytes.las"))
    for name in ("c.ply", "c.csv"):
        write_cloud(tmp_path / name, cloud, cloud.points)
        back = read_cloud(tmp_path / name)
        np.testing.assert_allclose(back.points, cloud.points, rtol=0, atol=1e-9)
        for k in ("intensity", "gps_time", "red", "classification", "Colors_2", "Time"):
            np.testing.assert_array_equal(back.attributes[k].astype(np.float64),
                                          cloud.attributes[k].astype(np.float64))


def test_ply_converts_to_las_with_rgb_and_extra_bytes(tmp_path):
    cloud = read_cloud(shared_file("pointclouds/sfm2view_statue.ply"))
    write_cloud(tmp_path / "s.laz", cloud, cloud.points)
    out = laspy.read(tmp_path / "s.laz")
    assert out.header.point_format.id == 2
    # 8-bit colours become 16-bit (x257) as LAS viewers expect
    np.testing.assert_array_equal(out.red, cloud.attributes["red"].astype(np.uint16) * 257)
    np.testing.assert_allclose(out.x, cloud.points[:, 0], atol=out.header.scales[0])


@pytest.mark.parametrize("rel", ["las/autzen_trim.las", "las/autzen_trim.laz"])
def test_truncated_las_is_rejected_with_reason(rel, tmp_path):
    data = shared_file(rel).read_bytes()
    cut = tmp_path / ("cut" + Path(rel).suffix)
    cut.write_bytes(data[:len(data) // 2])
    with pytest.raises(CorruptInput, match="truncated: the header says 110000 points"):
        read_cloud(cut)


def test_truncated_uncompressed_las_says_how_many_points_remain(tmp_path):
    src = shared_file("las/simple.las")
    h = laspy.open(src).header
    data = src.read_bytes()
    cut = tmp_path / "cut.las"
    cut.write_bytes(data[:h.offset_to_point_data + 500 * h.point_format.size + 7])
    with pytest.raises(CorruptInput, match="says 1065 points but the file ends after 500"):
        read_cloud(cut)


@pytest.mark.parametrize("content", [b"", b"LASF" + b"\0" * 50, b"not a las file at all" * 30])
def test_empty_or_garbage_las_is_corrupt_input(content, tmp_path):
    assert_unreadable(tmp_path / "bad.laz", content, "bad.laz")


def _las_bytes(version: str, tmp_path) -> bytearray:
    las = laspy.LasData(laspy.LasHeader(point_format=3 if version == "1.2" else 6,
                                        version=version))
    las.x, las.y, las.z = (np.linspace(0, 1, 100),) * 3
    las.write(tmp_path / "ok.las")
    return bytearray((tmp_path / "ok.las").read_bytes())


@pytest.mark.parametrize("version, at, match", [
    ("1.2", 100, "counts 4000000000 VLRs, more than the 0 bytes before the point data"),
    ("1.2", 96, "point data at byte 4000000000, past the end of the file"),
    ("1.4", 243, "counts 4000000000 EVLRs"),
])
def test_a_header_counting_more_records_than_the_file_holds_is_refused_at_once(
        version, at, match, tmp_path):
    """A damaged count of VLRs or EVLRs, or a point-data offset past the end, is refused
    from the header's bytes, before laspy would read billions of records one by one (a
    server's upload held for minutes, its memory growing by gigabytes)."""
    data = _las_bytes(version, tmp_path)
    data[at:at + 4] = (4_000_000_000).to_bytes(4, "little")
    bad = tmp_path / "bad.las"
    bad.write_bytes(bytes(data))
    with pytest.raises(CorruptInput, match=f"bad.las: not a valid LAS/LAZ file: .*{match}"):
        read_cloud(bad)


def test_corrupt_compressed_points_are_reported_not_raised_raw(tmp_path):
    src = shared_file("las/simple.laz")
    data = bytearray(src.read_bytes())
    h = laspy.open(src).header
    start = h.offset_to_point_data + 8
    data[start + 100:start + 4000] = bytes(3900)  # zero a stretch of compressed points
    bad = tmp_path / "bad.laz"
    bad.write_bytes(bytes(data))
    # lazrs decodes this stretch without an error, to coordinates 2e7 off: the reader
    # tells them by the header's bounds
    with pytest.raises(CorruptInput, match=r"bad.laz: corrupt compressed point data after "
                                           r"point 0: . = .* far outside the header's"):
        read_cloud(bad)


def test_laz_points_a_little_outside_stale_header_bounds_are_read(tmp_path):
    """A header whose bounds a tool left stale (here: shrunk by a tenth of the extent) is
    not corruption: the points read as they are."""
    import struct

    src = shared_file("las/simple.laz")
    ref = read_cloud(src)
    data = bytearray(src.read_bytes())
    h = laspy.open(src).header
    ext = np.asarray(h.maxs) - np.asarray(h.mins)
    # LAS header: max x, min x, max y, min y, max z, min z as doubles from byte 179
    data[179:227] = struct.pack("<6d", *[v for d in range(3) for v in
                                         (h.maxs[d] - 0.1 * ext[d], h.mins[d] + 0.1 * ext[d])])
    stale = tmp_path / "stale.laz"
    stale.write_bytes(bytes(data))
    np.testing.assert_array_equal(read_cloud(stale).points, ref.points)


@pytest.mark.parametrize("ext", [".las", ".laz"])
def test_points_far_outside_stale_header_bounds_read_alike_in_las_and_laz(ext, tmp_path):
    """A header left with the bounds of a tenth of the data (x 500000 .. 500010 over
    points to 500100: nine times the header's extent outside it) is stale, not corrupt:
    LAS and LAZ read the same points (decoder garbage lies ~1e9 quanta off: the test of
    corrupt compressed points above)."""
    import struct

    las = laspy.LasData(laspy.LasHeader(version="1.2", point_format=0))
    las.header.scales, las.header.offsets = [0.001] * 3, [500000.0, 0.0, 0.0]
    x = np.linspace(500000.0, 500100.0, 50)
    las.x, las.y, las.z = x, np.zeros(50), np.linspace(0, 1, 50)
    las.write(tmp_path / f"ok{ext}")
    data = bytearray((tmp_path / f"ok{ext}").read_bytes())
    # LAS header: max x, min x, max y, min y, max z, min z as doubles from byte 179
    data[179:227] = struct.pack("<6d", 500010.0, 500000.0, 0.0, 0.0, 0.1, 0.0)
    stale = tmp_path / f"stale{ext}"
    stale.write_bytes(bytes(data))
    assert laspy.open(stale).header.maxs[0] == 500010.0
    cloud = read_cloud(stale)
    np.testing.assert_allclose(cloud.points[:, 0], x, rtol=0, atol=5e-4)
    write_cloud(tmp_path / f"out{ext}", cloud, cloud.points)  # the bounds: the points'
    assert laspy.open(tmp_path / f"out{ext}").header.maxs[0] == cloud.points[:, 0].max()


def test_reader_streams_las_in_file_order(tmp_path):
    src = shared_file("las/autzen_trim.laz")
    whole = read_cloud(src).points
    with open_reader(src) as r:
        assert (r.count, r.format) == (110000, "laz")
        chunks = list(r.iter_chunks(30000))
    assert [s for s, _ in chunks] == [0, 30000, 60000, 90000]
    np.testing.assert_array_equal(np.concatenate([c for _, c in chunks]), whole)


def test_no_warning_for_an_ordinary_round_trip(tmp_path):
    cloud = read_cloud(shared_file("las/simple.laz"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        write_cloud(tmp_path / "o.laz", cloud, cloud.points + 0.5)


@pytest.mark.parametrize("rel", ["las/simple.las", "las/simple.laz", "las/autzen_trim.laz"])
def test_the_creation_date_is_the_sources_set_or_not(rel, tmp_path):
    """An unset creation date (day and year 0) stays unset, not today's (laspy's own
    writer puts today's in its place); a date that is set is kept."""
    src = shared_file(rel)
    cloud = read_cloud(src)
    dst = tmp_path / ("out" + Path(rel).suffix)
    write_cloud(dst, cloud, cloud.points + 0.01)
    assert dst.read_bytes()[90:94] == src.read_bytes()[90:94]
    assert laspy.read(dst).header.creation_date == laspy.read(src).header.creation_date
