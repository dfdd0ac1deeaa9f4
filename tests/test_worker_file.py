"""denoise_file streams a real LAS/LAZ file through the tiles and back: the output has the
input's points in the input's order, every dimension but X/Y/Z bit-identical (extra bytes
included), the VLRs and CRS kept, and X/Y/Z equal to the in-memory core on the same
points, written by the same writer."""

from __future__ import annotations

import threading

import laspy
import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import CloudFrame, Params, denoise
from mrpca.core.errors import CorruptInput, InvalidInput, InvalidParameters
from mrpca.core.io import read_cloud, write_cloud
from mrpca.worker import Cancelled, denoise_file, local_client

PARAMS = Params(k=10, iterations=1)


@pytest.fixture(scope="module")
def client():
    with local_client(2) as c:
        yield c


def vlr_payloads(header) -> dict:
    return {(v.user_id, v.record_id): v.record_data_bytes() for v in header.vlrs
            if hasattr(v, "record_data_bytes")}


def first_points(src, dst, n: int):
    """The first ``n`` points of a LAS/LAZ file, with its header, VLRs and extra bytes."""
    las = laspy.read(src)
    out = laspy.LasData(las.header, points=las.points[:n])
    out.write(dst)
    return dst


@pytest.mark.parametrize("name, tile_points, params, head", [
    # automatic K: the streamed noise subsample must pick the K the core picks
    ("las/autzen_trim.laz", 25_000, Params(iterations=1), None),
    # two extra-byte blocks; its first 150K of 698K points (three LAZ chunks), which
    # keeps the test's time to that of the rest of the file
    ("las/las_with_several_extra_byte_bloc.laz", 40_000, PARAMS, 150_000),
])
def test_denoised_file_keeps_every_attribute_and_equals_the_core(client, tmp_path, name,
                                                                tile_points, params, head):
    src = shared_file(name)
    if head:
        src = first_points(src, tmp_path / "head.laz", head)
    dst = tmp_path / "tiled.laz"
    got = denoise_file(src, dst, params, client=client, tile_points=tile_points,
                       normals=True, outlier_score=True)
    assert got.tiles >= 4 and got.split == "2d"

    cloud = read_cloud(src)
    assert CloudFrame.of(cloud.points, params) == got.frame, \
        "the streamed frame differs from the in-memory one"
    ref = denoise(cloud.points, params)
    ref_path = tmp_path / "core.laz"
    write_cloud(ref_path, cloud, ref.positions, normals=ref.normals,
                outlier_score=ref.outlier_score)

    a, s, r = laspy.read(dst), laspy.read(src), laspy.read(ref_path)
    assert a.header.point_count == s.header.point_count == got.count
    for dim in s.point_format.dimension_names:
        if dim not in ("X", "Y", "Z"):
            assert np.array_equal(a[dim], s[dim]), f"{dim} changed"
    assert set(s.point_format.extra_dimension_names) <= set(a.point_format.extra_dimension_names)
    assert a.points.array.tobytes() == r.points.array.tobytes(), "differs from the core"
    assert np.array_equal(a.header.scales, s.header.scales)
    src_vlrs, out_vlrs = vlr_payloads(s.header), vlr_payloads(a.header)
    crs = {k: v for k, v in src_vlrs.items() if k[0] == "LASF_Projection"}
    assert crs and all(out_vlrs.get(k) == v for k, v in crs.items()), "CRS VLRs lost"
    assert {k for k in src_vlrs if k[0] != "LASF_Spec"} <= set(out_vlrs)


def test_mst_orientation_across_tiles_is_refused_with_reason(tmp_path):
    src = shared_file("las/autzen_trim.laz")
    with pytest.raises(InvalidParameters, match="mst.*tiles"):
        denoise_file(src, tmp_path / "o.laz", PARAMS, tile_points=25_000, normals=True,
                     orient="mst")
    assert not (tmp_path / "o.laz").exists()


def test_orient_writes_normals_unless_told_not_to_which_is_refused(tmp_path):
    """orient signs the written normals: given alone it writes them (as the CLI and
    the server do), and with normals=False it is refused, never silently a no-op."""
    src = shared_file("las/simple.las")
    denoise_file(src, tmp_path / "o.las", PARAMS, orient="up")
    out = laspy.read(tmp_path / "o.las")
    assert (np.asarray(out.normal_z) >= 0).all()
    with pytest.raises(InvalidParameters, match="cannot go with normals=False"):
        denoise_file(src, tmp_path / "p.las", PARAMS, orient="up", normals=False)
    assert not (tmp_path / "p.las").exists()


