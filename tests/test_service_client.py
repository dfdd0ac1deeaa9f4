"""The client and the job commands facing a server that misbehaves, and input they
refuse before anything is sent: an answer that is not an mrpca server's is an
InvalidResponse (never a JSONDecodeError), a wait that times out a JobTimeout, a bad
URL, API key or job ID a one-line error naming what is wrong. The fake server is a
real uvicorn server on 127.0.0.1, in a thread of the test. Also: the report's count of
tile-stages per start of a job, through the job runner."""

from __future__ import annotations

import re
import threading
import time

import numpy as np
import pytest
import uvicorn
from mrpca.core.errors import InvalidParameters, MRPCAError, UnsupportedFormat
from mrpca.service.cli import main
from mrpca.service.client import Client, Job
from mrpca.service.errors import (
    InvalidResponse,
    JobNotFound,
    JobTimeout,
    ServerUnavailable,
    ServiceError,
    error_from_problem,
)
from starlette.applications import Starlette
from starlette.responses import JSONResponse, PlainTextResponse
from starlette.routing import Route
from test_service_serve import free_port

JOB = "0123456789abcdef0123456789abcdef"


def _status(request):
    job = request.path_params["job"]
    if job == "badprogress":
        return JSONResponse({"jobID": job, "status": "running", "progress": "abc"})
    if job == "nostatus":
        return JSONResponse({"jobID": job})
    return JSONResponse({"jobID": job, "status": "running", "progress": 40,
                         "message": "iteration 1 of 2"})


def _page(request):
    """Another program's error page (`python -m http.server`'s 404, 501)."""
    return PlainTextResponse("<!DOCTYPE html><p>Error</p>", media_type="text/html",
                             status_code=int(request.path_params["code"]))


FAKE = Starlette(routes=[
    Route("/healthz", lambda r: PlainTextResponse("<html>a proxy's page</html>")),
    Route("/other/{code}", _page, methods=["GET", "POST"]),
    Route("/processes/mrpca", lambda r: JSONResponse([1, 2, 3])),
    Route("/jobs", lambda r: JSONResponse({"jobs": []})),
    Route("/jobs/{job}", _status),
])


