"""The streaming API: chunks in file order, the same bytes as the in-memory path, memory
bounded by the chunk size, and all-or-nothing output files."""

from __future__ import annotations

import errno
import os
import stat
import tempfile
import tracemalloc

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.errors import InvalidInput, InvalidParameters, MRPCAError
from mrpca.core.io import check_output, open_reader, open_writer, read_cloud, write_cloud
from test_io_ply import _vertices, make_ply


def _stream(src, dst, positions, normals, chunk: int, score=None) -> None:
    with open_reader(src) as r, open_writer(dst, src, normals=True, outlier_score=score
                                            is not None and dst.suffix != ".off",
                                            bounds=(positions.min(0), positions.max(0))) as w:
        for start, xyz in r.iter_chunks(chunk):
            s = slice(start, start + len(xyz))
            w.write(positions[s], normals=normals[s],
                    outlier_score=score[s] if w.opts.outlier_score else None)


def _sources(tmp_path):
    yield shared_file("las/1_4_w_evlr.laz")
    yield shared_file("las/extrabytes.las")
    yield shared_file("pointclouds/sfm2view_church3.ply")
    yield shared_file("meshes/punet_chair.off")
    yield make_ply(tmp_path / "b.ply", "binary_big_endian", _vertices(500))
    csv = tmp_path / "c.csv"
    csv.write_text("x,y,z,v\n" + "".join(f"{i},{i % 13},{i % 7},{i * 3}\n" for i in range(700)))
    yield csv


@pytest.mark.filterwarnings("ignore:.*dropped")  # OFF faces do not convert
@pytest.mark.parametrize("out_ext", ["same", ".laz", ".ply", ".xyz"])
def test_streamed_output_is_byte_identical_to_the_in_memory_path(out_ext, tmp_path):
    for src in _sources(tmp_path):
        cloud = read_cloud(src)
        rng = np.random.default_rng(3)
        pos = cloud.points + rng.normal(scale=1e-3, size=cloud.points.shape)
        normals = rng.normal(size=pos.shape)
        ext = src.suffix if out_ext == "same" else out_ext
        score = None if ext == ".off" else rng.random(len(pos))
        write_cloud(tmp_path / f"mem{ext}", cloud, pos, normals=normals, outlier_score=score)
        _stream(src, tmp_path / f"str{ext}", pos, normals, chunk=97, score=score)
        assert (tmp_path / f"mem{ext}").read_bytes() == (tmp_path / f"str{ext}").read_bytes(), \
            f"{src.name} -> {ext}"


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("ext", [".ply", ".las"])
def test_streaming_memory_is_bounded_by_the_chunk_size(ext, tmp_path):
    n = 300_000
    big = make_ply(tmp_path / "big.ply", "binary_little_endian", _vertices(n))
    if ext == ".las":
        write_cloud(tmp_path / "big.las", read_cloud(big), read_cloud(big).points)
        big = tmp_path / "big.las"

    def stream():
        with open_reader(big) as r, open_writer(tmp_path / f"o{ext}", big,
                                                bounds=([-10] * 3, [10] * 3)) as w:
            for _, xyz in r.iter_chunks(5000):
                w.write(xyz + 1.0)

    whole = _peak(lambda: read_cloud(big))
    streamed = _peak(stream)
    assert streamed < whole / 8, (streamed, whole)
    assert streamed < 4 * 2**20


def test_exception_inside_the_writer_leaves_no_output(tmp_path):
    src = shared_file("las/simple.las")
    with pytest.raises(RuntimeError, match="boom"), open_writer(tmp_path / "o.laz", src) as w:
        w.write(read_cloud(src).points[:100])
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_failed_write_keeps_the_old_destination_intact(tmp_path, monkeypatch):
    src = shared_file("las/simple.las")
    cloud = read_cloud(src)
    dst = tmp_path / "o.las"
    dst.write_bytes(b"previous result")
    calls = []

    def full_disk(self, points):
        calls.append(len(points))
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(self, points)

    real = laspy.LasWriter.write_points
    monkeypatch.setattr(laspy.LasWriter, "write_points", full_disk)
    with pytest.raises(MRPCAError, match="cannot write .*o.las: No space left on device"):
        with open_writer(dst, src) as w:
            for i in range(0, len(cloud), 300):
                w.write(cloud.points[i:i + 300])
    assert dst.read_bytes() == b"previous result"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["o.las"]


def test_writing_too_few_points_is_an_error_without_output(tmp_path):
    src = shared_file("las/simple.las")
    with pytest.raises(InvalidInput, match="only 100 of the source's 1065 points"):
        with open_writer(tmp_path / "o.las", src) as w:
            w.write(read_cloud(src).points[:100])
    assert list(tmp_path.iterdir()) == []


def test_writing_too_many_points_is_an_error_without_output(tmp_path):
    src = shared_file("las/simple.las")
    pts = read_cloud(src).points
    with pytest.raises(InvalidInput, match="more points written"):
        with open_writer(tmp_path / "o.las", src) as w:
            w.write(pts)
            w.write(pts[:1])
    assert list(tmp_path.iterdir()) == []