def test_an_input_changed_during_the_run_is_not_merged_into_the_result(tmp_path):
    """Found by review: the merge reads the input's attributes again, and a file rewritten
    while it was denoised (the same count, its rows reversed) paired the new positions
    with other points' fields, silently."""
    rows = np.c_[np.random.default_rng(0).random((3000, 3)) * (1, 1, 0.01),
                 np.arange(3000)]
    src = tmp_path / "scan.xyz"
    np.savetxt(src, rows, header="x y z label", comments="", fmt="%.6f")

    def rewrite(done, total, info):
        if done == 1:
            np.savetxt(src, rows[::-1], header="x y z label", comments="", fmt="%.6f")

    with pytest.raises(CorruptInput, match="scan.xyz changed while it was denoised"):
        denoise_file(src, tmp_path / "o.xyz", PARAMS, progress=rewrite,
                     work_dir=tmp_path / "w")
    assert not (tmp_path / "o.xyz").exists()
    assert not any((tmp_path / "w").rglob("*.bin")), "work no run can resume was kept"


def _ply_with_normals(path, normals: bool = True):
    """A noisy sphere as PLY, with its true outward normals (nx/ny/nz) when asked."""
    from mrpca.core import synthetic

    s = synthetic.sphere(3000, noise=0.01, seed=3)
    head = ["ply", "format ascii 1.0", f"element vertex {len(s.points)}",
            *[f"property double {c}" for c in ("x", "y", "z")],
            *([f"property double {c}" for c in ("nx", "ny", "nz")] if normals else []),
            "end_header"]
    rows = np.c_[s.points, s.normals] if normals else s.points
    np.savetxt(path, rows, header="\n".join(head), comments="", fmt="%.9g")
    return path, s.normals


def test_orient_input_keeps_the_sides_of_the_input_normals(client, tmp_path):
    """orient 'input': each written normal on its side of the input's own, on one tile
    and across tiles (the merge writes them chunk by chunk from the source); 'none'
    with such an input says the normals lose their sides; an input without normals
    is refused before any work."""
    from mrpca.core.io import FormatWarning

    src, true = _ply_with_normals(tmp_path / "in.ply")
    for tiles, dst in ((None, tmp_path / "one.ply"), (1000, tmp_path / "tiled.ply")):
        got = denoise_file(src, dst, PARAMS, orient="input", client=client,
                           **({"tile_points": tiles} if tiles else {}))
        assert got.tiles == (1 if tiles is None else 3)
        a = read_cloud(dst).attributes
        out = np.c_[a["nx"], a["ny"], a["nz"]]
        assert (np.einsum("ij,ij->i", out, true) > 0).all()
    with pytest.warns(FormatWarning, match="replaced by unoriented.*orient 'input'"):
        denoise_file(src, tmp_path / "none.ply", PARAMS, normals=True)
    a = read_cloud(tmp_path / "none.ply").attributes
    flipped = np.einsum("ij,ij->i", np.c_[a["nx"], a["ny"], a["nz"]], true) < 0
    assert 0.2 < flipped.mean() < 0.8  # unoriented: either sign (why it warns)
    bare, _ = _ply_with_normals(tmp_path / "bare.ply", normals=False)
    with pytest.raises(InvalidParameters, match="bare.ply has none"):
        denoise_file(bare, tmp_path / "bare_out.ply", PARAMS, orient="input")
    assert not (tmp_path / "bare_out.ply").exists()


def test_interrupted_file_job_resumes_and_writes_the_same_file(client, tmp_path):
    src = shared_file("las/autzen_trim.laz")
    params = Params(k=10, iterations=2)
    whole = tmp_path / "whole.laz"
    denoise_file(src, whole, params, client=client, tile_points=25_000)

    cancel = threading.Event()

    def stop_after_six(done, total, info):
        if done >= 6:
            cancel.set()

    work = tmp_path / "work"
    with pytest.raises(Cancelled):
        denoise_file(src, tmp_path / "resumed.laz", params, client=client,
                     tile_points=25_000, work_dir=work, progress=stop_after_six,
                     cancel=cancel)
    assert not (tmp_path / "resumed.laz").exists()
    got = denoise_file(src, tmp_path / "resumed.laz", params, client=client,
                       tile_points=25_000, work_dir=work)
    assert got.reused >= 6
    assert (tmp_path / "resumed.laz").read_bytes() == whole.read_bytes()


