"""`mrpca serve` as a process: it refuses to start where it must not, reads its settings
from the environment, and a stop closes the embedded Dask cluster it started.

This module also holds the harness the other service tests import: a real `mrpca serve`
process on 127.0.0.1 (:class:`Server`) and a real Dask cluster of scheduler and worker
processes (:class:`DaskCluster`)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from mrpca.service.store import JobStore

STARTUP_S = 90


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MRPCA_")}
    env.update(extra)
    return env


class DaskCluster:
    """A `dask scheduler` and one `dask worker` process of ``n`` single-threaded
    workers, on 127.0.0.1."""

    def __init__(self, log_dir: Path, n: int = 2):
        self.port = free_port()
        self.address = f"tcp://127.0.0.1:{self.port}"
        self.log_dir, self.n, self.starts = log_dir, n, 0
        self.start()

    def start(self) -> None:
        """Start the scheduler and the workers, and wait until every worker is there."""
        self.starts += 1
        py = [sys.executable, "-m"]
        self.scheduler = self._spawn("scheduler", [
            *py, "distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port",
            str(self.port), "--no-dashboard"])
        self.workers = self._spawn("workers", [
            *py, "distributed.cli.dask_worker", self.address, "--nworkers", str(self.n),
            "--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"])
        from distributed import Client

        with Client(self.address, timeout="60s") as c:
            c.wait_for_workers(self.n, timeout=STARTUP_S)

    def kill(self) -> None:
        """SIGKILL the scheduler and the workers (a cluster's machines going down)."""
        for p in (self.scheduler, self.workers):
            with_kill(p)

    def _spawn(self, name: str, cmd: list[str]) -> subprocess.Popen:
        log = open(self.log_dir / f"dask-{name}-{self.starts}.log", "wb")  # noqa: SIM115
        return subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, env=_clean_env())

    def tasks(self) -> list[str]:
        """Keys of the tasks the scheduler holds now."""
        from distributed import Client

        with Client(self.address, timeout="30s") as c:
            return c.run_on_scheduler(lambda dask_scheduler: [
                str(k) for k in dask_scheduler.tasks])

    def executing(self) -> list[str]:
        """Keys of the tasks the workers are running now (a cancelled task runs on to
        its end: a thread cannot be stopped)."""
        from distributed import Client

        busy = ("executing", "long-running", "cancelled", "resumed")
        with Client(self.address, timeout="30s") as c:
            per_worker = c.run(lambda dask_worker: [
                str(k) for k, ts in dask_worker.state.tasks.items() if ts.state in busy])
        return [k for keys in per_worker.values() for k in keys]

    def close(self) -> None:
        for p in (self.workers, self.scheduler):
            _stop(p)


def _stop(p: subprocess.Popen, timeout: float = 30) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(timeout)
        except (subprocess.TimeoutExpired, ProcessLookupError):
            with_kill(p)