def test_missing_normals_chunk_is_an_error(tmp_path):
    src = shared_file("las/simple.las")
    with pytest.raises(InvalidInput, match="normals were requested"):
        with open_writer(tmp_path / "o.las", src, normals=True) as w:
            w.write(read_cloud(src).points)
    assert list(tmp_path.iterdir()) == []


def test_output_gets_ordinary_permissions(tmp_path):
    cloud = read_cloud(shared_file("las/simple.las"))
    write_cloud(tmp_path / "o.laz", cloud, cloud.points)
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE((tmp_path / "o.laz").stat().st_mode) == 0o666 & ~mask


def test_missing_output_folder_is_a_one_line_error(tmp_path):
    cloud = read_cloud(shared_file("las/simple.las"))
    with pytest.raises(MRPCAError, match="cannot write .*nope/o.laz"):
        write_cloud(tmp_path / "nope" / "o.laz", cloud, cloud.points)


def _read_only_folder(folder, monkeypatch) -> None:
    """``folder`` behaves as on a read-only file system, to a process that (like root)
    passes every os.access check."""
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None and os.path.samefile(dir, folder):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return real(*args, dir=dir, **kwargs)

    monkeypatch.setattr(tempfile, "mkstemp", mkstemp)
    monkeypatch.setattr(os, "access", lambda *args, **kwargs: True)


def test_an_unwritable_folder_is_found_before_any_work_even_as_root(tmp_path, monkeypatch,
                                                                     capsys):
    from mrpca.service.cli import main

    ro = tmp_path / "ro"
    ro.mkdir()
    _read_only_folder(ro, monkeypatch)
    with pytest.raises(MRPCAError, match=rf"^cannot write {ro / 'o.xyz'}: {ro} is not "
                                         r"writable \(Read-only file system\)$"):
        check_output(ro / "o.xyz")
    # the CLI checks the output before it even looks at the (missing) input
    assert main(["denoise", str(tmp_path / "missing.xyz"), str(ro / "o.xyz")]) == 1
    assert capsys.readouterr().err == \
        f"mrpca: error: cannot write {ro / 'o.xyz'}: {ro} is not writable " \
        "(Read-only file system)\n"


def test_checking_an_output_leaves_nothing_in_its_folder(tmp_path):
    check_output(tmp_path / "o.las", normals=True, outlier_score=True)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ext", [".las", ".ply", ".xyz"])
def test_an_empty_chunk_writes_nothing_and_the_file_is_the_same(ext, tmp_path):
    src = shared_file("las/simple.laz")
    cloud = read_cloud(src)
    p = cloud.points + 1.0
    write_cloud(tmp_path / f"whole{ext}", cloud, p)
    with open_writer(tmp_path / f"parts{ext}", read_cloud(src)) as w:
        w.write(p[:10])
        w.write(np.zeros((0, 3)))
        w.write(p[10:])
    assert (tmp_path / f"parts{ext}").read_bytes() == (tmp_path / f"whole{ext}").read_bytes()


@pytest.mark.parametrize("bad", [-1, 2.5, "3", None])
@pytest.mark.parametrize("name", ["las/simple.laz", "pointclouds/sfpcd_cube_clean_normals.off"])
def test_a_count_that_is_not_a_whole_number_is_invalid_parameters(bad, name):
    with open_reader(shared_file(name)) as r:
        with pytest.raises(InvalidParameters, match=r"read\(m\): a count of points"):
            r.read(bad)
        assert r.position == 0
        with pytest.raises(InvalidParameters, match=r"iter_chunks\(n\)"):
            next(r.iter_chunks(0))
        assert len(r.read(np.int64(5))) == 5
        starts = [s for s, _ in r.iter_chunks(np.uint8(200))]  # numpy's small ints too
        assert starts[:2] == [5, 205] and all(type(s) is int for s in starts)


@pytest.mark.parametrize("bad", [5.0, "abc", [[1, 2]]])
def test_positions_that_are_not_an_n_by_3_array_are_invalid_input(bad, tmp_path):
    w = open_writer(tmp_path / "o.las", read_cloud(shared_file("las/simple.laz")))
    with pytest.raises(InvalidInput, match="positions must"):
        w.write(bad)
    assert not (tmp_path / "o.las").exists()  # the failed write gave the file up


@pytest.mark.parametrize("normals, score, match", [
    (np.nan, 0.5, "normals contain NaN"), (0.0, 1.5, "outlier scores must lie in 0..1"),
    (0.0, np.nan, "outlier scores must lie in 0..1")])
def test_normals_and_scores_that_no_reader_could_use_are_refused(normals, score, match,
                                                                  tmp_path):
    cloud = read_cloud(shared_file("las/simple.laz"))
    n = len(cloud.points)
    w = open_writer(tmp_path / "o.ply", cloud, normals=True, outlier_score=True)
    with pytest.raises(InvalidInput, match=match):
        w.write(cloud.points, np.full((n, 3), normals), np.full(n, score))
    assert not (tmp_path / "o.ply").exists()