@pytest.fixture(scope="module")
def fake():
    """A server that answers 200 to everything, but not as an mrpca server does."""
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(FAKE, host="127.0.0.1", port=port,
                                           log_level="warning", lifespan="off"))
    t = threading.Thread(target=server.run, daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while not server.started:
        assert time.monotonic() < deadline and t.is_alive(), "the fake server did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    server.should_exit = True
    t.join(30)


def test_an_answer_that_is_not_an_mrpca_servers_is_an_invalid_response(fake):
    with Client(fake) as c:
        with pytest.raises(InvalidResponse, match="not what an mrpca server sends.*not JSON"):
            c.health()
        with pytest.raises(InvalidResponse, match="expected a JSON object, got a list"):
            c.process()
        with pytest.raises(InvalidResponse, match="progress must be an integer 0-100, got "
                                                  "'abc'"):
            c.job("badprogress")
        with pytest.raises(InvalidResponse, match="status must be one of"):
            c.job("nostatus")
        with pytest.raises(InvalidResponse, match="numberMatched"):
            c.jobs()
    assert issubclass(InvalidResponse, ServiceError)


@pytest.mark.parametrize("code", [404, 405, 501])
def test_an_error_page_that_is_not_json_is_an_invalid_response_not_its_status(fake, code):
    with Client(fake) as c, pytest.raises(InvalidResponse, match=f"HTTP {code} with a "
                                          "body that is not JSON.*an mrpca server"):
        c._json("GET", f"/other/{code}")


@pytest.mark.parametrize("code, why", [(502, "cannot answer now"), (503, "cannot answer now"),
                                       (507, "cannot answer now"),
                                       (500, "the server failed on the request")])
def test_a_gateway_or_crash_page_is_the_server_unavailable(fake, code, why):
    # a 5xx that is not JSON is what a JSON one is (error_from_problem): a crash page of
    # the server's too, and the commands' exit status is the same for both
    with Client(fake) as c, pytest.raises(ServerUnavailable, match=f"HTTP {code} with a "
                                          f"body that is not JSON.*{why}") as e:
        c._json("GET", f"/other/{code}")
    assert not isinstance(e.value, InvalidResponse)
    assert type(error_from_problem(code, {"detail": "x"})) is type(e.value)


@pytest.mark.parametrize("value, what", [
    (float("inf"), "inf is not a finite number"), ([0, 0, float("nan")], "nan is not a "),
    ({1, 2}, "a set is not a value JSON can send")])
def test_submit_refuses_inputs_json_cannot_send_before_uploading(fake, value, what,
                                                                 tmp_path):
    src = tmp_path / "never.xyz"  # not even read: the inputs are checked first
    with Client(fake) as c, pytest.raises(InvalidParameters, match=f"viewpoint: {what}"):
        c.submit(src, viewpoint=value)


def test_numpy_numbers_and_arrays_are_sent_as_json_numbers_and_lists():
    from mrpca.service.client import _json_input

    got = _json_input("x", {"k": np.int64(20), "v": np.array([0, 0, 10.0]),
                            "t": (np.float32(1.5), True)})
    assert got == {"k": 20, "v": [0.0, 0.0, 10.0], "t": [1.5, True]}
    assert type(got["k"]) is int


def test_the_job_commands_say_the_answer_is_not_an_mrpca_servers(fake, capsys):
    assert main(["status", "badprogress", "--server", fake]) == InvalidResponse.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not what an mrpca server sends" in err[0], err
    assert "unexpected" not in err[0], err


def test_a_wait_that_times_out_is_a_job_timeout_and_still_a_timeout_error(fake):
    with Client(fake) as c:
        job = c.job(JOB)
        t0 = time.monotonic()
        with pytest.raises(JobTimeout, match=f"job {JOB} is still running after 0.3 s") as e:
            job.wait(poll=0.05, timeout=0.3)
        assert time.monotonic() - t0 < 10
    assert isinstance(e.value, TimeoutError) and isinstance(e.value, MRPCAError)
    with Client(fake) as c, pytest.raises(TimeoutError):  # what older code catches
        c.job(JOB).wait(poll=0.05, timeout=0.1)


@pytest.mark.parametrize("key, what", [
    ("alpha\n", "a newline"), ("al\tpha", "a tab"),
    ("alpha\x00", "the character '\\x00'"), ("clé", "the character 'é'")])
def test_an_api_key_that_cannot_be_a_header_is_invalid_parameters(fake, key, what):
    with pytest.raises(InvalidParameters, match=re.escape("the API key holds " + what)) as e:
        Client(fake, api_key=key)
    assert key[:2] + key[3:] not in str(e.value), "the key is never repeated"


def test_a_bad_key_in_the_command_line_is_exit_2_not_server_unreachable(fake, capsys,
                                                                        monkeypatch):
    monkeypatch.setenv("MRPCA_API_KEY", "alpha\n")
    assert main(["jobs", "--server", fake]) == InvalidParameters.exit_code
    err = capsys.readouterr().err
    assert "the API key holds a newline" in err and "unreachable" not in err, err


@pytest.mark.parametrize("url", ["localhost:8765", "127.0.0.1:8765", "ftp://127.0.0.1:1",
                                 "http://", "8765"])
def test_a_server_url_without_http_says_so(url, capsys):
    with pytest.raises(InvalidParameters, match="the server URL needs http:// or https://"):
        Client(url)
    assert main(["jobs", "--server", url]) == InvalidParameters.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "needs http:// or https://" in err[0], err
    assert "protocol" not in err[0], err


@pytest.mark.parametrize("bad", ["x/results/report", "x/results", "../jobs", "x?y", "a b",
                                 "x%2Fresults"])
def test_a_job_id_with_a_character_no_id_has_is_refused_before_it_is_sent(fake, bad,
                                                                        capsys):
    with Client(fake) as c, pytest.raises(JobNotFound, match="IDs are letters, digits"):
        Job(c, bad).status()
    for cmd in ("status", "dismiss"):
        assert main([cmd, bad, "--server", fake]) == JobNotFound.exit_code
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"mrpca: error: no job {bad}:"), err


