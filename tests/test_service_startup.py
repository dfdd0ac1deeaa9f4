"""`mrpca serve` at start-up: a bad port or one in use, or a data dir another server is
using, stops it with one line and exit status 2 before any Dask worker is started, and
a start removes the partial file of an upload a previous stop cut off (an upload folder
that no upload record owns)."""

from __future__ import annotations

import errno
import os
import shutil
import socket
import time

import pytest
from conftest import shared_file
from mrpca.service.store import JobStore, UploadRecord
from test_service_serve import Server, free_port, serve_status


def test_a_port_that_is_not_a_number_says_so(tmp_path):
    r = serve_status("--data-dir", str(tmp_path / "d"), env={"MRPCA_PORT": "abc"})
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == ("mrpca: error: MRPCA_PORT must be a port number 0-65535 "
                                "(0: any free port), got 'abc'"), r.stderr
    r = serve_status("--data-dir", str(tmp_path / "d"), env={"MRPCA_PORT": "70000"})
    assert r.returncode == 2 and "got '70000'" in r.stderr, r.stderr
    r = serve_status("--data-dir", str(tmp_path / "d"), "--port", "abc")
    assert r.returncode == 2 and "invalid port number value: 'abc'" in r.stderr, r.stderr
    assert not (tmp_path / "d").exists()


def test_a_port_in_use_stops_the_server_before_its_cluster_starts(tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        t0 = time.monotonic()
        r = serve_status("--port", str(port), "--data-dir", str(tmp_path / "d"),
                         "--workers", "1")
        took = time.monotonic() - t0
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert lines == [f"mrpca: error: cannot serve on 127.0.0.1:{port}: the port is in use "
                     f"(another server?): choose another with --port or MRPCA_PORT"], r.stderr
    assert "Errno" not in r.stderr and "distributed" not in r.stderr
    assert not (tmp_path / "d").exists(), "nothing may be created by a refused start"
    assert took < 30, f"the refusal took {took:.1f} s: was the cluster started first?"


def test_a_restart_removes_the_upload_folders_no_upload_owns(tmp_path):
    data = tmp_path / "data"
    uploads = data / "uploads"
    kept = uploads / ("a" * 32)
    kept.mkdir(parents=True)
    shutil.copy(shared_file("las/simple.laz"), kept / "simple.laz")
    store = JobStore(data / "jobs.sqlite")
    store.add_upload(UploadRecord(id="a" * 32, owner="anonymous", name="simple.laz",
                                  path=str(kept / "simple.laz"), size=1, format="laz",
                                  points=1065))
    store.close()
    cut = uploads / ("b" * 32)  # a server killed while this upload streamed in
    cut.mkdir()
    (cut / "big.laz").write_bytes(b"LASF" + b"\0" * 1000)
    srv = Server(data, "--workers", "1")
    try:
        assert not cut.exists(), "the partial upload is still there"
        assert (kept / "simple.laz").is_file()
        with srv.http() as h:
            assert h.get(f"/uploads/{'a' * 32}").json()["points"] == 1065
            assert h.get(f"/uploads/{'b' * 32}").status_code == 404
        assert f"removed 1 upload folder(s) that no upload owns (cut off by a stop of " \
               f"the server): {'b' * 32}" in srv.log(), srv.log()
    finally:
        srv.stop()


def test_a_second_server_on_the_same_data_dir_refuses_to_start(tmp_path):
    # it would resume the first one's running jobs as its own, fail them on their locked
    # work folders, and leave the results the first one writes unreachable
    data = tmp_path / "data"
    first = Server(data, "--workers", "1")
    try:
        with first.http() as h:
            up = h.post("/uploads", params={"filename": "a.xyz"}, content=b"0 0 0\n" * 40)
            assert up.status_code == 201, up.text
        t0 = time.monotonic()
        r = serve_status("--data-dir", str(data), "--port", str(free_port()), "--workers",
                         "1")
        took = time.monotonic() - t0
        assert r.returncode == 2, (r.returncode, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert lines == [f"mrpca: error: cannot serve from --data-dir {data}: another mrpca "
                         f"serve (pid {first.proc.pid} on {socket.gethostname()}) is using "
                         f"it, and one data directory belongs to one server: stop that "
                         f"one, or give another --data-dir (MRPCA_DATA_DIR)"], r.stderr
        assert took < 30, f"the refusal took {took:.1f} s: was the cluster started first?"
        with first.http() as h:  # the first one goes on, its upload untouched
            assert h.get("/healthz").status_code == 200
            assert h.get(up.json()["href"]).json()["points"] == 40
    finally:
        first.stop()
    # the lock goes with its server: the next start on the data dir may take it
    from mrpca.service.app import hold_data_dir

    with hold_data_dir(data):
        pass


def test_a_data_dir_without_file_locks_is_served_with_a_warning(tmp_path, monkeypatch):
    import fcntl

    from mrpca.service.app import hold_data_dir

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_locks)
    with pytest.warns(RuntimeWarning, match=f"--data-dir {tmp_path}: its file system has "
                                            f"no file locks .*run one server on it"):
        with hold_data_dir(tmp_path), hold_data_dir(tmp_path):  # both go on, unlocked
            pass