@pytest.mark.parametrize("size", [1_500_000, 3_000_000])
def test_an_edit_past_the_first_mib_changes_the_files_identity(tmp_path, size):
    """Found by review: a file of 1-2 MiB was identified by its first MiB, so an edit at
    1.2 MB that kept the size and time resumed a run from stale tiles."""
    import os

    from mrpca.worker.storage import file_identity

    path = tmp_path / "scan.bin"
    path.write_bytes(bytes(size))
    before, st = file_identity(path), path.stat()
    with open(path, "r+b") as fh:
        fh.seek(size - 300_000)
        fh.write(b"edited")
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert file_identity(path) != before


def test_a_file_whose_points_alternate_between_regions_gets_tiles_of_the_size_asked(
        tmp_path, monkeypatch):
    """Found by review: the planning sample took every stride-th point, so a file whose
    points alternate between two regions (a scanner's channels in firing order) at an
    even stride was planned from one region, and a tile held 5.7x the points asked
    (5.1x the smallest here before). The sample's rows are chosen by a hash of their
    index."""
    from mrpca.worker import ingest
    from mrpca.worker.storage import RunDir

    monkeypatch.setattr(ingest, "SAMPLE_MIN", 4_000)        # stride 10 at 40K points
    monkeypatch.setattr(ingest, "SAMPLE_PER_TILE", 200)
    rng = np.random.default_rng(0)
    pts = np.empty((40_000, 3))
    pts[0::2] = np.c_[rng.random((20_000, 2)), np.zeros(20_000)]
    pts[1::2] = np.c_[rng.random((20_000, 2)) + (5, 0), np.zeros(20_000)]
    src = tmp_path / "ab.xyz"
    np.savetxt(src, pts, fmt="%.6f")
    run = RunDir(tmp_path / "run")
    run.root.mkdir()
    ing = ingest.ingest_file(run, src, Params(k=10, iterations=1), 2_000, "auto")
    sizes = [run.tile(t).stat().st_size for t in range(ing.n_tiles)]
    assert ing.n_tiles == 20 and max(sizes) / min(sizes) < 1.6, sizes


def test_a_cancel_stops_the_reading_of_the_input_and_the_writing_of_the_result(tmp_path):
    """Found by review: cancel was looked at between tile-stages only, so a dismissed
    job read its whole input twice first (18.6 s and 127 MB of shards for 3M points),
    and wrote its whole result after the last stage."""
    src = shared_file("las/autzen_trim.laz")
    cancel = threading.Event()
    cancel.set()
    with pytest.raises(Cancelled, match="cancelled while reading autzen_trim.laz"):
        denoise_file(src, tmp_path / "o.laz", PARAMS, work_dir=tmp_path / "w", cancel=cancel)
    assert not list((tmp_path / "w").rglob("*.bin")), "tiles were written after the cancel"
    cancel.clear()
    # in the second pass (into the tiles): the shards written so far go with it
    from mrpca.worker import ingest

    real, chunks = ingest.check_cancel, []

    def set_in_the_second_pass(event, what):   # after two chunks' shards are written
        chunks.extend(["into tiles"] if "into tiles" in what else [])
        if len(chunks) == 3:
            cancel.set()
        real(event, what)

    ingest.check_cancel = set_in_the_second_pass
    try:
        with pytest.raises(Cancelled, match="cancelled while reading autzen_trim.laz into"):
            denoise_file(src, tmp_path / "o.laz", PARAMS, work_dir=tmp_path / "w2",
                         cancel=cancel, tile_points=20_000)
    finally:
        ingest.check_cancel = real
    assert not list((tmp_path / "w2").rglob("*.bin")), "shards were left by the cancel"
    cancel.clear()

    def at_the_last_stage(done, total, info):
        if done == total:
            cancel.set()

    with pytest.raises(Cancelled, match="cancelled while writing o.laz"):
        denoise_file(src, tmp_path / "o.laz", PARAMS, tile_points=200_000, cancel=cancel,
                     progress=at_the_last_stage)
    assert not (tmp_path / "o.laz").exists()


