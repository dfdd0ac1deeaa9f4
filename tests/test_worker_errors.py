"""Bad input to the worker gives one clear error (an MRPCAError naming what is wrong)
before any work, never a traceback from deep inside a task or a half-written output."""

from __future__ import annotations

import re
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core import MRPCAWarning, Params, synthetic
from mrpca.core.errors import CorruptInput, InvalidInput, InvalidParameters, MRPCAError
from mrpca.core.mrpca import min_points
from mrpca.worker import ClusterUnavailable, check_input, denoise_file, denoise_tiled

PARAMS = Params(k=10, iterations=1)


@pytest.mark.parametrize("options, message", [
    (dict(tile_points=0), "tile_points must be an integer >= 1, got 0"),
    (dict(split="4d"), "split must be one of auto, 2d, 3d, got '4d'"),
    (dict(halo=-1.0), "halo must be a finite number > 0"),
    (dict(halo=True), "halo must be a finite number > 0"),
    (dict(workers=0, tile_points=500), "workers must be an integer >= 1, got 0"),
])
def test_bad_tiling_options_are_rejected_with_reason(options, message):
    pts = synthetic.cube(2_000, seed=0).points
    with pytest.raises(InvalidParameters, match=message.replace("(", r"\(")):
        denoise_tiled(pts, PARAMS, **options)


def test_non_finite_points_are_rejected_with_their_index():
    pts = synthetic.cube(2_000, seed=0).points
    pts[5, 1] = np.nan
    with pytest.raises(InvalidInput, match="first at index 5"):
        denoise_tiled(pts, PARAMS, tile_points=500)


def test_truncated_laz_is_rejected_with_reason_and_no_output(tmp_path):
    data = shared_file("las/simple.laz").read_bytes()
    src = tmp_path / "cut.laz"
    src.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptInput, match="truncated"):
        denoise_file(src, tmp_path / "out.laz", PARAMS, tile_points=300)
    assert not (tmp_path / "out.laz").exists()


def test_unreachable_scheduler_is_reported_with_its_address(monkeypatch):
    monkeypatch.setenv("MRPCA_CONNECT_TIMEOUT", "1.5")  # the default waits 10 s
    pts = synthetic.cube(2_000, seed=0).points
    t0 = time.monotonic()
    with pytest.raises(ClusterUnavailable, match="tcp://127.0.0.1:9"):
        denoise_tiled(pts, PARAMS, scheduler="tcp://127.0.0.1:9", tile_points=500)
    assert time.monotonic() - t0 < 8, "MRPCA_CONNECT_TIMEOUT was not honoured"


@pytest.fixture
def silent_listener():
    """A 127.0.0.1 port that accepts connections and never says a word (a scheduler
    that hangs, or something else listening there)."""
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(8)
    held = []
    stop = threading.Event()

    def accept():
        server.settimeout(0.2)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except OSError:
                continue

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield f"tcp://127.0.0.1:{server.getsockname()[1]}"
    stop.set()
    thread.join()
    for c in held:
        c.close()
    server.close()


def test_a_scheduler_that_never_answers_is_given_up_on_in_time(monkeypatch, tmp_path,
                                                               silent_listener):
    monkeypatch.setenv("MRPCA_CONNECT_TIMEOUT", "1.5")
    src = tmp_path / "cube.xyz"
    np.savetxt(src, synthetic.cube(2_000, seed=0).points)
    work = tmp_path / "work"
    t0 = time.monotonic()
    with pytest.raises(ClusterUnavailable, match="no answer within 1.5 s"):
        denoise_file(src, tmp_path / "out.xyz", PARAMS, scheduler=silent_listener,
                     tile_points=500, work_dir=work)
    assert time.monotonic() - t0 < 8, "the connection was not given up on"
    assert not work.exists(), "the input was ingested before the scheduler was asked"