def test_a_download_into_a_folder_says_it_is_a_folder(fake, tmp_path):
    with Client(fake) as c, pytest.raises(MRPCAError, match="it is a folder") as e:
        Job(c, JOB).download(tmp_path)
    assert e.value.exit_code == 1 and list(tmp_path.iterdir()) == []


def test_a_download_into_a_missing_folder_is_refused_as_the_writers_refuse_it(fake, tmp_path,
                                                                           capsys):
    assert main(["result", JOB, str(tmp_path / "nodir" / "r.xyz"), "--server", fake]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"mrpca: error: cannot write {tmp_path / 'nodir' / 'r.xyz'}: "
                   f"{tmp_path / 'nodir'}: no such folder"], err


@pytest.mark.timeout(60)  # a wait first would never end
def test_result_wait_refuses_an_output_it_cannot_write_before_waiting(fake, tmp_path,
                                                                      capsys):
    # the fake's jobs run for ever
    out = tmp_path / "missing" / "r.xyz"
    assert main(["result", JOB, str(out), "--wait", "--server", fake]) == 1
    assert "missing" in capsys.readouterr().err


def test_submit_names_the_input_it_cannot_read(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    big = tmp_path / "big.bin"
    big.write_bytes(b"\0" * 64)
    url = "http://127.0.0.1:9"  # refused before anything is sent
    assert main(["submit", str(big), "--server", url]) == UnsupportedFormat.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        f"mrpca: error: {big}: unsupported file format (extension '.bin')"), err
    assert "result" not in err[0], err
    assert main(["submit", "/etc/passwd", "--on-server", "--server", url]) == 4
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0].startswith("mrpca: error: /etc/passwd: unsupported file format (no "
                             "extension)"), err
    assert list(tmp_path.iterdir()) == [big], "nothing is written where the user is"


def test_submit_orient_input_refuses_a_cloud_without_normals_before_sending(tmp_path,
                                                                            capsys):
    src = tmp_path / "flat.xyz"
    src.write_text("0 0 0\n1 0 0\n0 1 0\n" * 20)
    url = "http://127.0.0.1:9"  # refused before anything is sent
    assert main(["submit", str(src), "--orient", "input", "--server", url]) == \
        InvalidParameters.exit_code
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["mrpca: error: orient 'input' keeps the sides of the input's own "
                   "normals, and flat.xyz has none (nx/ny/nz): use orient 'up', "
                   "'viewpoint' or 'mst'"], err
    # as mrpca denoise says it
    assert main(["denoise", str(src), str(tmp_path / "o.xyz"), "--orient", "input"]) == 2
    assert capsys.readouterr().err.strip().splitlines() == err


# -- the report's tile-stages per start ----------------------------------------------------

class _Result:
    def __init__(self, tiles: int, reused: int):
        self.tiles, self.reused = tiles, reused

    def to_dict(self) -> dict:
        return {"src": "/server/path", "dst": "/server/out", "tiles": self.tiles,
                "reused": self.reused}


def _run_job(tmp_path, monkeypatch, job_id: str, fake_denoise, *, meanwhile=None,
             **settings):
    """Run the job once through the JobRunner, its worker replaced by ``fake_denoise``
    (``settings``: of the server); return the job's record once it has finished.
    ``meanwhile(store, runner)`` is called with the job's record at every poll until
    then."""
    import mrpca.service.runner as runner_mod
    from mrpca.service.runner import JobRunner
    from mrpca.service.settings import Settings
    from mrpca.service.store import JobStore

    monkeypatch.setattr(runner_mod, "denoise_file", fake_denoise)
    store = JobStore(tmp_path / "jobs.sqlite")
    runner = JobRunner(store, Settings(data_dir=tmp_path, **settings), client=None)
    try:
        store.requeue(job_id, "resumed")
        runner.submit(job_id)
        deadline = time.monotonic() + 30
        while (job := store.get_job(job_id)).state in ("accepted", "running"):
            assert time.monotonic() < deadline, job
            if meanwhile is not None:
                meanwhile(job, runner)
            time.sleep(0.02)
        return job
    finally:
        runner.close()
        store.close()