def test_classes_denoise_their_points_alone_and_write_the_others_as_they_were(client,
                                                                             tmp_path):
    """An aerial tile's trees and wires are no surface: with ``classes`` the run is of the
    ground's points alone, tile by tile as the core would run them, and every other point
    keeps its bits."""
    src = first_points(shared_file("las/autzen_trim.laz"), tmp_path / "head.laz", 40_000)
    s = laspy.read(src)
    ground = np.asarray(s.classification) == 2
    assert 0 < ground.sum() < len(ground) - 1000
    dst = tmp_path / "ground.laz"
    got = denoise_file(src, dst, PARAMS, client=client, tile_points=5_000, classes=[2],
                       normals=True, outlier_score=True)
    assert (got.count, got.total, got.classes) == (ground.sum(), len(ground), (2,))
    assert got.tiles >= 2

    a = laspy.read(dst)
    for dim in s.point_format.dimension_names:
        if dim in ("X", "Y", "Z"):
            assert np.array_equal(a[dim][~ground], s[dim][~ground]), f"{dim} of the rest"
        else:
            assert np.array_equal(a[dim], s[dim]), f"{dim} changed"
    normals = np.column_stack([a.normal_x, a.normal_y, a.normal_z])
    assert not normals[~ground].any() and not np.asarray(a.mrpca_outlier)[~ground].any()
    assert np.allclose(np.linalg.norm(normals[ground], axis=1), 1, atol=1e-5)

    xyz = np.column_stack([s.x, s.y, s.z])
    ref = denoise(xyz[ground], PARAMS)  # the core on the ground alone
    out = np.column_stack([a.x, a.y, a.z])
    assert np.abs(out[ground] - ref.positions).max() <= 0.5 * s.header.scales.max() + 1e-9
    moved = np.linalg.norm(ref.positions - xyz[ground], axis=1)  # before LAS's rounding
    assert (got.moved_mean, got.moved_max) == pytest.approx((moved.mean(), moved.max()),
                                                            rel=1e-9)
    assert np.all(a.header.mins <= out.min(axis=0)) and np.all(a.header.maxs >= out.max(axis=0))


def test_classes_are_refused_with_the_reason_before_any_work(tmp_path):
    las = shared_file("las/simple.las")
    with pytest.raises(InvalidInput, match=r"simple.las: no point has classification 7 "
                                           r"\(its classes, with their points: 1: 789, 2: 276\)"):
        denoise_file(las, tmp_path / "o.laz", PARAMS, classes=[7])
    ply = tmp_path / "c.ply"
    rows = "\n".join(f"{x:.6f} {y:.6f} {z:.6f}" for x, y, z in
                     np.random.default_rng(0).random((50, 3)))
    ply.write_text("ply\nformat ascii 1.0\nelement vertex 50\nproperty double x\n"
                   f"property double y\nproperty double z\nend_header\n{rows}\n")
    with pytest.raises(InvalidParameters, match="c.ply has no 'classification' field"):
        denoise_file(ply, tmp_path / "o.ply", PARAMS, classes=[2])
    for bad, words in (([300], "0-255, got 300"), ("2", "must be a list"), ([], "empty"),
                       ([2.5], "whole number 0-255, got 2.5")):
        with pytest.raises(InvalidParameters, match=words):
            denoise_file(las, tmp_path / "o.laz", PARAMS, classes=bad)
    assert not list(tmp_path.glob("o.*")), "an output was written"
    # a NaN among the points left out is refused as it is without classes, by its row in
    # the file, before the work (found by review: it failed the merge's bounds)
    csv = tmp_path / "c.csv"
    csv.write_text("x,y,z,classification\n" + "".join(
        f"{x:.4f},{y:.4f},{'nan' if i == 7 else 0},{2 if i % 2 == 0 else 5}\n"
        for i, (x, y) in enumerate(np.random.default_rng(1).random((60, 2)))))
    with pytest.raises(InvalidInput, match=r"c.csv: 1 point\(s\) have NaN or infinite "
                                           r"coordinates \(first at index 7\)"):
        denoise_file(csv, tmp_path / "o.csv", PARAMS, classes=[2])


def test_a_file_rewritten_in_place_is_scanned_for_its_classes_again(tmp_path):
    """Found by review: the classes' scan was kept by size and mtime, so a file whose
    classes were rewritten in place with its mtime put back kept its old count."""
    import os

    from mrpca.core.io.select import SelectedReader

    las = laspy.read(shared_file("las/simple.las"))
    path = tmp_path / "a.las"
    las.write(path)
    with SelectedReader(path, (2,)) as r:
        before = r.count
    st = path.stat()
    las.classification = np.where(np.asarray(las.classification) == 2, 1, 2).astype(np.uint8)
    las.write(path)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert path.stat().st_size == st.st_size and path.stat().st_mtime_ns == st.st_mtime_ns
    with SelectedReader(path, (2,)) as r:
        assert r.count == len(las.points) - before