@pytest.mark.parametrize("address, why", [
    ("foo", "Invalid url scheme"),
    ("tcp://127.0.0.1", "missing port number"),
    ("http://127.0.0.1:8786", "unknown address scheme 'http'"),
    ("inproc://x", "pass its client instead"),
    ("", "must be a text such as tcp://host:8786"),
    ("tcp://127.0.0.1:99999", "port 99999 is not one of 1 to 65535"),  # waited 10 s
])
def test_a_malformed_scheduler_address_is_refused_at_once(address, why):
    pts = synthetic.cube(2_000, seed=0).points
    t0 = time.monotonic()
    with pytest.raises(InvalidParameters, match=re.escape(why)):
        denoise_tiled(pts, PARAMS, scheduler=address, tile_points=500)
    assert time.monotonic() - t0 < 2


@pytest.mark.parametrize("value", ["soon", "0", "-3", "nan"])
def test_a_bad_connect_timeout_is_refused_by_name(monkeypatch, value):
    monkeypatch.setenv("MRPCA_CONNECT_TIMEOUT", value)
    pts = synthetic.cube(2_000, seed=0).points
    with pytest.raises(InvalidParameters, match=rf"^MRPCA_CONNECT_TIMEOUT must be a "
                                                rf"positive number of seconds, got '{value}'$"):
        denoise_tiled(pts, PARAMS, scheduler="tcp://127.0.0.1:9", tile_points=500)


def test_check_input_summarises_a_file_without_denoising(tmp_path):
    pts = synthetic.cube(3_000, seed=2).points
    src = tmp_path / "cube.xyz"
    np.savetxt(src, pts)
    got = check_input(src, PARAMS)
    assert (got.count, got.format, got.scanned) == (3_000, "xyz", True)
    np.testing.assert_array_equal(got.bounds.lo_array, pts.min(axis=0))
    np.testing.assert_array_equal(got.bounds.hi_array, pts.max(axis=0))
    header = check_input(src, PARAMS, scan=False)
    assert (header.count, header.scanned, header.bounds) == (3_000, False, None)
    assert list(tmp_path.iterdir()) == [src], "check_input wrote files"


def test_check_input_counts_non_finite_points_over_the_whole_file(tmp_path):
    pts = synthetic.cube(3_000, seed=2).points
    pts[[7, 2_500], [0, 2]] = [np.nan, np.inf]
    src = tmp_path / "bad.xyz"
    np.savetxt(src, pts)
    with pytest.raises(InvalidInput, match=r"^bad.xyz: 2 point\(s\) have NaN or infinite "
                                           r"coordinates \(first at index 7\)$"):
        check_input(src)
    assert check_input(src, scan=False).count == 3_000  # the header alone reads no point


@pytest.mark.parametrize("k, n, message", [
    (10, 9, "the cloud has 9 point(s); K=10 needs at least 10"),
    ("auto", 3, "the cloud has 3 point(s); K=auto needs at least 4"),
])
def test_check_input_refuses_too_few_points_for_k(tmp_path, k, n, message):
    params = Params(k=k, iterations=1)
    assert min_points(params) == int(message.rsplit(" ", 1)[1])
    src = tmp_path / "few.xyz"
    np.savetxt(src, synthetic.cube(n, seed=0).points)
    with pytest.raises(InvalidInput, match=f"^few.xyz: {re.escape(message)}$"):
        check_input(src, params)
    assert check_input(src).count == n  # without parameters no count is too small


def test_check_input_names_a_file_it_cannot_read(tmp_path):
    with pytest.raises(MRPCAError, match="nowhere.laz"):
        check_input(tmp_path / "nowhere.laz")
    data = shared_file("las/simple.laz").read_bytes()
    cut = tmp_path / "cut.laz"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CorruptInput, match="cut.laz.*truncated"):
        check_input(cut)


def test_a_second_run_of_the_same_job_in_one_work_dir_is_refused(tmp_path):
    from mrpca.worker import RunBusy
    from mrpca.worker.api import open_run

    with open_run(tmp_path / "work", "job") as (run, temporary):
        assert not temporary
        with pytest.raises(RunBusy, match="another run of the same input and parameters"):
            with open_run(tmp_path / "work", "job"):
                pass
        with open_run(tmp_path / "work", "other"):  # another job: its own folder and lock
            pass
        run.remove()  # the first run's success removes its folder under the lock
    with open_run(tmp_path / "work", "job") as (again, _):  # and the next one starts
        assert again.root.is_dir()


