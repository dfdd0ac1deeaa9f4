"""A tiled run survives what a cluster does to it: a worker process killed in the middle
of the graph, a run cancelled and resumed from its work directory. Either way the result
is the undisturbed one."""

from __future__ import annotations

import os
import re
import signal
import threading
import time
from functools import cache

import numpy as np
import pytest
from mrpca.core import Params, denoise, synthetic
from mrpca.worker import Cancelled, denoise_tiled, local_client

PARAMS = Params(k=16, iterations=3)
TILE = 2_000


@pytest.fixture(scope="module")
def client():
    with local_client(2) as c:
        yield c


@cache
def planes():
    pts = synthetic.two_planes(20_000, 120.0, noise=0.01, seed=3).points
    return pts, denoise(pts, PARAMS)


def assert_same(got, ref) -> None:
    np.testing.assert_array_equal(got.positions, ref.positions)
    assert np.abs((got.normals * ref.normals).sum(axis=1)).min() >= 1 - 1e-12
    np.testing.assert_array_equal(got.outlier_score, ref.outlier_score)


def test_worker_killed_while_the_graph_runs_does_not_change_the_result(client):
    pts, ref = planes()
    killed = []

    def kill_a_busy_worker(done, total, info):
        if killed or done < 4:
            return
        pids = client.run(os.getpid)
        busy = [a for a, keys in client.processing().items() if keys and a in pids]
        if busy:
            os.kill(pids[busy[0]], signal.SIGKILL)
            killed.append(busy[0])

    got = denoise_tiled(pts, PARAMS, client, tile_points=TILE, progress=kill_a_busy_worker)
    assert killed, "no worker was busy to be killed"
    assert got.tiles >= 9
    assert_same(got, ref)


@pytest.mark.parametrize("stop_after", [4, 12], ids=["in-stage-1", "in-stage-2"])
def test_cancelled_run_resumes_from_its_work_directory(client, tmp_path, stop_after):
    # 10 tiles: after 4 tile-stages the first stage is unfinished (no stage recorded
    # done), after 12 the second; either way what was finished is not computed again
    pts, ref = planes()
    cancel = threading.Event()
    when = []

    def stop(done, total, info):
        if done >= stop_after and not cancel.is_set():
            cancel.set()
            when.append(time.monotonic())

    with pytest.raises(Cancelled, match="resume"):
        denoise_tiled(pts, PARAMS, client, tile_points=TILE, work_dir=tmp_path,
                      progress=stop, cancel=cancel)
    assert time.monotonic() - when[0] < 5.0, "cancel was not prompt"
    seen = []
    got = denoise_tiled(pts, PARAMS, client, tile_points=TILE, work_dir=tmp_path,
                        progress=lambda done, total, info: seen.append(info))
    reused = [i for i in seen if i["reused"]]
    assert len(reused) >= stop_after and got.reused == len(reused)
    if stop_after < got.tiles:
        assert {i["stage"] for i in reused} == {1}
    stages = PARAMS.iterations + got.params.spread_iterations  # then the spreading moves
    assert len(reused) < got.tiles * stages, "nothing was left to compute"
    assert {(i["tile"], i["stage"]) for i in seen} == {
        (t, k) for t in range(got.tiles) for k in range(1, stages + 1)}
    assert_same(got, ref)
    assert list(tmp_path.iterdir()) == [], "a finished run leaves its work files behind"


def test_a_work_directory_of_other_code_is_not_resumed(client, tmp_path, monkeypatch):
    # a run cancelled under one version of mrpca and started again under another would
    # otherwise pick up the first version's frame (its K) and stage files
    from mrpca.worker import storage

    pts, ref = planes()
    cancel = threading.Event()

    def stop_after_six(done, total, info):
        if done >= 6:
            cancel.set()

    with pytest.raises(Cancelled, match="resume"):
        denoise_tiled(pts, PARAMS, client, tile_points=TILE, work_dir=tmp_path,
                      progress=stop_after_six, cancel=cancel)
    # another version's run key (its code version is part of it; the workers' own code
    # must stay this process's, or the run is refused: the test below)
    monkeypatch.setattr(storage, "LAYOUT_VERSION", storage.LAYOUT_VERSION + 1000)
    seen = []
    got = denoise_tiled(pts, PARAMS, client, tile_points=TILE, work_dir=tmp_path,
                        progress=lambda done, total, info: seen.append(info))
    assert not any(i["reused"] for i in seen), "files of another code version were reused"
    assert_same(got, ref)


@pytest.mark.parametrize("differs", ["code", "numba", "numba version", "libraries",
                                     "no probe"])