def _run(tmp_path, monkeypatch, job_id: str, events: list[tuple[int, int, bool]],
         tiles: int):
    """Run the job once through the JobRunner, its worker replaced by one that reports
    ``events`` (stage, tile, reused); return the job's report."""
    def fake_denoise(src, dst, params, *, progress, cancel, **kw):
        for i, (stage, tile, reused) in enumerate(events):
            progress(i + 1, len(events), {"stage": stage, "tile": tile, "reused": reused,
                                          "rerun": False, "iterations": 2})
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(b"result")
        return _Result(tiles, sum(r for _, _, r in events))

    job = _run_job(tmp_path, monkeypatch, job_id, fake_denoise)
    assert job.state == "successful", job
    return job.report


def _add_xyz_job(store, tmp_path):
    """A job of a one-point XYZ file, added to ``store``; its input's path."""
    from mrpca.service.store import JobRecord

    src = tmp_path / "in.xyz"
    src.write_text("0 0 0\n")
    store.add_job(JobRecord(id=JOB, owner="o", process="mrpca", params={}, options={
        "format": "xyz", "normals": False, "outlier_score": False, "orient": "none"},
        input_ref="in.xyz", input_path=str(src), input_name="in.xyz"))
    return src


def test_tile_stages_by_start_counts_every_stage_of_the_result_once(tmp_path, monkeypatch):
    from mrpca.service.store import JobStore

    store = JobStore(tmp_path / "jobs.sqlite")
    _add_xyz_job(store, tmp_path)
    # start 1 (10 tiles) computed stage 1 of tiles 0-5, then the server was killed;
    # tile 6 finished in the stop and was never recorded
    store.begin(JOB)
    for tile in range(6):
        store.record_stage(JOB, stage=1, tile=tile, reused=False, done=tile + 1, total=20,
                           message="")
    store.close()
    # start 2 reuses what start 1 left (tile 6 too) and computes the rest
    events = [(1, t, t <= 6) for t in range(10)] + [(2, t, False) for t in range(10)]
    report = _run(tmp_path, monkeypatch, JOB, events, tiles=10)
    assert report["tile_stages_by_start"] == {"1": 6, "2": 13}, report
    assert report["tile_stages_unrecorded"] == 1, report
    assert "src" not in report and "dst" not in report

    # start 3, after a restart with another --tile-points (5 tiles): nothing is reused,
    # and start 1's and 2's records of the old tiling count for nothing
    store = JobStore(tmp_path / "jobs.sqlite")
    assert store._update(JOB, ("successful",), state="accepted")  # run it once more
    store.close()
    events = [(k, t, False) for k in (1, 2) for t in range(5)]
    report = _run(tmp_path, monkeypatch, JOB, events, tiles=5)
    assert report["tile_stages_by_start"] == {"3": 10}, report
    assert report["tile_stages_unrecorded"] == 0


# -- failures in the caller's words ------------------------------------------------------

def _uploaded_job(tmp_path, name: str = "scan.ply"):
    """A job of an upload the caller named ``name``: it runs from its own link,
    ``jobs/<id>/input.ply``."""
    from mrpca.service.store import JobRecord, JobStore

    folder = tmp_path / "jobs" / JOB
    folder.mkdir(parents=True)
    (folder / "input.ply").write_text("ply\n")
    store = JobStore(tmp_path / "jobs.sqlite")
    store.add_job(JobRecord(id=JOB, owner="o", process="mrpca", params={}, options={
        "format": "ply", "normals": False, "outlier_score": False, "orient": "none"},
        input_ref="/uploads/u", input_path=str(folder / "input.ply"), input_name=name))
    store.close()
    return folder