def test_a_work_dir_where_no_folder_can_be_made_is_refused(tmp_path):
    # /proc/self is a folder that no one, root included, can make folders in
    if not Path("/proc/self").is_dir():
        pytest.skip("needs Linux's /proc")
    with pytest.raises(InvalidParameters, match=r"^work_dir /proc/self/\w+: cannot make"):
        denoise_tiled(synthetic.cube(2_000, seed=0).points, PARAMS, tile_points=500,
                      work_dir="/proc/self")


def test_a_work_dir_that_cannot_hold_folders_is_refused(tmp_path):
    afile = tmp_path / "a-file"
    afile.write_text("")
    with pytest.raises(InvalidParameters, match=r"^work_dir .*a-file"):
        denoise_tiled(synthetic.cube(2_000, seed=0).points, PARAMS, tile_points=500,
                      work_dir=afile / "below")


@pytest.mark.parametrize("name, why", [
    ("no-such-folder/out.xyz", "no such folder"),
    ("out.unknown", "unknown.*extension|not a supported|format"),
])
def test_denoise_file_checks_its_output_before_the_work(tmp_path, monkeypatch, name, why):
    import mrpca.worker.api as api

    src = tmp_path / "cube.xyz"
    np.savetxt(src, synthetic.cube(2_000, seed=0).points)

    def no_work(*args, **kwargs):
        raise AssertionError("the job started before its output was checked")

    monkeypatch.setattr(api, "tiled_job", no_work)
    with pytest.raises(MRPCAError, match=why):
        denoise_file(src, tmp_path / name, PARAMS, tile_points=500)


@pytest.mark.parametrize("options, match", [
    (dict(client="tcp://127.0.0.1:8786"), r"client must be a distributed.Client \(for a "
                                          r"scheduler address, use scheduler=\), got str"),
    (dict(cancel=True), r"cancel must be a threading.Event"),
    (dict(progress=3), r"progress must be a callable"),
])
def test_what_runs_and_watches_the_job_is_checked_first(options, match):
    with pytest.raises(InvalidParameters, match=match):
        denoise_tiled(synthetic.cube(2_000, seed=0).points, PARAMS, tile_points=500,
                      **options)


def test_a_work_dir_without_file_locks_runs_unlocked_with_a_warning(tmp_path, monkeypatch):
    import errno
    import fcntl

    from mrpca.worker.api import open_run

    def no_locks(fd, op):
        raise OSError(errno.ENOSYS, "Function not implemented")

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.warns(RuntimeWarning, match="has no file locks"):
        with open_run(tmp_path / "work", "job") as (run, _):
            assert run.root.is_dir()


def test_tiles_whose_halos_outweigh_them_warn_and_numpy_widths_are_widths():
    """Found by a user test: tiles of one point ran for minutes with no word. Tiles
    whose first-stage halos hold more than HALO_WARN (10) times their own points warn
    (the result is still the untiled one); a halo given as a numpy number is a width."""
    pts = synthetic.two_planes(1000, 150.0, noise=0.01, seed=0).points
    params = Params(k=20, iterations=1, spread_iterations=0)
    from mrpca.worker import local_client

    with local_client(1) as client:
        with pytest.warns(UserWarning, match=r"the tiles' halos hold [0-9.]+ times the points "
                                             r"the tiles own \(25 tiles of about 40 points\)"):
            got = denoise_tiled(pts, params, client, tile_points=40)
        assert got.halo_overhead[0] > 10
        # the tiled run warns of a noise width far above the measured one, as denoise does
        with pytest.warns(MRPCAWarning, match=r"^boundary_blur 0.5 is [0-9.]+ times the noise"):
            denoise_tiled(pts, params.replace(boundary_blur=0.5), client, tile_points=500)
        wide = denoise_tiled(pts, params, client, tile_points=500, halo=np.float32(0.2))
    np.testing.assert_array_equal(wide.positions, got.positions)


