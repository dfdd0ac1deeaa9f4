"""What a run leaves on the caller's cluster: nothing. A cancelled run has no task still
executing (nor writing into the work directory) when Cancelled reaches the caller; a
finished or cancelled run leaves no task on the scheduler without a garbage collection;
the driver waits on the caller's own client even when it is not the process's default
one; and the embedded cluster never tries the fixed dashboard port."""

from __future__ import annotations

import contextlib
import gc
import logging
import socket
import subprocess
import sys
import threading
import time
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from distributed import Client, LocalCluster
from mrpca.core import Params, denoise, synthetic
from mrpca.worker import Cancelled, denoise_file, denoise_tiled, local_client
from mrpca.worker.stages import PrepareSpec, prepare_tile
from mrpca.worker.storage import TILE_DTYPE, RunDir, save_raw

PARAMS = Params(k=16, iterations=3)


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0",
                      silence_logs=logging.ERROR) as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster):
    """The caller's client, deliberately not the process's default one."""
    with Client(cluster, set_as_default=False) as c:
        yield c


@contextlib.contextmanager
def no_gc():
    """No automatic garbage collection: what a run leaves in reference cycles stays."""
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


def scheduler_tasks(client, settle_s: float = 5.0) -> int:
    """Tasks the scheduler holds, once the client's releases have arrived (they are
    asynchronous messages: a count that stays above 0 is a leak)."""
    deadline = time.monotonic() + settle_s
    while True:
        n = client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks))
        if n == 0 or time.monotonic() > deadline:
            return n
        time.sleep(0.1)


def held_by_workers(client) -> list[str]:
    """Keys of mrpca tasks any worker still holds, in any state (a task cancelled while
    executing stays until its function returns)."""
    def keys(dask_worker):
        return [str(k) for k in dask_worker.state.tasks if str(k).startswith("mrpca-")]
    return [k for v in client.run(keys).values() for k in v]


def files_under(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@cache
def sheet(n: int = 120_000):
    return synthetic.two_planes(n, 120.0, noise=0.01, seed=5).points


def test_cancel_returns_once_running_tasks_ended_and_nothing_is_written_after(
        client, tmp_path, caplog):
    cancel = threading.Event()

    def stop_in_stage_two(done, total, info):
        if info["stage"] == 2 and not cancel.is_set():
            cancel.set()

    caplog.set_level(logging.INFO, logger="mrpca.worker")
    with no_gc():
        with pytest.raises(Cancelled, match="resume"):
            denoise_tiled(sheet(), PARAMS, client, tile_points=20_000, work_dir=tmp_path,
                          progress=stop_in_stage_two, cancel=cancel)
        before = files_under(tmp_path)
        left_on_workers = held_by_workers(client)
        left_on_scheduler = scheduler_tasks(client)
    assert not left_on_workers, f"tasks still on the workers after Cancelled: {left_on_workers}"
    assert left_on_scheduler == 0
    time.sleep(3.0)  # several times as long as any one task here takes
    assert files_under(tmp_path) == before, "files appeared after Cancelled"
    waited = [r.getMessage() for r in caplog.records if "still executing" in r.getMessage()]
    assert waited, "no task was executing when the run was cancelled: the test proves nothing"


def test_a_task_never_recreates_a_removed_work_directory(tmp_path):
    run = RunDir(tmp_path / "run")
    recs = np.zeros(500, TILE_DTYPE)
    recs["id"] = np.arange(500)
    recs["xyz"] = synthetic.cube(500, seed=1).points
    save_raw(run.tile(0), recs)
    spec = PrepareSpec(root=str(run.root), tile=0, k=8, eps=1e-12,
                       cloud=(-9.0, -9.0, -9.0, 9.0, 9.0, 9.0))
    with pytest.raises(FileNotFoundError):
        prepare_tile(spec)  # the driver had not made the stage's folder: the caller left
    assert not run.stage_dir(0).exists()


def test_no_task_stays_on_the_scheduler_after_a_file_run(client, tmp_path):
    src = tmp_path / "sheet.xyz"
    np.savetxt(src, sheet(30_000))
    with no_gc():
        got = denoise_file(src, tmp_path / "out.xyz", Params(k=10, iterations=2),
                           client=client, tile_points=8_000)
        assert got.tiles >= 3
        assert scheduler_tasks(client) == 0, "the run's futures outlived it"


def test_the_driver_waits_on_its_own_client_not_the_default_one(cluster, client):
    pts = sheet(24_000)
    with Client(cluster) as other:  # the process's default client, then gone
        assert other.submit(sum, [1, 2]).result() == 3
    got = denoise_tiled(pts, Params(k=12, iterations=2), client, tile_points=6_000)
    ref = denoise(pts, Params(k=12, iterations=2))
    assert got.tiles >= 4
    np.testing.assert_array_equal(got.positions, ref.positions)


def test_embedded_cluster_listens_on_localhost_and_never_tries_port_8787(tmp_path):
    with contextlib.ExitStack() as stack:
        holder = socket.socket()
        stack.callback(holder.close)
        with contextlib.suppress(OSError):  # in use already: the case this test is about
            holder.bind(("127.0.0.1", 8787))
            holder.listen()
        with local_client(1) as c:
            http = c.run_on_scheduler(
                lambda dask_scheduler: (dask_scheduler.http_server.address,
                                        dask_scheduler.http_server.port))
            addresses = [c.scheduler.address, *c.scheduler_info()["workers"]]
        assert http[0] == "127.0.0.1" and http[1] != 8787, http
        assert all(a.startswith("tcp://127.0.0.1:") for a in addresses), addresses

        src = tmp_path / "two.xyz"
        np.savetxt(src, sheet(6_000))
        out = subprocess.run(
            [sys.executable, "-m", "mrpca.service.cli", "denoise", str(src),
             str(tmp_path / "out.xyz"), "--tile-points", "3500", "--workers", "2",
             "--k", "10", "--iterations", "1"],
            capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert "2 tiles" in out.stdout, out.stdout
    text = out.stdout + out.stderr
    assert "already in use" not in text and "Port 8787" not in text, text