def test_an_input_named_like_the_result_keeps_its_name_in_messages():
    # found by review: 'result.xyz' uploaded became "the result" in its job's messages
    from pathlib import Path

    from mrpca.service.runner import _callers_words

    job = Path("/data/jobs/1")
    said = _callers_words(f"{job}/input.xyz: 1 comment line of input.xyz not kept in "
                          f"result.xyz", job / "input.xyz", "result.xyz", job / "result.xyz")
    assert said == "result.xyz: 1 comment line of result.xyz not kept in the result"


def test_a_failure_names_the_uploaded_file_wherever_the_message_names_it(tmp_path,
                                                                         monkeypatch):
    from mrpca.core.errors import InvalidInput

    folder = _uploaded_job(tmp_path)

    def fake_denoise(src, dst, params, **kw):
        (folder / "work").mkdir()
        raise InvalidInput(f"the normals of input.ply cannot be oriented: {src} has 3 "
                           f"sheets; {dst.name} was not written")

    job = _run_job(tmp_path, monkeypatch, JOB, fake_denoise)
    assert job.state == "failed", job
    assert job.error == ("the normals of scan.ply cannot be oriented: scan.ply has 3 "
                         "sheets; the result was not written"), job.error
    assert not folder.exists(), "a failed job's folder is kept, empty"


def test_a_busy_work_folder_fails_the_job_without_the_servers_paths(tmp_path, monkeypatch,
                                                                   caplog):
    from mrpca.worker import RunBusy

    folder = _uploaded_job(tmp_path)

    def fake_denoise(src, dst, params, *, work_dir, **kw):
        raise RunBusy(f"another run of the same input and parameters is using {work_dir}: "
                      f"wait for it to finish, or give another work directory (work_dir, "
                      f"--work-dir)")

    with caplog.at_level("WARNING", logger="mrpca.service"):
        job = _run_job(tmp_path, monkeypatch, JOB, fake_denoise)
    assert job.state == "failed", job
    assert str(tmp_path) not in job.error, job.error
    assert "one server per data directory" in job.error, job.error
    assert str(folder / "work") in caplog.text, "the log names the folder"
    assert folder.is_dir(), "another process's files are not the job's to remove"


def test_progress_follows_the_tile_stages_of_a_restart_with_another_tiling(tmp_path):
    from mrpca.service.store import JobRecord, JobStore

    store = JobStore(tmp_path / "jobs.sqlite")
    store.add_job(JobRecord(id=JOB, owner="o", process="mrpca", params={}, options={},
                            input_ref="a.laz", input_path="a.laz", input_name="a.laz"))
    store.begin(JOB)
    store.record_stage(JOB, stage=1, tile=11, reused=False, done=12, total=20,
                       message="iteration 1 of 2: 12/20 tile-stages")
    assert store.get_job(JOB).progress == 60
    store.requeue(JOB, "resumed after a server restart")
    store.begin(JOB)  # with --tile-points halved: 10 tiles, none reused
    store.record_stage(JOB, stage=1, tile=0, reused=False, done=1, total=10,
                       message="iteration 1 of 2: 1/10 tile-stages")
    job = store.get_job(JOB)
    store.close()
    assert (job.progress, job.stages_done, job.stages_total) == (10, 1, 10), job


def _running_xyz_job(tmp_path):
    """A job of a one-point XYZ file in the store, begun (as a restart finds it); its
    input's path."""
    from mrpca.service.store import JobStore

    store = JobStore(tmp_path / "jobs.sqlite")
    src = _add_xyz_job(store, tmp_path)
    store.begin(JOB)
    store.close()
    return src


def test_a_job_failed_by_an_internal_error_leaves_no_work_files(tmp_path, monkeypatch):
    """Found by review: a job failed by anything but an mrpca error (a full disk here)
    kept its work folder, about 190 bytes a point, until it was dismissed."""
    src = _running_xyz_job(tmp_path)
    seen = []

    def disk_full(src, dst, params, *, work_dir, **kw):
        (work_dir / "run").mkdir(parents=True)
        (work_dir / "run" / "t00000.bin").write_bytes(b"shard")
        seen.append(work_dir)
        raise OSError(28, "No space left on device")

    job = _run_job(tmp_path, monkeypatch, JOB, disk_full)
    assert job.state == "failed" and "No space left on device" in job.message, job
    assert seen and not seen[0].exists(), list(seen[0].rglob("*"))
    assert src.exists()                     # the caller's input is not the job's to remove


