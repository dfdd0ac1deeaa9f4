"""A server killed in the middle of a job picks it up again when it restarts: the job
finishes `successful` with the same result as an undisturbed run, and the tile-stages
finished before the kill are reused, not recomputed. A job whose input is gone by then
fails with that reason. A Dask cluster killed and started again under a running job
(the server's scheduler given by address) is waited out, and the job resumes."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest
from conftest import shared_file
from mrpca.core.synthetic import two_planes
from test_service_serve import DaskCluster, Server, execute, upload, wait_job

TILE_POINTS = 5000
ITERATIONS = 4
PARAMS = dict(k=10, iterations=ITERATIONS)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    c = DaskCluster(tmp_path_factory.mktemp("dask"), n=2)
    yield c
    c.close()


def start(cluster, data_dir, *args, env: dict[str, str] | None = None) -> Server:
    return Server(data_dir, "--scheduler", cluster.address, "--tile-points", str(TILE_POINTS),
                  *args, env=env)


def run_until(http, job_id: str, progress: int, timeout: float = 120) -> dict:
    """Wait until the job is running with at least ``progress`` percent done."""
    deadline = time.monotonic() + timeout
    while True:
        info = http.get(f"/jobs/{job_id}").json()
        assert info["status"] in ("accepted", "running"), info
        if info["status"] == "running" and info["progress"] >= progress:
            return info
        assert time.monotonic() < deadline, info
        time.sleep(0.05)


def test_server_killed_in_the_middle_of_a_job_finishes_it_after_a_restart(cluster,
                                                                          tmp_path):
    data = tmp_path / "data"
    srv = start(cluster, data)
    try:
        with srv.http() as h:
            href = upload(h, shared_file("las/autzen_trim.laz")).json()["href"]
            job_id = execute(h, href, **PARAMS).json()["jobID"]
            before = run_until(h, job_id, progress=30)
    finally:
        srv.kill()
    assert before["progress"] < 100, "the job finished before the kill: make it slower"
    done_before = int(before["message"].split(": ")[1].split("/")[0])

    srv = start(cluster, data)
    try:
        with srv.http() as h:
            info = wait_job(h, job_id)
            assert info["status"] == "successful", info
            resumed = h.get(f"/jobs/{job_id}/results")
            assert resumed.status_code == 200
            report = h.get(f"/jobs/{job_id}/results/report").json()

            # the same job, undisturbed, on the same server
            again = execute(h, href, **PARAMS).json()["jobID"]
            assert wait_job(h, again)["status"] == "successful"
            undisturbed = h.get(f"/jobs/{again}/results")
    finally:
        srv.stop()
    assert resumed.content == undisturbed.content, "the resumed job's result differs"
    # the outer iterations, then the default's spreading moves and bilateral passes, a
    # stage each
    total = report["tiles"] * (ITERATIONS + report["params"]["spread_iterations"]
                               + report["params"]["bilateral_passes"])
    assert report["tiles"] >= 4
    assert report["reused"] >= done_before > 0, (report["reused"], done_before)
    by_start = report["tile_stages_by_start"]
    assert by_start["2"] == total - report["reused"], \
        f"tile-stages finished before the kill were computed again: {by_start}"
    assert int(by_start["1"]) >= done_before
    assert sorted(p.name for p in (data / "jobs" / job_id).iterdir()) == ["result.laz"], \
        "a finished job keeps only its result"


def test_a_job_whose_input_is_gone_fails_with_that_reason(cluster, tmp_path):
    root = tmp_path / "root"
    root.mkdir()
    shutil.copy(shared_file("las/autzen_trim.laz"), root / "area.laz")
    data = tmp_path / "data"
    srv = start(cluster, data, "--data-root", str(root))
    try:
        with srv.http() as h:
            job_id = execute(h, "area.laz", **PARAMS).json()["jobID"]
            run_until(h, job_id, progress=5)
    finally:
        srv.kill()
    (root / "area.laz").unlink()
    srv = start(cluster, data, "--data-root", str(root))
    try:
        with srv.http() as h:
            info = wait_job(h, job_id)
    finally:
        srv.stop()
    assert info["status"] == "failed", info
    assert "the input area.laz is gone" in info["message"], info


def test_a_job_waits_out_a_restart_of_its_dask_cluster_and_resumes(tmp_path):
    """Before, a job whose scheduler was lost failed at once, its finished tile-stages
    removed with it, and so did every job started until the scheduler was back."""
    src = tmp_path / "planes.xyz"
    np.savetxt(src, two_planes(40_000, noise=0.01, seed=3).points)
    params = dict(k=10, iterations=3, spread_iterations=0, bilateral_passes=0)
    cluster = DaskCluster(tmp_path, n=2)
    try:
        # MRPCA_CONNECT_TIMEOUT: the client gives its scheduler up after 3 s, not 10
        srv = start(cluster, tmp_path / "data", env={"MRPCA_CONNECT_TIMEOUT": "3"})
    except BaseException:
        cluster.close()
        raise
    try:
        with srv.http() as h:
            href = upload(h, src).json()["href"]
            job_id = execute(h, href, **params).json()["jobID"]
            before = run_until(h, job_id, progress=10)
            cluster.kill()
            assert before["progress"] < 100, "the job finished before the kill: make it slower"
            deadline = time.monotonic() + 60
            while not (info := h.get(f"/jobs/{job_id}").json())["message"].startswith(
                    "waiting for the Dask cluster"):
                assert info["status"] == "running" and time.monotonic() < deadline, info
                time.sleep(0.1)
            while (health := h.get("/healthz")).status_code != 503:
                assert time.monotonic() < deadline, health.text
                time.sleep(0.1)
            assert "Dask" in health.json()["detail"], health.text
            cluster.start()
            info = wait_job(h, job_id)
            assert info["status"] == "successful", info
            resumed = h.get(f"/jobs/{job_id}/results").content
            report = h.get(f"/jobs/{job_id}/results/report").json()
            again = execute(h, href, **params).json()["jobID"]
            assert wait_job(h, again)["status"] == "successful"
            undisturbed = h.get(f"/jobs/{again}/results").content
    finally:
        srv.stop()
        cluster.close()
    assert resumed == undisturbed, "the job that waited out its cluster's restart differs"
    assert report["reused"] > 0, "the tile-stages finished before the restart were redone"
    assert list(report["tile_stages_by_start"]) == ["1"], report  # one start of the job