def test_workers_that_would_compute_otherwise_are_refused_before_the_work(
        client, tmp_path, monkeypatch, differs):
    """Found by review: a worker running other mrpca code, or the numpy kernels where
    this process runs numba's (they agree only to rounding), would give tiles of
    another result, silently. The run is refused, naming the workers."""
    from mrpca.core import rpca
    from mrpca.worker import ClusterUnavailable, storage

    if differs == "code":
        monkeypatch.setattr(storage, "code_version", lambda: "another version")
        match = "run other mrpca code than this process .* install this mrpca on every worker"
    elif differs == "libraries":
        monkeypatch.setattr(storage, "library_versions",
                            lambda: {"numpy": "1.0", "scipy": "1.0"})
        match = r"run numpy [^,]+, scipy .* and this process numpy 1.0, scipy 1.0"
    elif differs == "no probe":
        # a worker of an older mrpca cannot unpickle the probe: what Client.run raises
        def old_workers(*args, **kwargs):
            raise AttributeError("Can't get attribute '_probe' on <module "
                                 "'mrpca.worker.cluster'>")
        monkeypatch.setattr(client, "run", old_workers)
        match = "could not run this mrpca's check of them .* install this mrpca"
    elif differs == "numba version":
        if not rpca.numba_available():
            pytest.skip("the workers have no numba to differ from")
        monkeypatch.setattr(rpca, "numba_version", lambda: "0.1.0")
        match = r"run numba [0-9.]+, and this process numba 0.1.0: .* install numba 0.1.0"
    else:
        if not rpca.numba_available():
            pytest.skip("the workers have no numba to differ from")
        monkeypatch.setattr(rpca, "numba_available", lambda: False)
        match = "have numba, which this process lacks"
    pts, _ = planes()
    with pytest.raises(ClusterUnavailable, match=match):
        denoise_tiled(pts, PARAMS, client, tile_points=TILE, work_dir=tmp_path)
    # before the input is read into tiles, which on a huge file takes long
    written = [p.name for p in tmp_path.rglob("*") if p.is_file() and p.name != "lock"]
    assert not written, written
    # engine='numpy' runs the same kernels whatever is installed
    if differs.startswith("numba"):
        got = denoise_tiled(pts[:4000], PARAMS.replace(engine="numpy"), client,
                            tile_points=TILE, work_dir=tmp_path)
        assert got.tiles >= 2


def test_a_relative_work_directory_is_the_callers_not_each_workers(client, tmp_path,
                                                                   monkeypatch):
    """Found by a user test: a relative work_dir, resolved by each worker against its own
    working directory, was refused as "not visible to the workers" once the input was
    read. It is the caller's folder, as a path given anywhere else."""
    pts, _ = planes()
    monkeypatch.chdir(tmp_path)                 # the workers started elsewhere
    got = denoise_tiled(pts[:4000], PARAMS, client, tile_points=TILE, work_dir="wd",
                        keep_work=True)
    assert got.tiles >= 2 and any((tmp_path / "wd").rglob("manifest.json"))


def test_a_worker_that_joins_after_the_check_and_computes_otherwise_is_refused(
        client, tmp_path, monkeypatch):
    """Found by a user test: a worker of other code that joined the cluster after the
    run's check of its workers (an adaptive cluster, a restarted node) computed tiles,
    and the run exited 0 with a quarter of its points moved. Every task checks the run's
    code version and numba against its worker's before it writes anything: here the
    run's is made to differ after the check, as a late worker's would."""
    from mrpca.worker import ClusterUnavailable, graph

    monkeypatch.setattr(graph, "computes_as", lambda engine: "another version numba -")
    pts, _ = planes()
    with pytest.raises(ClusterUnavailable, match=r"Dask worker tcp://127\.0\.0\.1:\d+, which "
                                                 r"joined the cluster after the run's check"):
        denoise_tiled(pts[:4000], PARAMS, client, tile_points=TILE, work_dir=tmp_path)
    written = [p.name for p in tmp_path.rglob("stages/**/*") if p.is_file()]
    assert not written, written               # the tile shards only: no task wrote a file


@pytest.mark.parametrize("kept", [True, False], ids=["work-dir", "no-work-dir"])
def test_a_scheduler_lost_in_the_run_is_one_error_that_says_what_is_kept(kept):
    """Found by a user test: the scheduler killed in the middle of a run reached the CLI
    as an 'unexpected FutureCancelledError' (exit 1) after two logged tracebacks, and an
    out-of-memory worker's message said the stages were kept where no work directory
    kept them. The run's own collection of a task (``_Driver._collect``), given what
    distributed's client raises then: ClusterUnavailable (exit 6), saying what is kept."""
    from concurrent.futures import Future

    from distributed.client import FutureCancelledError
    from mrpca.worker import ClusterUnavailable
    from mrpca.worker.graph import DaskRunner, _Driver

    class Runner:
        lost, cancelled = staticmethod(DaskRunner.lost), staticmethod(DaskRunner.cancelled)

        def release(self, futures):
            pass

    future = Future()
    future.set_exception(FutureCancelledError("mrpca-1-s2-t0", "scheduler-connection-lost"))
    driver = _Driver(run=None, n_tiles=1, n_points=1, params=PARAMS, lam=0.0, eps=0.0,
                     runner=Runner(), progress=None, cancel=None, halo_init=None, cloud=(),
                     axes=(0, 1, 2), kept=kept)
    driver.inflight[future] = 0
    said = ("the finished tile-stages are kept in the work directory: run the same job "
            "again to resume") if kept else "nothing is kept (no work directory"
    with pytest.raises(ClusterUnavailable, match="^the connection to the Dask scheduler "
                                                 "was lost during the run; " + re.escape(said)):
        driver._collect(future)