def test_a_job_keeps_its_warnings_while_another_thread_reads_a_text_file(tmp_path):
    """Found by review: the text reader (and the LAS extra-bytes survey) silenced numpy
    with warnings.catch_warnings, which swaps the process's filters and showwarning, so
    a job's warnings raised meanwhile in another thread were lost (1251 of 2000 came
    through beside a CSV read, none missing alone)."""
    import threading
    import warnings

    from mrpca.core.errors import MRPCAWarning
    from mrpca.core.io import open_reader
    from mrpca.service.runner import collected_warnings

    src = tmp_path / "in.csv"
    src.write_text("x,y,z,intensity,label\n" + "".join(
        f"{i * 1e-3},{i % 7},{i % 3},{i},{'ab'[i % 2]}\n" for i in range(5000)))
    stop = threading.Event()

    def read_again_and_again():
        while not stop.is_set():
            with open_reader(src) as r:
                for _ in r.iter_chunks(500):
                    pass

    def job() -> int:
        with collected_warnings() as said:
            for i in range(1000):
                warnings.warn(f"values clipped ({i})", MRPCAWarning, stacklevel=1)
                time.sleep(0.0005)
        return len(said)

    assert job() == 1000                    # alone (and the routing installed)
    reader = threading.Thread(target=read_again_and_again)
    reader.start()
    try:
        got = job()
    finally:
        stop.set()
        reader.join()
    assert got == 1000


def test_a_client_that_lost_its_scheduler_is_connected_again_and_not_blamed_on_workers(
        tmp_path):
    """Found by a user test: after its scheduler was killed and restarted, the server's
    client stayed closed: /healthz said ok with 0 workers and every job failed with
    "the workers run other mrpca code" (an AttributeError of the closed client). The
    check of the workers names a closed client as such; the service connects again."""
    from distributed import Client, LocalCluster
    from mrpca.service.app import Service
    from mrpca.service.settings import Settings
    from mrpca.worker import ClusterUnavailable
    from mrpca.worker.cluster import check_workers
    from mrpca.worker.graph import DaskRunner

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                      host="127.0.0.1", dashboard_address=None) as cluster:
        lost = Client(cluster.scheduler_address, set_as_default=False)
        lost.close()
        with pytest.raises(ClusterUnavailable, match="the Dask client is closed, not "
                                                     "connected to its scheduler"):
            check_workers(DaskRunner(lost), tmp_path)
        svc = Service(settings=Settings(data_dir=tmp_path, scheduler=cluster.scheduler_address),
                      auth=None, client=lost)
        try:
            again = svc.live_client()
            assert again is not lost and again.status == "running"
            assert svc.live_client() is again            # a live one is kept
            assert len(again.scheduler_info()["workers"]) == 1
        finally:
            svc._stack.close()


def _lost_then(tries: int, *, transient: bool = True):
    """A fake worker that loses its cluster on its first ``tries`` calls (after one
    tile-stage on the first), then finishes; the calls it saw."""
    from mrpca.worker import ClusterUnavailable
    from mrpca.worker.graph import KEPT

    calls = []

    def denoise(src, dst, params, *, progress, **kw):
        calls.append(time.monotonic())
        if len(calls) == 1:
            progress(1, 4, {"stage": 1, "tile": 0, "reused": False, "rerun": False})
        if len(calls) <= tries:
            raise ClusterUnavailable("the connection to the Dask scheduler was lost "
                                     "during the run" + KEPT, transient=transient)
        progress(1, 4, {"stage": 1, "tile": 0, "reused": len(calls) > 1, "rerun": False})
        dst.parent.mkdir(parents=True, exist_ok=True)
        dst.write_bytes(b"result")
        return _Result(1, 1)

    return denoise, calls


