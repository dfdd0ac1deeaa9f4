"""The compose deployment, mirrored on one machine: ``dask scheduler``, two ``dask worker``
processes and ``mrpca serve --scheduler`` run as separate processes on 127.0.0.1 (free
ports), sharing the api's data directory as compose shares its volume, and a LAZ file
uploaded over HTTP comes back denoised, equal to an in-process run.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_file

httpx = pytest.importorskip("httpx")
distributed = pytest.importorskip("distributed")
laspy = pytest.importorskip("laspy")

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
KEY = "deploy-test-key"
TILE_POINTS = 8_000          # plane.laz has 28,185 points: 4 tiles over the two workers
PARAMS = {"k": 10, "iterations": 1}
START_S, JOB_S = 60, 90


def _program(name: str) -> str:
    """The console script of this environment (``dask``, ``mrpca``), as the image has."""
    p = BIN / name
    return str(p) if p.exists() else name


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(what: str, ready, procs: list[subprocess.Popen], logs: Path, timeout: float):
    """Poll ``ready()`` until it returns a true value; fail showing the logs if a process
    exits or time runs out."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for p in procs:
            if p.poll() is not None:
                pytest.fail(f"{' '.join(p.args[:2])} exited ({p.returncode}) before {what}:\n"
                            + _tails(logs))
        with contextlib.suppress(Exception):
            got = ready()
            if got:
                return got
        time.sleep(0.3)
    pytest.fail(f"timed out waiting for {what}:\n" + _tails(logs))


def _tails(logs: Path) -> str:
    return "\n".join(f"--- {f.name}\n" + "\n".join(f.read_text().splitlines()[-15:])
                     for f in sorted(logs.glob("*.log")))