def with_kill(p: subprocess.Popen) -> None:
    try:
        os.killpg(p.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    p.wait(30)


class Server:
    """A `mrpca serve` process on 127.0.0.1 (its own process group), started now and
    ready (``/healthz`` answers) when the constructor returns."""

    def __init__(self, data_dir: Path, *args: str, env: dict[str, str] | None = None,
                 key: str | None = None):
        self.data_dir, self.args, self.env, self.key = Path(data_dir), args, env or {}, key
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.start()

    def start(self) -> None:
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.data_dir.parent / f"serve-{self.port}-{time.time_ns()}.log"
        log = open(self.log_path, "wb")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "mrpca.service.cli", "serve", "--port", str(self.port),
             "--data-dir", str(self.data_dir), *self.args],
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True,
            env=_clean_env(**self.env))
        deadline = time.monotonic() + STARTUP_S
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mrpca serve exited {self.proc.returncode}:\n{self.log()}")
            try:
                if httpx.get(self.url + "/healthz", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.kill()
        raise RuntimeError(f"mrpca serve did not answer in {STARTUP_S} s:\n{self.log()}")

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def headers(self, key: str | None = None) -> dict[str, str]:
        key = key or self.key
        return {"Authorization": f"Bearer {key}"} if key else {}

    def http(self, key: str | None = None) -> httpx.Client:
        return httpx.Client(base_url=self.url, headers=self.headers(key), timeout=60)

    def kill(self) -> None:
        """SIGKILL the server's whole process group (the machine going down)."""
        with_kill(self.proc)

    def stop(self) -> int:
        """SIGTERM, as a service manager stops it; returns the exit status."""
        _stop(self.proc)
        return self.proc.returncode


def children(pid: int) -> set[int]:
    """Every descendant process of ``pid`` (from /proc)."""
    out: set[int] = set()
    todo = [pid]
    while todo:
        p = todo.pop()
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                kids = [int(c) for c in (task / "children").read_text().split()]
            except OSError:
                continue
            out.update(kids)
            todo.extend(kids)
    return out


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def serve_status(*args: str, env: dict[str, str] | None = None,
                 timeout: float = 60) -> subprocess.CompletedProcess:
    """Run `mrpca serve` expecting it to stop by itself (a refusal)."""
    return subprocess.run([sys.executable, "-m", "mrpca.service.cli", "serve", *args],
                          capture_output=True, text=True, timeout=timeout,
                          env=_clean_env(**(env or {})))


# -- tests -------------------------------------------------------------------------------

def test_public_address_without_keys_refuses_to_start(tmp_path):
    r = serve_status("--host", "0.0.0.0", "--port", str(free_port()), "--data-dir",
                     str(tmp_path / "d"))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mrpca: error: refusing to serve 0.0.0.0 "
                                                   "without API keys"), r.stderr
    assert "--no-auth" in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "d").exists(), "nothing may be created by a refused start"


def test_no_auth_and_keys_together_are_refused(tmp_path):
    r = serve_status("--no-auth", "--data-dir", str(tmp_path / "d"),
                     env={"MRPCA_API_KEYS": "k1"})
    assert r.returncode == 2 and "--no-auth and API keys exclude each other" in r.stderr


def test_unreachable_scheduler_stops_the_server_with_one_line(tmp_path):
    r = serve_status("--data-dir", str(tmp_path / "d" / "data"), "--port", str(free_port()),
                     env={"MRPCA_SCHEDULER": f"tcp://127.0.0.1:{free_port()}",
                          "MRPCA_CONNECT_TIMEOUT": "1.5"})
    assert r.returncode == 6, r.stderr
    assert r.stderr.strip().startswith("mrpca: error: cannot reach the Dask scheduler at "
                                       "tcp://127.0.0.1:"), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "d").exists(), "a start that cannot connect leaves nothing behind"
    # ... and a data dir with its jobs as it was
    JobStore(tmp_path / "kept" / "jobs.sqlite").close()
    r = serve_status("--data-dir", str(tmp_path / "kept"), "--port", str(free_port()),
                     env={"MRPCA_SCHEDULER": f"tcp://127.0.0.1:{free_port()}",
                          "MRPCA_CONNECT_TIMEOUT": "1.5"})
    assert r.returncode == 6 and (tmp_path / "kept" / "jobs.sqlite").is_file(), r.stderr


def test_a_bad_connect_timeout_stops_the_server_with_one_line(tmp_path):
    r = serve_status("--data-dir", str(tmp_path / "d"), "--port", str(free_port()),
                     env={"MRPCA_SCHEDULER": f"tcp://127.0.0.1:{free_port()}",
                          "MRPCA_CONNECT_TIMEOUT": "ten"})
    assert r.returncode == 2, r.stderr
    assert r.stderr.strip() == ("mrpca: error: MRPCA_CONNECT_TIMEOUT must be a positive "
                                "number of seconds, got 'ten'"), r.stderr


def test_settings_come_from_the_environment_and_a_stop_closes_the_embedded_cluster(
        tmp_path):
    keys = tmp_path / "keys.txt"
    keys.write_text("# team keys\nalpha-key\n\nbeta-key  # the second\n")
    srv = Server(tmp_path / "data", "--workers", "1", env={
        "MRPCA_API_KEYS_FILE": str(keys), "MRPCA_MAX_UPLOAD_BYTES": "100"})
    try:
        kids = children(srv.proc.pid)
        assert kids, "the embedded LocalCluster runs worker processes"
        assert httpx.get(srv.url + "/jobs", timeout=10).status_code == 401
        for key in ("alpha-key", "beta-key"):
            with srv.http(key) as h:
                assert h.get("/jobs").status_code == 200
                r = h.post("/uploads", params={"filename": "a.xyz"}, content=b"0 0 0\n" * 40)
                assert r.status_code == 413, r.text  # MRPCA_MAX_UPLOAD_BYTES was read
        assert (tmp_path / "data" / "jobs.sqlite").exists()
    finally:
        code = srv.stop()
    # uvicorn re-raises the signal it handled once it has shut down cleanly
    assert code in (0, -signal.SIGTERM), srv.log()
    assert "Application shutdown complete" in srv.log()
    deadline = time.monotonic() + 20
    while any(alive(k) for k in kids) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not any(alive(k) for k in kids), "worker processes outlived the server"