def test_a_job_waits_out_a_lost_scheduler_with_growing_waits_and_then_finishes(
        tmp_path, monkeypatch):
    """A scheduler given by address that restarts (or loses its connection) fails no job:
    the job waits, saying so in its status, and tries again, 1 s then 2 s later, and
    resumes; it used to fail at once, its finished tile-stages removed with it."""
    _running_xyz_job(tmp_path)
    denoise, calls = _lost_then(2)
    said = set()
    job = _run_job(tmp_path, monkeypatch, JOB, denoise, scheduler="tcp://127.0.0.1:1",
                   meanwhile=lambda j, _: said.add(j.message))
    assert job.state == "successful", job
    assert len(calls) == 3
    gaps = np.diff(calls)
    assert 0.9 < gaps[0] < 1.9 and 1.9 < gaps[1] < 2.9, gaps
    waiting = sorted(m for m in said if m.startswith("waiting for the Dask cluster"))
    assert waiting and all("the connection to the Dask scheduler was lost during the run"
                           in m and "resumes at its finished tile-stages" in m
                           and "kept in the work directory" not in m for m in waiting), said


@pytest.mark.parametrize("why, settings, transient", [
    ("no scheduler given: the embedded cluster is the server's own", {}, True),
    ("the workers run other code: waiting does not mend it",
     {"scheduler": "tcp://127.0.0.1:1"}, False),
    ("told not to wait", {"scheduler": "tcp://127.0.0.1:1", "scheduler_wait": 0}, True),
])
def test_a_lost_cluster_fails_the_job_at_once_where_waiting_cannot_help(
        tmp_path, monkeypatch, why, settings, transient):
    _running_xyz_job(tmp_path)
    denoise, calls = _lost_then(1, transient=transient)
    job = _run_job(tmp_path, monkeypatch, JOB, denoise, **settings)
    assert job.state == "failed" and len(calls) == 1, (why, job)
    assert job.message == "failed: the connection to the Dask scheduler was lost during the run"


def test_a_job_that_waits_too_long_for_its_cluster_fails_saying_how_long(
        tmp_path, monkeypatch):
    _running_xyz_job(tmp_path)
    denoise, calls = _lost_then(99)
    job = _run_job(tmp_path, monkeypatch, JOB, denoise, scheduler="tcp://127.0.0.1:1",
                   scheduler_wait=2.5)
    assert job.state == "failed", job
    assert len(calls) == 3, calls  # at 0, 1 s and 3 s: the last wait cut to what is left
    assert re.fullmatch(r"failed: the connection to the Dask scheduler was lost during the "
                        r"run \(waited [23] s for the cluster to answer again\)",
                        job.message), job.message
    assert not (tmp_path / "jobs" / JOB / "work").exists(), "a failed job keeps no work"


def test_a_job_dismissed_while_it_waits_for_its_cluster_stops_at_once(tmp_path,
                                                                      monkeypatch):
    _running_xyz_job(tmp_path)
    denoise, calls = _lost_then(99)
    t0 = time.monotonic()

    def dismiss_while_waiting(job, runner):
        if job.message.startswith("waiting for the Dask cluster"):
            runner.dismiss(JOB)

    job = _run_job(tmp_path, monkeypatch, JOB, denoise, scheduler="tcp://127.0.0.1:1",
                   meanwhile=dismiss_while_waiting)
    assert job.state == "dismissed" and len(calls) == 1, job
    assert time.monotonic() - t0 < 0.9, "the wait went on after the dismissal"


def test_a_client_connecting_again_to_its_scheduler_is_a_loss_to_wait_out(tmp_path):
    """Found by review: a client trying to get its lost scheduler back passed the check of
    the workers, whose client.run failed with "ConnectionPool is closed" once it gave up:
    an internal error that failed the job rather than a loss the job waits out."""
    from mrpca.worker import ClusterUnavailable
    from mrpca.worker.cluster import check_workers
    from mrpca.worker.graph import DaskRunner

    class Reconnecting:
        status = "connecting"

    with pytest.raises(ClusterUnavailable, match="connecting to its scheduler again") as got:
        check_workers(DaskRunner(Reconnecting()), tmp_path)
    assert got.value.transient

    class Gone:
        status = "running"

        def scheduler_info(self):
            return {"workers": {}}

        def run(self, *a, **kw):
            raise RuntimeError("ConnectionPool is closed")

    with pytest.raises(ClusterUnavailable, match="lost while the workers were checked "
                                                 r"\(RuntimeError: ConnectionPool") as got:
        check_workers(DaskRunner(Gone()), tmp_path)
    assert got.value.transient