class Stack:
    """The processes, the addresses, and an HTTP client with the API key."""

    def __init__(self, root: Path):
        self.root, self.logs, self.data = root, root / "logs", root / "data"
        self.logs.mkdir()
        self.procs: list[subprocess.Popen] = []

    def start(self, name: str, *argv: str, env: dict | None = None) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")  # noqa: SIM115 (closed with the process)
        p = subprocess.Popen(list(argv), stdout=log, stderr=subprocess.STDOUT, cwd=self.root,
                             env=dict(os.environ, **(env or {})), start_new_session=True)
        log.close()
        self.procs.append(p)
        return p

    def stop(self) -> None:
        # the api first (it disconnects its client), then the workers, then the scheduler
        for p in reversed(self.procs):
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in reversed(self.procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    s = Stack(tmp_path_factory.mktemp("deploy"))
    dask, sched_file = _program("dask"), s.root / "scheduler.json"
    try:
        # as compose's scheduler, on 127.0.0.1 and free ports, announced in a file
        s.start("scheduler", dask, "scheduler", "--host", "127.0.0.1", "--port", "0",
                "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file))
        info = _wait("the scheduler file", lambda: json.loads(sched_file.read_text()),
                     s.procs, s.logs, START_S)
        s.scheduler, s.scheduler_http = info["address"], info["services"]["dashboard"]
        for i in range(2):  # as compose's worker, twice (--scale worker=2)
            s.start(f"worker-{i}", dask, "worker", s.scheduler, "--nworkers", "1",
                    "--nthreads", "1", "--memory-limit", "2GB", "--name", f"worker-{i}",
                    "--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0",
                    "--local-directory", str(s.root / f"worker-{i}"))
        s.client = distributed.Client(s.scheduler, timeout="20s")
        s.client.wait_for_workers(2, timeout=START_S)
        # as compose's api: keys from the environment, the data dir on the shared folder
        s.port = _free_port()
        s.start("api", _program("mrpca"), "serve", "--scheduler", s.scheduler,
                "--host", "127.0.0.1", "--port", str(s.port), "--data-dir", str(s.data),
                "--tile-points", str(TILE_POINTS), env={"MRPCA_API_KEYS": KEY})
        s.url = f"http://127.0.0.1:{s.port}"
        _wait("the api's /healthz", lambda: httpx.get(s.url + "/healthz", timeout=2)
              .json()["workers"] == 2, s.procs, s.logs, START_S)
        s.http = httpx.Client(base_url=s.url, timeout=30,
                              headers={"Authorization": f"Bearer {KEY}"})
        yield s
        s.http.close()
        s.client.close()
    finally:
        s.stop()


def _healthcheck(url: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(REPO / "docker" / "healthcheck.py"), url],
                          capture_output=True, text=True, timeout=30)


def test_health_checks_of_compose_answer_on_every_process(stack):
    workers = stack.client.scheduler_info()["workers"].values()
    urls = [f"http://127.0.0.1:{stack.port}/healthz",
            f"http://127.0.0.1:{stack.scheduler_http}/health",
            *(f"http://127.0.0.1:{w['services']['dashboard']}/health" for w in workers)]
    assert len(urls) == 4
    for url in urls:
        r = _healthcheck(url)
        assert r.returncode == 0, f"{url}: {r.stderr}"
    r = _healthcheck(f"http://127.0.0.1:{stack.port}/no-such-route")
    assert r.returncode == 1 and "HTTP 404" in r.stderr


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """plane.laz denoised in this process, in one tile."""
    from mrpca.core import Params
    from mrpca.worker import denoise_file

    ref = tmp_path_factory.mktemp("reference") / "in-process.laz"
    denoise_file(shared_file("las/plane.laz"), ref, Params(**PARAMS))
    return ref


def assert_same_points(path: Path, ref: Path) -> None:
    """The same cloud as ``ref``, up to one unit of the LAS scale (the tiled result equals
    the untiled one to 1e-9 of the cloud's size, then both are quantised)."""
    a, r = laspy.read(path), laspy.read(ref)
    assert a.header.point_count == r.header.point_count
    for dim in ("X", "Y", "Z"):
        diff = np.abs(np.asarray(a[dim], np.int64) - np.asarray(r[dim], np.int64))
        assert diff.max() <= 1, f"{dim} differs from the in-process run by {diff.max()} units"


def test_uploaded_laz_is_denoised_on_the_workers_and_downloaded(stack, reference, tmp_path):
    src = shared_file("las/plane.laz")
    before = stack.client.run(lambda dask_worker: dask_worker.state.executed_count)

    up = stack.http.post("/uploads", params={"filename": src.name}, content=src.read_bytes(),
                         headers={"Content-Type": "application/octet-stream"})
    assert up.status_code == 201, up.text
    r = stack.http.post("/processes/mrpca/execution",
                        json={"inputs": {"cloud": {"href": up.json()["href"]}, **PARAMS}})
    assert r.status_code == 201, r.text
    job = r.headers["Location"].rsplit("/", 1)[1]

    def finished():
        st = stack.http.get(f"/jobs/{job}").json()
        return st if st["status"] in ("successful", "failed", "dismissed") else None

    st = _wait(f"job {job}", finished, stack.procs, stack.logs, JOB_S)
    assert st["status"] == "successful" and st["progress"] == 100, st.get("message")

    got = stack.http.get(f"/jobs/{job}/results")
    assert got.status_code == 200
    out = tmp_path / "denoised.laz"
    out.write_bytes(got.content)
    a, s = laspy.read(out), laspy.read(src)
    assert a.header.point_count == s.header.point_count == 28_185
    assert not np.array_equal(a.Z, s.Z), "the result is the input"

    report = stack.http.get(f"/jobs/{job}/results/report").json()
    assert report["tiles"] >= 4
    after = stack.client.run(lambda dask_worker: dask_worker.state.executed_count)
    ran = {w: after[w] - before.get(w, 0) for w in after}
    assert len(ran) == 2 and all(n > 0 for n in ran.values()), \
        f"the tile tasks did not run on both workers: {ran}"

    assert_same_points(out, reference)
    # the job's work folder lived on the shared data dir and is gone after success
    assert not list((stack.data / "jobs" / job).glob("work/*/*.npy"))


def test_mrpca_denoise_runs_on_the_same_cluster_with_a_shared_work_dir(stack, reference,
                                                                      tmp_path):
    # the "existing Dask cluster" path of docs/deploy.md, without the server
    src, out, work = shared_file("las/plane.laz"), tmp_path / "cli.laz", stack.root / "cli-work"
    r = subprocess.run([_program("mrpca"), "denoise", str(src), str(out),
                        "--scheduler", stack.scheduler, "--work-dir", str(work),
                        "--tile-points", str(TILE_POINTS), "--json", "--no-progress",
                        *(f"--{k}={v}" for k, v in PARAMS.items())],
                       capture_output=True, text=True, timeout=JOB_S)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["tiles"] >= 4
    assert_same_points(out, reference)