def test_a_relative_data_dir_is_made_absolute_for_the_workers(tmp_path, monkeypatch):
    # its jobs' work folders go to Dask workers that run in folders of their own: the
    # default, mrpca-data, named another place on them and every job failed there
    from mrpca.service.settings import Settings

    monkeypatch.chdir(tmp_path)
    for settings in (Settings.load(env={}), Settings.load(env={"MRPCA_DATA_DIR": "d"}),
                     Settings(data_dir=Path("x/y"))):
        assert settings.data_dir.is_absolute(), settings.data_dir
        assert settings.data_dir.is_relative_to(tmp_path)


@pytest.mark.parametrize("host, loopback", [("127.0.0.1", True), ("localhost", True),
                                            ("::1", True), ("127.3.4.5", True),
                                            ("0.0.0.0", False), ("10.1.2.3", False),
                                            ("example.org", False)])
def test_only_loopback_addresses_may_serve_without_keys(host, loopback):
    from mrpca.core.errors import InvalidParameters
    from mrpca.service.settings import Settings

    s = Settings(host=host)
    if loopback:
        assert s.check() == frozenset()
    else:
        with pytest.raises(InvalidParameters, match="without API keys"):
            s.check()
        assert Settings(host=host, no_auth=True).check() == frozenset()


def wait_job(http: httpx.Client, job_id: str, timeout: float = 180,
             until: tuple[str, ...] = ("successful", "failed", "dismissed")) -> dict:
    """Poll ``GET /jobs/{id}`` until its status is in ``until``; return the statusInfo."""
    deadline = time.monotonic() + timeout
    while True:
        r = http.get(f"/jobs/{job_id}")
        assert r.status_code == 200, r.text
        doc = r.json()
        if doc["status"] in until:
            return doc
        assert time.monotonic() < deadline, f"job still {doc['status']}: {doc}"
        time.sleep(0.2)


def upload(http: httpx.Client, path: Path, name: str | None = None) -> httpx.Response:
    with open(path, "rb") as f:
        return http.post("/uploads", params={"filename": name or path.name}, content=f,
                         headers={"Content-Type": "application/octet-stream"})


def execute(http: httpx.Client, href: str, **inputs) -> httpx.Response:
    return http.post("/processes/mrpca/execution",
                     json={"inputs": {"cloud": {"href": href}, **inputs}})


def test_every_route_and_error_status_is_documented(tmp_path):
    from mrpca.service.app import create_app
    from mrpca.service.errors import ERRORS
    from mrpca.service.settings import Settings

    doc = (Path(__file__).resolve().parents[1] / "docs" / "service.md").read_text()
    app = create_app(Settings(data_dir=tmp_path))
    routes = {(m, r.path.replace("{processID}", "mrpca").replace("{uploadID}", "{id}"))
              for r in app.routes for m in getattr(r, "methods", ()) if m != "HEAD"}
    for method, path in sorted(routes):
        if path.startswith(("/docs", "/redoc", "/openapi.json")):
            continue
        assert f"{method} {path}" in doc, f"{method} {path} is not in docs/service.md"
    for k in ERRORS:
        assert f"| {k.status} |" in doc, f"status {k.status} is not in docs/service.md"
        assert k.type.rsplit(":", 1)[-1].rsplit("/", 1)[-1] in doc, k.type
    # the execute request's parameters: every one the server takes is in the doc's list
    from mrpca.core import Params
    listed = doc.split("**The MRPCA parameters**", 1)[1].split("**`preset`**", 1)[0]
    for name in Params().to_dict():
        assert f"`{name}`" in listed, f"parameter {name} is not in docs/service.md's list"