def test_a_lost_scheduler_is_tried_again_with_growing_waits_not_at_every_call(
        tmp_path, monkeypatch):
    """Every /healthz poll and every job tried to connect again, each holding the others
    up for up to the connect timeout while the scheduler was down; now a failed try makes
    the calls of the next 1 s (then 2, 4, ... 30 s) fail at once."""
    import mrpca.worker.cluster as cluster_mod
    from distributed import Client, LocalCluster
    from mrpca.service.app import Service
    from mrpca.service.settings import Settings
    from mrpca.worker import ClusterUnavailable

    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp://",
                      host="127.0.0.1", dashboard_address=None) as cluster:
        lost = Client(cluster.scheduler_address, set_as_default=False)
        lost.close()
        tries = []
        real_probe = cluster_mod.probe_scheduler

        def probe(address, timeout=None):
            tries.append(time.monotonic())
            if len(tries) <= 2:
                raise ClusterUnavailable(f"cannot reach the Dask scheduler at {address}: "
                                         f"refused", transient=True)
            return real_probe(address, timeout)

        monkeypatch.setattr(cluster_mod, "probe_scheduler", probe)
        svc = Service(settings=Settings(data_dir=tmp_path, scheduler=cluster.scheduler_address),
                      auth=None, client=lost)
        try:
            with pytest.raises(ClusterUnavailable, match="refused$"):
                svc.live_client()
            with pytest.raises(ClusterUnavailable, match=r"refused; the next try to connect "
                                                         r"is in 1 s$") as held:
                svc.live_client()
            assert held.value.transient and len(tries) == 1
            time.sleep(1.05)
            with pytest.raises(ClusterUnavailable, match="refused$"):
                svc.live_client()                           # the second try, after 1 s
            with pytest.raises(ClusterUnavailable, match="the next try to connect is in 2 s"):
                svc.live_client()
            assert len(tries) == 2
            time.sleep(2.05)
            again = svc.live_client()                       # the scheduler answers again
            assert again.status == "running" and len(tries) == 3
            assert svc.live_client() is again and svc._backoff is None
        finally:
            svc._stack.close()


def test_an_upload_deleted_while_its_job_is_made_is_not_found_and_leaves_no_folder(tmp_path):
    from mrpca.service.errors import UploadNotFound
    from mrpca.service.jobs import _own_link

    folder = tmp_path / "jobs" / "j1"
    folder.mkdir(parents=True)
    with pytest.raises(UploadNotFound, match="no upload u1: it was deleted while the job"):
        _own_link(tmp_path / "uploads" / "u1.laz", folder, ".LAZ", "u1")
    assert not folder.exists()
    (tmp_path / "up.laz").write_bytes(b"points")
    folder.mkdir()
    got = _own_link(tmp_path / "up.laz", folder, ".LAZ", "u2")
    assert got == folder / "input.laz" and got.read_bytes() == b"points"


def test_a_failed_job_does_not_say_its_stages_are_kept_for_a_rerun(tmp_path, monkeypatch):
    """Found by review: a job failed by a lost scheduler said "the finished tile-stages
    are kept in the work directory: run the same job again to resume", and the runner
    removed them with the failed job."""
    from mrpca.worker import ClusterUnavailable
    from mrpca.worker.graph import KEPT

    _running_xyz_job(tmp_path)

    def scheduler_lost(src, dst, params, **kw):
        raise ClusterUnavailable("the connection to the Dask scheduler was lost during the "
                                 "run" + KEPT)

    job = _run_job(tmp_path, monkeypatch, JOB, scheduler_lost)
    assert job.state == "failed", job
    assert job.message.endswith("the connection to the Dask scheduler was lost during the "
                                "run"), job.message