@pytest.mark.parametrize("options, match", [
    (dict(normals="no"), "normals must be True, False or None .* got 'no'"),
    (dict(outlier_score="false"), "outlier_score must be True or False, got 'false'"),
    (dict(orient="SIDEWAYS"), "orientation method must be one of"),
])
def test_denoise_file_takes_its_switches_as_booleans_only(tmp_path, options, match):
    """Found by a user test: normals="no" and outlier_score="false" wrote the very
    attributes asked to be left out (any truthy value was a yes)."""
    with pytest.raises(InvalidParameters, match=match):
        denoise_file(shared_file("las/simple.las"), tmp_path / "o.las", PARAMS, **options)
    assert not (tmp_path / "o.las").exists()


@pytest.mark.parametrize("params", [{"k": 3}, "faithful", 5])
def test_check_input_takes_params_or_says_what_they_must_be(params):
    # found by a user test: an AttributeError from inside
    with pytest.raises(InvalidParameters, match="params must be an mrpca.core.Params"):
        check_input(shared_file("las/simple.las"), params)


@pytest.mark.parametrize("kind", ["bool", "complex", "str", "ragged"])
def test_points_that_are_no_real_numbers_are_refused(kind):
    """Found by a user test: booleans ran as 0/1 coordinates, complex numbers lost their
    imaginary parts with only numpy's warning, text was parsed; rows of unequal length
    are no array at all."""
    pts = synthetic.cube(2_000, seed=0).points
    bad = {"bool": pts > 0, "complex": pts.astype(complex), "str": pts.astype(str),
           "ragged": [[0.0, 1.0, 2.0], [3.0, 4.0]] * 50}[kind]
    what = "of numbers: setting an array element" if kind == "ragged" else "of real numbers"
    with pytest.raises(InvalidInput, match=f"points must be an \\(N, 3\\) array {what}"):
        denoise_tiled(bad, PARAMS, tile_points=500)


def test_a_run_folder_removed_just_before_its_lock_is_made_again(tmp_path, monkeypatch):
    """Found by review: a second run of a job whose first run finished (and removed the
    folder) between the second's mkdir and its lock's open was refused with "cannot
    write lock there" (exit 2) instead of running."""
    import shutil

    from mrpca.worker import storage

    real, calls = storage.lock_file, []

    def first_finds_it_gone(path, where, risk):
        calls.append(path)
        if len(calls) == 1:
            shutil.rmtree(path.parent)            # the other run's clean-up, just now
        return real(path, where, risk)

    monkeypatch.setattr(storage, "lock_file", first_finds_it_gone)
    run = storage.RunDir(tmp_path / "work" / "key")
    run.root.mkdir(parents=True)
    with run.locked():
        assert (run.root / "lock").exists()
    assert len(calls) == 2


def test_workers_with_a_client_is_refused_not_ignored():
    # found by review: workers= with client= was ignored, as with a scheduler before
    from mrpca.worker.cluster import runner_for

    class Client:
        def submit(self, *args, **kwargs):
            raise AssertionError("nothing is to run")

    with pytest.raises(InvalidParameters, match="workers sizes the embedded cluster; with a "
                                                "client the client's cluster runs"):
        with runner_for(Client(), workers=2):
            pass


def test_a_result_lost_with_the_connection_is_a_loss_to_wait_out_not_a_bug():
    """Found by CI: a finished task's result, gathered as its scheduler went away, raised
    distributed's CommClosedError out of the run, which the job server took for a bug
    (the job failed, its tile-stages removed) instead of a loss to wait out."""
    from distributed.comm.core import CommClosedError
    from mrpca.worker.graph import KEPT, DaskRunner, _Driver

    class Future:
        def result(self):
            raise CommClosedError("in <TCP (closed) ConnectionPool.gather>: Stream is closed")

        def release(self):
            pass

    runner = DaskRunner(client=None)
    driver = _Driver(run=None, n_tiles=1, n_points=1, params=None, lam=0.0, eps=0.0,
                     runner=runner, progress=None, cancel=None, halo_init=None, cloud=(),
                     axes=(0, 1))
    f = Future()
    driver.inflight[f] = 0
    with pytest.raises(ClusterUnavailable) as got:
        driver._collect(f)
    assert got.value.transient
    assert str(got.value) == "the connection to the Dask scheduler was lost during the run" + KEPT
    assert not driver.inflight
    # a task's own error is still its own
    assert not DaskRunner.disconnected(OSError(28, "No space left on device"))
